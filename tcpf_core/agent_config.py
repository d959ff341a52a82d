"""The ``[agent]`` scenario section: rates, path-following controller and its gains, timeouts.

Configuration as data (the scenario model); the agent (``tcpf_gcs.agent``) runs it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from tcpf_core.config import FieldError

__all__ = ["AgentConfig", "PathFollowingGains"]


@dataclass(frozen=True)
class PathFollowingGains:
    """Gains of the body-rates path-following controller (``controller = "rates"``)."""

    k_position_1_s2: float = 2.0
    """Position gain K_p on e_p, 1/s² (commanded acceleration per metre of error)."""
    k_velocity_1_s: float = 3.0
    """Velocity gain K_v on e_v, 1/s."""
    k_attitude_1_s: float = 6.0
    """Attitude gain K_R: body rate per radian of attitude error, 1/s."""
    max_tilt_deg: float = 35.0
    """Largest tilt of the commanded thrust from vertical, degrees."""
    max_accel_m_s2: float = 8.0
    """Largest acceleration: the horizontal command of the rates controller and the norm of the
    acceleration feed-forward of both controllers, m/s²."""
    max_rate_rad_s: float = 3.0
    """Largest commanded body rate on each axis, rad/s."""

    def __post_init__(self) -> None:
        for name in (
            "k_position_1_s2",
            "k_velocity_1_s",
            "k_attitude_1_s",
            "max_accel_m_s2",
            "max_rate_rad_s",
        ):
            if not getattr(self, name) > 0.0:
                raise FieldError(name, f"must be > 0 (got {getattr(self, name)})")
        if not 0.0 < self.max_tilt_deg < 90.0:
            raise FieldError("max_tilt_deg", f"must be in (0, 90) (got {self.max_tilt_deg})")


@dataclass(frozen=True)
class AgentConfig:
    """How each coordination agent runs (the same for every vehicle of a scenario)."""

    coord_rate_hz: float = 100.0
    """Rate of the agent loop: γ integration, γ publication, log rows, Hz."""
    control_rate_hz: float = 50.0
    """Setpoint rate to the autopilot, Hz; divides ``coord_rate_hz``."""
    telemetry_rate_hz: float = 10.0
    """Telemetry rate to the GCS, Hz; divides ``coord_rate_hz``."""
    controller: Literal["position", "rates"] = "position"
    """``position``: position + velocity + acceleration setpoints (SET_POSITION_TARGET_LOCAL_NED);
    ``rates``: body rates + thrust from the geometric controller (SET_ATTITUDE_TARGET)."""
    gains: PathFollowingGains = field(default_factory=PathFollowingGains)
    """Gains of the ``rates`` controller, an ``[agent.gains]`` table."""
    stale_timeout_s: float = 0.5
    """A neighbour's γ older than this (by its send time) is not used, s."""
    extrapolate_neighbours: bool = True
    """Use γ_j + γ̇_j·(t − t_j) rather than the held γ_j between samples."""
    yaw_deg: float = 0.0
    """Heading flown during the mission, degrees clockwise from north."""
    start_tolerance_m: float = 1.0
    """The vehicle is READY when within this distance of its start point (and slow), m."""
    offboard_warmup_s: float = 1.0
    """Setpoints are streamed this long before OFFBOARD is requested (PX4 needs > 2 Hz first), s."""
    link_timeout_s: float = 1.0
    """Telemetry older than this means the MAVLink link is lost, s."""
    rejoin: bool = True
    """A (re)started agent whose vehicle is airborne while its neighbours fly the mission takes
    the mission up again (mission time from the neighbours, γ from the vehicle's position)."""

    def __post_init__(self) -> None:
        for name in (
            "coord_rate_hz",
            "control_rate_hz",
            "telemetry_rate_hz",
            "stale_timeout_s",
            "start_tolerance_m",
            "link_timeout_s",
        ):
            if not getattr(self, name) > 0.0:
                raise FieldError(name, f"must be > 0 (got {getattr(self, name)})")
        for name in ("control_rate_hz", "telemetry_rate_hz"):
            ratio = self.coord_rate_hz / getattr(self, name)
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise FieldError(
                    name,
                    f"must divide coord_rate_hz = {self.coord_rate_hz} (got {getattr(self, name)})",
                )
        if not self.offboard_warmup_s >= 0.0:
            raise FieldError("offboard_warmup_s", f"must be >= 0 (got {self.offboard_warmup_s})")

    @property
    def control_every(self) -> int:
        """Agent ticks per setpoint."""
        return round(self.coord_rate_hz / self.control_rate_hz)

    @property
    def telemetry_every(self) -> int:
        """Agent ticks per telemetry message."""
        return round(self.coord_rate_hz / self.telemetry_rate_hz)
