"""Trajectories: Bernstein/Bézier curves, certified separation, and the multi-vehicle planner.

Modules (one concept each):

* :mod:`~tcpf_core.trajectories.bernstein`: Bernstein-polynomial arithmetic (basis, derivative,
  split, elevation, products, Gram matrix) and certified branch-and-bound range bounds;
* :mod:`~tcpf_core.trajectories.bezier`: :class:`BezierCurve`, curves of any degree in Rᵈ;
* :mod:`~tcpf_core.trajectories.trajectory`: :class:`Trajectory` (p_d, ṗ_d, p̈_d for the
  controller and the coordination law) and :class:`FleetTrajectories`;
* :mod:`~tcpf_core.trajectories.separation`: certified minimum distance between curves and
  certified speed/acceleration limits;
* :mod:`~tcpf_core.trajectories.spec`: the planner spec file;
* :mod:`~tcpf_core.trajectories.planner`: :func:`plan`, certified multi-vehicle planning;
* :mod:`~tcpf_core.trajectories.scenario_block`: the generated block in scenario files;
* :mod:`~tcpf_core.trajectories.plots`: figures (needs matplotlib; imported lazily).

See ``docs/trajectories.md``.
"""

from tcpf_core.trajectories.bernstein import Enclosure
from tcpf_core.trajectories.bezier import ArcLength, BezierCurve
from tcpf_core.trajectories.separation import (
    LimitCertificate,
    SeparationCertificate,
    certify_fleet_separation,
    certify_limit,
    certify_separation,
)
from tcpf_core.trajectories.trajectory import (
    DesiredState,
    FleetState,
    FleetTrajectories,
    Trajectory,
)

# The planner pulls in scipy.optimize (~1 s of import time): loaded on first use, so that
# processes that only fly trajectories (agents, simulators) start fast.
_LAZY = {
    "InfeasiblePlanError": "planner",
    "Plan": "planner",
    "PlanCertificate": "planner",
    "PlannedVehicle": "planner",
    "SolverReport": "planner",
    "VehicleCertificate": "planner",
    "certify_plan": "planner",
    "plan": "planner",
    "PlanSpec": "spec",
    "SolverOptions": "spec",
    "VehicleSpec": "spec",
    "load_spec": "spec",
    "loads_spec": "spec",
}


def __getattr__(name: str) -> object:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f"{__name__}.{module}"), name)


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
