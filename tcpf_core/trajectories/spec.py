"""Planner specification files: what ``tcpf-gcs plan SPEC.toml`` is asked to plan.

A spec is a TOML file parsed with :mod:`tcpf_core.config` into the frozen dataclasses below
(unknown keys rejected, errors naming file, key and problem). Every key is documented in
``docs/trajectories.md``; the attribute docstrings here are the reference.

.. code-block:: toml

    t_f_s = 19.86
    degree = 10
    d_safe_m = 10.0
    v_max_m_s = 12.0
    a_max_m_s2 = 4.0

    [[vehicles]]
    id = 1
    start_enu_m = [0.0, 0.0, 40.0]
    end_enu_m = [-8.8, 150.0, 12.9]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from tcpf_core.config import FieldError, load_toml, loads_toml, parse

__all__ = ["PlanSpec", "SolverOptions", "VehicleSpec", "load_spec", "loads_spec"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class VehicleSpec:
    """One ``[[vehicles]]`` table: boundary conditions of one vehicle's trajectory."""

    id: int
    """Vehicle id (1-255), the scenario's ``[[vehicles]].id``."""
    start_enu_m: Vec3
    """p_d(0): start position in the scenario ENU frame, m."""
    end_enu_m: Vec3
    """p_d(t_f): end position in the scenario ENU frame, m."""
    start_velocity_enu_m_s: Vec3 = (0.0, 0.0, 0.0)
    """ṗ_d(0), m/s (ENU); default zero: the vehicle starts from hover."""
    end_velocity_enu_m_s: Vec3 = (0.0, 0.0, 0.0)
    """ṗ_d(t_f), m/s (ENU); default zero: the vehicle arrives at rest."""

    def __post_init__(self) -> None:
        if not 1 <= self.id <= 255:
            raise FieldError("id", f"must be in 1..255 (a MAVLink system id), got {self.id}")

    @property
    def rest_to_rest(self) -> bool:
        """Whether both boundary velocities are zero."""
        return not any(self.start_velocity_enu_m_s) and not any(self.end_velocity_enu_m_s)


@dataclass(frozen=True)
class SolverOptions:
    """The optional ``[solver]`` table: how constraints are enforced and certified."""

    samples: int = 64
    """Instants (uniform on [0, t_f], end points included) at which the optimiser enforces
    separation, speed and acceleration; the result is then certified between samples."""
    margin: float = 0.01
    """Relative tightening of every limit inside the optimiser (d_safe·(1 + margin),
    v_max·(1 − margin), a_max·(1 − margin), the vertical limits likewise), so that
    certification passes between samples."""
    max_rounds: int = 6
    """Certify-and-refine rounds: after a solve that fails certification, the instants of the
    certified violations are added to the samples and the problem is solved again."""
    max_iterations: int = 300
    """Iteration limit of each SLSQP solve."""
    bound_tol: float = 1e-3
    """Width of the certified brackets reported in the summary (m, m/s, m/s²)."""

    def __post_init__(self) -> None:
        if not 8 <= self.samples <= 4096:
            raise FieldError("samples", f"must be in 8..4096, got {self.samples}")
        if not 0.0 <= self.margin < 0.5:
            raise FieldError("margin", f"must be in [0, 0.5), got {self.margin}")
        if not 1 <= self.max_rounds <= 100:
            raise FieldError("max_rounds", f"must be in 1..100, got {self.max_rounds}")
        if not 1 <= self.max_iterations <= 100_000:
            raise FieldError("max_iterations", f"must be in 1..100000, got {self.max_iterations}")
        if not self.bound_tol > 0.0:
            raise FieldError("bound_tol", f"must be > 0, got {self.bound_tol}")


@dataclass(frozen=True)
class PlanSpec:
    """A planner spec file: the mission duration, the limits and the vehicles."""

    t_f_s: float
    """Mission duration t_f, s: every trajectory runs on [0, t_f] and arrives at t_f; must
    equal ``mission.t_f_s`` of the scenario the plan is written into."""
    d_safe_m: float
    """Required separation between every pair of vehicles at every instant, m."""
    v_max_m_s: float
    """Speed limit ‖ṗ_d‖ ≤ v_max at every instant, m/s."""
    a_max_m_s2: float
    """Acceleration limit ‖p̈_d‖ ≤ a_max at every instant, m/s²."""
    vehicles: tuple[VehicleSpec, ...]
    """The vehicles, ``[[vehicles]]`` tables (at least one)."""
    degree: int = 10
    """Degree N of every Bézier curve (N + 1 control points); 3..30."""
    objective: Literal["acceleration", "jerk"] = "acceleration"
    """Smoothness cost minimised: ∫‖p̈‖² dt (``acceleration``) or ∫‖d³p/dt³‖² dt (``jerk``),
    summed over vehicles."""
    z_min_m: float | None = None
    """Optional altitude floor, m (ENU z): every control point is kept at z ≥ z_min, which
    keeps the whole curve above it (convex hull)."""
    v_up_max_m_s: float | None = None
    """Optional climb-speed limit ż_d ≤ v_up_max at every instant, m/s (ENU z up), e.g. below
    the autopilot's ``MPC_Z_VEL_MAX_UP`` so that the vehicles can fly the plan."""
    v_down_max_m_s: float | None = None
    """Optional descent-speed limit −ż_d ≤ v_down_max at every instant, m/s, e.g. below the
    autopilot's ``MPC_Z_VEL_MAX_DN``."""
    solver: SolverOptions = field(default_factory=SolverOptions)
    """Solver and certification options, the ``[solver]`` table."""

    def __post_init__(self) -> None:
        for name in ("t_f_s", "d_safe_m", "v_max_m_s", "a_max_m_s2"):
            value = getattr(self, name)
            if not value > 0.0:
                raise FieldError(name, f"must be > 0 (got {value})")
        if not 3 <= self.degree <= 30:
            raise FieldError(
                "degree",
                f"must be in 3..30 (end points and boundary velocities fix 4 control points), "
                f"got {self.degree}",
            )
        if not self.vehicles:
            raise FieldError("vehicles", "no vehicles: give at least one [[vehicles]] table")
        ids = [v.id for v in self.vehicles]
        for k, vid in enumerate(ids):
            if vid in ids[:k]:
                raise FieldError(f"vehicles[{k}].id", f"duplicate vehicle id {vid}")
        if self.z_min_m is not None and not math.isfinite(self.z_min_m):
            raise FieldError("z_min_m", f"must be finite, got {self.z_min_m}")
        for name in ("v_up_max_m_s", "v_down_max_m_s"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0.0):
                raise FieldError(name, f"must be finite and > 0 (got {value})")

    @property
    def vehicle_ids(self) -> tuple[int, ...]:
        """Vehicle ids in file order."""
        return tuple(v.id for v in self.vehicles)


def loads_spec(text: str, source: str = "<string>") -> PlanSpec:
    """Parse a planner spec from TOML text (errors name ``source``, the key and the problem)."""
    return parse(PlanSpec, loads_toml(text, source), source)


def load_spec(path: str | Path) -> PlanSpec:
    """Read and validate a planner spec file.

    Raises
    ------
    tcpf_core.config.ConfigError
        Naming the file, the dotted key and what was expected.
    """
    return parse(PlanSpec, load_toml(path), str(path))
