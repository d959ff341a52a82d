"""A :class:`~tcpf_gcs.agent.link.VehicleLink` that calls a ``SimVehicle`` directly.

Used by the lockstep harness: the same agent code, the same autopilot, no sockets and no
clock. Commands complete within the :meth:`poll` that follows their submission with the
``MAV_RESULT`` the simulated autopilot returns (what its MAVLink endpoint would ACK).

:attr:`DirectLink.connected` cuts the link for fault runs: while it is ``False`` no telemetry
arrives (the last state ages, as a silent vehicle's would), setpoints are lost and commands fail
as unacknowledged ones do on a MAVLink link.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

from sim_vehicles.px4 import FlightMode, MavResult
from sim_vehicles.vehicle import SimVehicle
from tcpf_core.setpoints import AttitudeTarget, PositionTarget
from tcpf_gcs.agent.link import (
    CommandResult,
    Flavour,
    VehicleCommand,
    VehicleLink,
    VehicleState,
)

__all__ = ["DirectLink"]

_MODE_NAMES = {
    FlightMode.POSCTL: "POSCTL",
    FlightMode.OFFBOARD: "OFFBOARD",
    FlightMode.AUTO_TAKEOFF: "AUTO.TAKEOFF",
    FlightMode.AUTO_LOITER: "AUTO.LOITER",
    FlightMode.AUTO_RTL: "AUTO.RTL",
    FlightMode.AUTO_LAND: "AUTO.LAND",
}


def _state_maker() -> Callable[..., VehicleState]:
    """A constructor of :class:`VehicleState` from its fields in order, through the slots'
    own setters: the object ``VehicleState(*fields)`` makes (it has no ``__post_init__``), in
    half the time of the frozen dataclass's ``__init__`` (~1 µs of every agent tick)."""
    names = [f.name for f in dataclasses.fields(VehicleState)]
    setters = tuple(getattr(VehicleState, n).__set__ for n in names)
    assert len(setters) == 13 and not hasattr(VehicleState, "__post_init__")
    s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11, s12 = setters
    new = object.__new__

    def make(a, b, c, d, e, f, g, h, i, j, k, m, n):  # type: ignore[no-untyped-def]
        o = new(VehicleState)
        s0(o, a), s1(o, b), s2(o, c), s3(o, d), s4(o, e), s5(o, f), s6(o, g)
        s7(o, h), s8(o, i), s9(o, j), s10(o, k), s11(o, m), s12(o, n)
        return o

    return make


_make_state = _state_maker()


class DirectLink(VehicleLink):
    """Drive ``vehicle`` in-process; its simulation time is the link clock."""

    def __init__(self, vehicle: SimVehicle) -> None:
        super().__init__(vehicle.vehicle_id, Flavour.PX4)
        self.vehicle = vehicle
        self._state: VehicleState | None = None
        self.connected = True
        """``False``: the link is cut (nothing arrives, nothing is delivered)."""
        self._mode: FlightMode | None = None
        self._mode_fields: tuple[int, str, bool] = (0, "", False)

    def poll(self, now_s: float) -> None:
        if not self.connected:
            for ticket in self._take_submitted():
                name = ticket.command.value
                msg = f"vehicle {self.vehicle_id}: {name} failed: no COMMAND_ACK (link cut)"
                ticket.complete(CommandResult(False, None, msg))
            return
        if not self._submitted.empty():
            for ticket in self._take_submitted():
                result = self._execute(ticket.command, ticket.argument)
                ok = result == MavResult.ACCEPTED
                name = ticket.command.value
                msg = f"vehicle {self.vehicle_id}: {name} {'accepted' if ok else result.name}"
                ticket.complete(CommandResult(ok, int(result), msg))
        self._state = self._read_state(now_s)

    def _read_state(self, now_s: float) -> VehicleState:
        """The vehicle's state now, read from its public attributes.

        The fields :meth:`SimVehicle.telemetry_view` would give (without building the view,
        whose other fields the agent does not use); ``tests/agent/test_tick_equivalence.py``
        checks it against :meth:`_state_from_view`.
        """
        v = self.vehicle
        x = v.flat_state
        ap = v.autopilot
        mode = ap.mode
        if mode is not self._mode:  # (custom_mode, name, in_offboard) change with the mode only
            self._mode = mode
            self._mode_fields = (
                int(mode),
                _MODE_NAMES.get(mode) or str(mode),
                mode == FlightMode.OFFBOARD,
            )
        custom_mode, name, in_offboard = self._mode_fields
        return _make_state(  # VehicleState's fields, in order
            now_s,  # received_s
            now_s,  # position_time_s
            x[0:3],  # position_ned_m
            x[3:6],  # velocity_ned_m_s
            x[6:10],  # q_wxyz
            ap.armed,
            custom_mode,
            name,  # mode
            in_offboard,
            int(ap.landed_state),
            100.0 * v.battery.remaining,  # battery_pct
            v.ekf_origin,
            v.home,
        )

    def _state_from_view(self, now_s: float) -> VehicleState:
        """The reference of :meth:`_read_state`: the state built from the telemetry view."""
        view = self.vehicle.telemetry_view()
        return VehicleState(
            received_s=now_s,
            position_time_s=now_s,
            position_ned_m=view.position_ned_m,
            velocity_ned_m_s=view.velocity_ned_m_s,
            q_wxyz=view.q_wxyz,
            armed=view.armed,
            custom_mode=view.custom_mode,
            mode=_MODE_NAMES.get(view.flight_mode, str(view.flight_mode)),
            in_offboard=view.flight_mode == FlightMode.OFFBOARD,
            landed_state=int(view.landed_state),
            battery_pct=100.0 * view.battery.remaining,
            ekf_origin=view.ekf_origin,
            home=view.home,
        )

    def _execute(self, command: VehicleCommand, argument: float) -> MavResult:
        v = self.vehicle
        if command is VehicleCommand.ARM:
            return v.arm()
        if command is VehicleCommand.DISARM:
            return v.disarm()
        if command is VehicleCommand.TAKEOFF:
            alt = None if math.isnan(argument) else v.home.alt_m + argument
            return v.takeoff(alt)
        if command is VehicleCommand.OFFBOARD:
            return v.set_mode(FlightMode.OFFBOARD)
        if command is VehicleCommand.HOLD:
            return v.set_mode(FlightMode.AUTO_LOITER)
        if command is VehicleCommand.LAND:
            return v.land()
        if command is VehicleCommand.RTL:
            return v.return_to_launch()
        raise ValueError(f"unknown command {command}")  # pragma: no cover

    def state(self) -> VehicleState | None:
        return self._state

    def send_setpoint(self, setpoint: PositionTarget | AttitudeTarget, now_s: float) -> None:
        if self.connected:
            self.vehicle.submit_setpoint(setpoint)

    def hover_thrust(self) -> float | None:
        return self.vehicle.get_param("MPC_THR_HOVER")
