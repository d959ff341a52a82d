"""Trajectories: Bernstein/Bézier curves, certified separation, and the multi-vehicle planner.

Modules (one concept each):

* :mod:`~tcpf_gcs.trajectories.bernstein`: Bernstein-polynomial arithmetic (basis, derivative,
  split, elevation, products, Gram matrix) and certified branch-and-bound range bounds;
* :mod:`~tcpf_gcs.trajectories.bezier`: :class:`BezierCurve`, curves of any degree in Rᵈ;
* :mod:`~tcpf_gcs.trajectories.trajectory`: :class:`Trajectory` (p_d, ṗ_d, p̈_d for the
  controller and the coordination law) and :class:`FleetTrajectories`;
* :mod:`~tcpf_gcs.trajectories.separation`: certified minimum distance between curves and
  certified speed/acceleration limits;
* :mod:`~tcpf_gcs.trajectories.spec`: the planner spec file;
* :mod:`~tcpf_gcs.trajectories.planner`: :func:`plan`, certified multi-vehicle planning;
* :mod:`~tcpf_gcs.trajectories.scenario_block`: the generated block in scenario files;
* :mod:`~tcpf_gcs.trajectories.plots`: figures (needs matplotlib; imported lazily).

See ``docs/trajectories.md``.
"""

from tcpf_gcs.trajectories.bernstein import Enclosure
from tcpf_gcs.trajectories.bezier import ArcLength, BezierCurve
from tcpf_gcs.trajectories.planner import (
    InfeasiblePlanError,
    Plan,
    PlanCertificate,
    PlannedVehicle,
    SolverReport,
    VehicleCertificate,
    certify_plan,
    plan,
)
from tcpf_gcs.trajectories.separation import (
    LimitCertificate,
    SeparationCertificate,
    certify_fleet_separation,
    certify_limit,
    certify_separation,
)
from tcpf_gcs.trajectories.spec import PlanSpec, SolverOptions, VehicleSpec, load_spec, loads_spec
from tcpf_gcs.trajectories.trajectory import (
    DesiredState,
    FleetState,
    FleetTrajectories,
    Trajectory,
)

__all__ = [
    "ArcLength",
    "BezierCurve",
    "DesiredState",
    "Enclosure",
    "FleetState",
    "FleetTrajectories",
    "InfeasiblePlanError",
    "LimitCertificate",
    "Plan",
    "PlanCertificate",
    "PlanSpec",
    "PlannedVehicle",
    "SeparationCertificate",
    "SolverOptions",
    "SolverReport",
    "Trajectory",
    "VehicleCertificate",
    "VehicleSpec",
    "certify_fleet_separation",
    "certify_limit",
    "certify_plan",
    "certify_separation",
    "load_spec",
    "loads_spec",
    "plan",
]
