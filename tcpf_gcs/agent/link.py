"""The agent's view of its autopilot: typed vehicle state, commands with tickets, setpoints.

:class:`VehicleLink` is the contract between a coordination agent and one autopilot. Two
implementations exist:

* :class:`tcpf_gcs.agent.mavlink_link.MavlinkLink` — MAVLink 2 over UDP to PX4 (SITL or real),
  ArduPilot, or a ``sim_vehicles`` process (the one module of tcpf_gcs that imports pymavlink);
* :class:`tcpf_gcs.lockstep.direct_link.DirectLink` — straight calls into a ``SimVehicle`` for the
  lockstep harness (no sockets, no clock).

Commands are asynchronous: :meth:`VehicleLink.submit` returns a :class:`CommandTicket` at once
(from any thread, e.g. a Zenoh query handler) and the link completes it from its
:meth:`~VehicleLink.poll`, after the autopilot's COMMAND_ACK or after its retries ran out, so
the agent's control loop never blocks on a command.
"""

from __future__ import annotations

import enum
import math
import queue
import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from tcpf_core.frames import Geodetic
from tcpf_core.setpoints import AttitudeTarget, PositionTarget

__all__ = [
    "CommandResult",
    "CommandTicket",
    "Flavour",
    "VehicleCommand",
    "VehicleLink",
    "VehicleState",
]

Vec3 = tuple[float, float, float]


class Flavour(enum.Enum):
    """Autopilot family, from HEARTBEAT.autopilot."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"


class VehicleCommand(enum.Enum):
    """What an agent asks of its autopilot; the link maps each to the flavour's MAVLink."""

    ARM = "arm"
    DISARM = "disarm"
    TAKEOFF = "takeoff"  # argument: altitude above home, m
    OFFBOARD = "offboard"  # PX4 OFFBOARD / ArduPilot GUIDED
    HOLD = "hold"  # PX4 AUTO.LOITER / ArduPilot BRAKE-then-LOITER
    LAND = "land"
    RTL = "rtl"


@dataclass(frozen=True, slots=True)
class VehicleState:
    """What the agent knows of its vehicle, from the autopilot's telemetry."""

    received_s: float
    """Link-clock time of the newest telemetry frame behind this state, s."""
    position_time_s: float
    """Link-clock time at which the position and velocity were measured, s (agents predict
    the position forward from it: at 10 m/s a 20 ms old sample is 0.2 m behind)."""
    position_ned_m: Vec3
    """LOCAL_NED position (the vehicle's own EKF origin), m."""
    velocity_ned_m_s: Vec3
    """Velocity NED, m/s."""
    q_wxyz: tuple[float, float, float, float]
    """Attitude quaternion, body FRD → NED."""
    armed: bool
    """Motors armed."""
    custom_mode: int
    """Autopilot ``custom_mode`` (flavour-specific encoding)."""
    mode: str
    """Mode name (``OFFBOARD``, ``AUTO.LOITER``, ``GUIDED``, ...)."""
    in_offboard: bool
    """Whether the autopilot follows external setpoints (PX4 OFFBOARD, ArduPilot GUIDED)."""
    landed_state: int
    """MAV_LANDED_STATE (0 unknown, 1 on ground, 2 in air, 3 taking off, 4 landing)."""
    battery_pct: float
    """Remaining battery, % (nan when unknown)."""
    ekf_origin: Geodetic | None
    """GPS_GLOBAL_ORIGIN: the origin of LOCAL_NED (``None`` until known)."""
    home: Geodetic | None
    """HOME_POSITION (``None`` until known)."""


@dataclass(frozen=True)
class CommandResult:
    """The outcome of a :class:`VehicleCommand`."""

    ok: bool
    """Whether the autopilot accepted it."""
    mav_result: int | None
    """MAV_RESULT of the COMMAND_ACK (``None``: no ACK before the retries ran out)."""
    message: str
    """Human-readable outcome, naming the vehicle."""


@dataclass
class CommandTicket:
    """A submitted command; completed by the link from its poll loop."""

    command: VehicleCommand
    argument: float = math.nan
    _done: threading.Event = field(default_factory=threading.Event, repr=False)
    _result: CommandResult | None = field(default=None, repr=False)

    def complete(self, result: CommandResult) -> None:
        """Record the outcome (first call wins) and wake waiters."""
        if self._result is None:
            self._result = result
            self._done.set()

    @property
    def done(self) -> bool:
        """Whether the outcome is known."""
        return self._done.is_set()

    @property
    def result(self) -> CommandResult | None:
        """The outcome, if known."""
        return self._result

    def wait(self, timeout_s: float) -> CommandResult | None:
        """Block (a non-control thread) until done or ``timeout_s``; ``None`` on timeout."""
        self._done.wait(timeout_s)
        return self._result


class VehicleLink(ABC):
    """One autopilot, as seen by one coordination agent."""

    vehicle_id: int
    flavour: Flavour

    def __init__(self, vehicle_id: int, flavour: Flavour) -> None:
        self.vehicle_id = vehicle_id
        self.flavour = flavour
        self._submitted: queue.SimpleQueue[CommandTicket] = queue.SimpleQueue()

    def submit(self, command: VehicleCommand, argument: float = math.nan) -> CommandTicket:
        """Queue a command (thread-safe); the link executes it from :meth:`poll`."""
        ticket = CommandTicket(command, argument)
        self._submitted.put(ticket)
        return ticket

    def _take_submitted(self) -> list[CommandTicket]:
        out = []
        while True:
            try:
                out.append(self._submitted.get_nowait())
            except queue.Empty:
                return out

    @abstractmethod
    def poll(self, now_s: float) -> None:
        """Process I/O due by ``now_s``: telemetry in, command retries, ACKs, tickets."""

    @abstractmethod
    def state(self) -> VehicleState | None:
        """The latest vehicle state (``None`` before the first telemetry)."""

    @abstractmethod
    def send_setpoint(self, setpoint: PositionTarget | AttitudeTarget, now_s: float) -> None:
        """Send one offboard setpoint (the agent streams them at its control rate)."""

    @abstractmethod
    def hover_thrust(self) -> float | None:
        """Normalised hover thrust (PX4 MPC_THR_HOVER), ``None`` until known."""

    def link_ok(self, now_s: float, timeout_s: float = 1.0) -> bool:
        """Whether telemetry arrived within ``timeout_s``."""
        st = self.state()
        return st is not None and now_s - st.received_s <= timeout_s

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the link's resources."""
