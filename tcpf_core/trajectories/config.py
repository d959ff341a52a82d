"""The ``[[trajectories]]`` table of a scenario: one vehicle's desired trajectory, as data."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from tcpf_core.config import FieldError

__all__ = ["TrajectoryConfig"]


@dataclass(frozen=True)
class TrajectoryConfig:
    """One ``[[trajectories]]`` table: the desired trajectory p_d(t_d), t_d ∈ [0, t_f], of a
    vehicle, as a Bézier curve given by its control points."""

    vehicle: int
    """Id of the vehicle that flies this trajectory."""
    control_points_enu_m: tuple[tuple[float, float, float], ...]
    """Control points in the scenario ENU frame, m; the degree is their number minus one."""
    kind: Literal["bezier"] = "bezier"
    """Trajectory representation; only ``bezier`` is defined."""

    def __post_init__(self) -> None:
        if len(self.control_points_enu_m) < 2:
            raise FieldError("control_points_enu_m", "a Bézier curve needs at least 2 points")
