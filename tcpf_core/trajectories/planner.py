"""Multi-vehicle Bézier trajectory planner with certified constraints.

Given a :class:`~tcpf_core.trajectories.spec.PlanSpec` (start and end positions and velocities
per vehicle, a common ``t_f``, ``d_safe``, ``v_max``, ``a_max``), :func:`plan` finds Bézier
curves of degree N on ``[0, t_f]`` that

* start and end where asked with the asked velocities (simultaneous arrival at ``t_f``),
* keep every pair at least ``d_safe`` apart at every instant,
* keep ‖ṗ‖ ≤ v_max and ‖p̈‖ ≤ a_max at every instant (and z ≥ z_min, a climb speed
  ż ≤ v_up_max and a descent speed −ż ≤ v_down_max if given),

and minimise ``Σ_i ∫‖p̈_i‖² dt`` (or jerk). The decision variables are the free control
points: ``P_0``, ``P_N`` are the end points and ``P_1 = P_0 + v_0 t_f / N``,
``P_{N−1} = P_N − v_f t_f / N`` carry the boundary velocities. The cost is an exact quadratic
form ``Σ_axes Pᵀ H P`` with ``H = t_f · Dᵀ G D`` (``G`` the Bernstein Gram matrix, ``D`` the
derivative matrix); nothing is sampled in it.

Constraints are enforced at sample instants by SLSQP (with the limits tightened by
``solver.margin``), then **certified** on the whole interval with Bernstein branch and bound
(:mod:`tcpf_core.trajectories.separation`). When certification fails, the instants of the
violations are added to the samples and the problem is solved again from the current point;
after ``solver.max_rounds`` rounds the planner gives up with :class:`InfeasiblePlanError`
naming the violated constraint, the vehicles and the numbers. Obvious infeasibility (start or
end points closer than ``d_safe``, distances that ``v_max``/``a_max`` cannot cover in ``t_f``,
height changes that the vertical limits cannot cover) is reported before any optimisation.

The initial guess is the unconstrained optimum of each vehicle (a straight path) plus a
lateral/vertical detour for each pair that would come closer than ``d_safe``. The free control
points are rounded to 1 µm before certification (the certified curves are exactly the ones
written to scenario files). Everything is deterministic: the same spec gives the same control
points.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

from tcpf_core.trajectories import bernstein
from tcpf_core.trajectories.bezier import BezierCurve
from tcpf_core.trajectories.separation import (
    LimitCertificate,
    SeparationCertificate,
    Status,
    certify_limit,
    certify_separation,
)
from tcpf_core.trajectories.spec import PlanSpec, VehicleSpec
from tcpf_core.trajectories.trajectory import Trajectory

__all__ = [
    "InfeasiblePlanError",
    "Plan",
    "PlanCertificate",
    "PlannedVehicle",
    "SolverReport",
    "VehicleCertificate",
    "certify_plan",
    "cost_matrix",
    "plan",
]

FloatArray = NDArray[np.float64]


class InfeasiblePlanError(ValueError):
    """The planner cannot meet a constraint.

    Attributes
    ----------
    constraint
        ``"separation"``, ``"speed"``, ``"acceleration"``, ``"speed and acceleration"``,
        ``"altitude"`` or ``"vertical speed"``: the constraint that cannot be met.
    vehicles
        The vehicle ids involved (one for limits, two for separation).
    """

    def __init__(self, constraint: str, vehicles: tuple[int, ...], detail: str) -> None:
        self.constraint = constraint
        self.vehicles = vehicles
        self.detail = detail
        who = (
            f"vehicle {vehicles[0]}"
            if len(vehicles) == 1
            else "vehicles " + " and ".join(str(v) for v in vehicles)
        )
        super().__init__(f"infeasible: {constraint} constraint, {who}: {detail}")


@dataclass(frozen=True)
class PlannedVehicle:
    """The trajectory planned for one vehicle."""

    vehicle_id: int
    """Vehicle id."""
    curve: BezierCurve
    """Position curve on [0, t_f], ENU, m."""

    @property
    def trajectory(self) -> Trajectory:
        """The curve as a :class:`Trajectory`."""
        return Trajectory(self.curve)


@dataclass(frozen=True)
class VehicleCertificate:
    """Certified limits of one vehicle's planned trajectory."""

    vehicle_id: int
    """Vehicle id."""
    length_m: float
    """Path length, m (adaptive quadrature, 1e-6 m)."""
    speed: LimitCertificate
    """max ‖ṗ‖ against v_max, m/s."""
    acceleration: LimitCertificate
    """max ‖p̈‖ against a_max, m/s²."""
    z_min_m: float
    """Certified lower bound on the altitude (ENU z) along the curve, m."""
    climb: LimitCertificate | None = None
    """max ż against v_up_max, m/s (None without a climb limit)."""
    descent: LimitCertificate | None = None
    """max −ż against v_down_max, m/s (None without a descent limit)."""

    def vertical(self) -> tuple[tuple[str, str, LimitCertificate], ...]:
        """(what, limit name, certificate) of the vertical limits that were required."""
        out = []
        if self.climb is not None:
            out.append(("climbs", "v_up_max", self.climb))
        if self.descent is not None:
            out.append(("descends", "v_down_max", self.descent))
        return tuple(out)


@dataclass(frozen=True)
class PlanCertificate:
    """Certified verdicts for every constraint of a plan."""

    vehicles: tuple[VehicleCertificate, ...]
    """Per-vehicle speed, acceleration and altitude bounds."""
    pairs: tuple[SeparationCertificate, ...]
    """Per-pair certified minimum separation against d_safe."""
    z_floor_m: float | None
    """The altitude floor that was required (None if none)."""

    @property
    def ok(self) -> bool:
        """Whether every constraint is certified."""
        limits = all(
            v.speed.certified
            and v.acceleration.certified
            and all(c.certified for *_, c in v.vertical())
            for v in self.vehicles
        )
        floor = self.z_floor_m is None or all(v.z_min_m >= self.z_floor_m for v in self.vehicles)
        return limits and floor and all(p.certified for p in self.pairs)

    def violations(self) -> list[InfeasiblePlanError]:
        """One error per constraint that is not certified, worst (relative) first."""
        found: list[tuple[float, InfeasiblePlanError]] = []
        for p in self.pairs:
            if not p.certified:
                assert p.vehicles is not None
                found.append(
                    (
                        (p.d_m - p.lower_m) / p.d_m,
                        InfeasiblePlanError(
                            "separation",
                            p.vehicles,
                            f"come within {p.upper_m:.3f} m of each other at t = {p.t_min_s:.2f} s "
                            f"(certified minimum in [{p.lower_m:.3f}, {p.upper_m:.3f}] m), "
                            f"less than d_safe = {p.d_m:g} m",
                        ),
                    )
                )
        for v in self.vehicles:
            for name, c, unit in (
                ("speed", v.speed, "m/s"),
                ("acceleration", v.acceleration, "m/s²"),
            ):
                if not c.certified:
                    limit_name = "v_max" if name == "speed" else "a_max"
                    found.append(
                        (
                            (c.upper - c.limit) / c.limit,
                            InfeasiblePlanError(
                                name,
                                (v.vehicle_id,),
                                f"reaches {c.lower:.3f} {unit} at t = {c.t_max_s:.2f} s "
                                f"(certified maximum in [{c.lower:.3f}, {c.upper:.3f}] {unit}), "
                                f"more than {limit_name} = {c.limit:g} {unit}",
                            ),
                        )
                    )
            for what, limit_name, c in v.vertical():
                if not c.certified:
                    found.append(
                        (
                            (c.upper - c.limit) / c.limit,
                            InfeasiblePlanError(
                                "vertical speed",
                                (v.vehicle_id,),
                                f"{what} at {c.lower:.3f} m/s at t = {c.t_max_s:.2f} s "
                                f"(certified maximum in [{c.lower:.3f}, {c.upper:.3f}] m/s), "
                                f"more than {limit_name} = {c.limit:g} m/s",
                            ),
                        )
                    )
            if self.z_floor_m is not None and v.z_min_m < self.z_floor_m:
                found.append(
                    (
                        (self.z_floor_m - v.z_min_m) / max(abs(self.z_floor_m), 1.0),
                        InfeasiblePlanError(
                            "altitude",
                            (v.vehicle_id,),
                            f"descends to {v.z_min_m:.3f} m, below z_min = {self.z_floor_m:g} m",
                        ),
                    )
                )
        found.sort(key=lambda e: -e[0])
        return [e for _, e in found]


@dataclass(frozen=True)
class SolverReport:
    """How the optimisation went (deterministic: no wall-clock times)."""

    rounds: int
    """Solve-and-certify rounds used."""
    solves: int
    """SLSQP solves (working-set growth included)."""
    iterations: int
    """SLSQP iterations, summed over solves."""
    samples: int
    """Sample instants at the end (initial samples plus refinements)."""
    constraints: int
    """Sampled constraints in the last solve."""
    cost: float
    """Final value of the smoothness cost, m²/s³ (acceleration) or m²/s⁵ (jerk)."""
    message: str
    """SLSQP's message of the last solve."""


@dataclass(frozen=True)
class Plan:
    """A certified plan: one trajectory per vehicle of the spec, in spec order."""

    spec: PlanSpec
    """The spec that was planned."""
    vehicles: tuple[PlannedVehicle, ...]
    """The planned trajectories."""
    certificate: PlanCertificate
    """Certified verdicts (all certified: :func:`plan` raises otherwise)."""
    solver: SolverReport
    """Optimisation statistics."""

    def trajectories(self) -> dict[int, Trajectory]:
        """``{vehicle_id: Trajectory}``."""
        return {v.vehicle_id: v.trajectory for v in self.vehicles}


# ------------------------------------------------------------------------------- the cost


def cost_matrix(degree: int, t_f_s: float, order: int = 2) -> FloatArray:
    """``H`` with ``∫_0^{t_f} ‖d^r p/dt^r‖² dt = Σ_axes P[:, a]ᵀ H P[:, a]`` exactly.

    ``H = t_f · Dᵀ G D`` where ``D`` maps control points to those of the r-th time derivative
    and ``G`` is the Gram matrix of the Bernstein basis of degree ``N − r``.
    """
    if order > degree:
        return np.zeros((degree + 1, degree + 1))
    d = bernstein.derivative_matrix(degree, order) / t_f_s**order
    g = bernstein.gram_matrix(degree - order)
    return t_f_s * (d.T @ g @ d)


# ------------------------------------------------------------------------ certification


def certify_plan(
    spec: PlanSpec,
    curves: dict[int, BezierCurve],
    *,
    tol: float | None = None,
    early_exit: bool = False,
) -> PlanCertificate:
    """Certify every constraint of ``spec`` for ``curves`` (``{vehicle_id: curve}``)."""
    tol = spec.solver.bound_tol if tol is None else tol
    vehicles = []
    for vid, c in curves.items():
        speed = certify_limit(c.derivative(1), spec.v_max_m_s, tol=tol, early_exit=early_exit)
        acc = certify_limit(c.derivative(2), spec.a_max_m_s2, tol=tol, early_exit=early_exit)
        z_lo = bernstein.minimum(c.control_points[:, 2], c.t0_s, c.t1_s, tol=tol).lower
        vz = c.derivative(1).control_points[:, 2]
        climb = descent = None
        if spec.v_up_max_m_s is not None:
            climb = _certify_scalar_max(vz, c, spec.v_up_max_m_s, tol, early_exit)
        if spec.v_down_max_m_s is not None:
            descent = _certify_scalar_max(-vz, c, spec.v_down_max_m_s, tol, early_exit)
        vehicles.append(
            VehicleCertificate(
                vid, c.arc_length(1e-6).length_m, speed, acc, float(z_lo), climb, descent
            )
        )
    pairs = []
    for (i, a), (j, b) in itertools.combinations(curves.items(), 2):
        cert = certify_separation(a, b, spec.d_safe_m, tol_m=tol, early_exit=early_exit)
        pairs.append(
            SeparationCertificate(
                cert.lower_m,
                cert.upper_m,
                cert.t_min_s,
                cert.d_m,
                cert.status,
                cert.intervals,
                (i, j),
            )
        )
    return PlanCertificate(tuple(vehicles), tuple(pairs), spec.z_min_m)


def _certify_scalar_max(
    coeffs: FloatArray, curve: BezierCurve, limit: float, tol: float, early_exit: bool
) -> LimitCertificate:
    """Prove (or refute) ``max_t f(t) ≤ limit`` for the Bernstein coefficients of a scalar
    ``f`` on the curve's interval (a velocity component)."""
    enc = bernstein.maximum(
        coeffs,
        curve.t0_s,
        curve.t1_s,
        tol=tol,
        threshold=limit if early_exit else None,
        # the coefficients are N/t_f·(P_{k+1} − P_k) of rounded control points
        rounding=8.0 * np.finfo(np.float64).eps * float(np.max(np.abs(coeffs), initial=1.0)),
    )
    status: Status
    if enc.upper <= limit:
        status = "certified"
    elif enc.lower > limit:
        status = "violated"
    else:
        status = "undecided"
    return LimitCertificate(enc.lower, enc.upper, enc.t_s, float(limit), status, enc.intervals)


# ----------------------------------------------------------------------- feasibility checks


def _min_time_rest_to_rest(distance_m: float, v_max: float, a_max: float) -> float:
    """Shortest time to cover ``distance_m`` from rest to rest with |v| ≤ v_max, |a| ≤ a_max."""
    if distance_m >= v_max * v_max / a_max:
        return distance_m / v_max + v_max / a_max
    return 2.0 * math.sqrt(distance_m / a_max)


def _check_obvious(spec: PlanSpec) -> None:
    """Raise :class:`InfeasiblePlanError` for infeasibility visible from the spec alone."""
    t_f, d, v_max, a_max = spec.t_f_s, spec.d_safe_m, spec.v_max_m_s, spec.a_max_m_s2
    for va, vb in itertools.combinations(spec.vehicles, 2):
        for where, pa, pb in (
            ("start", va.start_enu_m, vb.start_enu_m),
            ("end", va.end_enu_m, vb.end_enu_m),
        ):
            gap = math.dist(pa, pb)
            if gap < d:
                raise InfeasiblePlanError(
                    "separation",
                    (va.id, vb.id),
                    f"{where} points are {gap:.3f} m apart, less than d_safe = {d:g} m",
                )
    for v in spec.vehicles:
        for where, vel in (("start", v.start_velocity_enu_m_s), ("end", v.end_velocity_enu_m_s)):
            speed = math.hypot(*vel)
            if speed > v_max:
                raise InfeasiblePlanError(
                    "speed",
                    (v.id,),
                    f"the {where} velocity has speed {speed:.3f} m/s, more than "
                    f"v_max = {v_max:g} m/s",
                )
        dist = math.dist(v.start_enu_m, v.end_enu_m)
        if dist > v_max * t_f:
            raise InfeasiblePlanError(
                "speed",
                (v.id,),
                f"covering {dist:.3f} m in t_f = {t_f:g} s needs an average speed of "
                f"{dist / t_f:.3f} m/s, more than v_max = {v_max:g} m/s",
            )
        if v.rest_to_rest:
            t_min = _min_time_rest_to_rest(dist, v_max, a_max)
            if t_min > t_f:
                if 2.0 * math.sqrt(dist / a_max) > t_f:
                    name = "acceleration"
                    why = f"a_max = {a_max:g} m/s²"
                else:
                    name = "speed and acceleration"
                    why = f"v_max = {v_max:g} m/s and a_max = {a_max:g} m/s²"
                raise InfeasiblePlanError(
                    name,
                    (v.id,),
                    f"covering {dist:.3f} m from rest to rest with {why} takes at least "
                    f"{t_min:.3f} s, more than t_f = {t_f:g} s",
                )
        _check_vertical(spec, v)
        if spec.z_min_m is not None:
            n = spec.degree
            z0, zf = v.start_enu_m[2], v.end_enu_m[2]
            fixed = (
                ("start point", z0),
                ("end point", zf),
                ("second control point", z0 + v.start_velocity_enu_m_s[2] * t_f / n),
                ("next-to-last control point", zf - v.end_velocity_enu_m_s[2] * t_f / n),
            )
            for what, z in fixed:
                if z < spec.z_min_m:
                    raise InfeasiblePlanError(
                        "altitude",
                        (v.id,),
                        f"the {what} is at z = {z:.3f} m, below z_min = {spec.z_min_m:g} m",
                    )


def _check_vertical(spec: PlanSpec, v: VehicleSpec) -> None:
    """Boundary vertical velocities and the height change against the vertical limits."""
    dz = v.end_enu_m[2] - v.start_enu_m[2]
    for limit, name, sign, what in (
        (spec.v_up_max_m_s, "v_up_max", 1.0, "climb"),
        (spec.v_down_max_m_s, "v_down_max", -1.0, "descent"),
    ):
        if limit is None:
            continue
        for where, vel in (("start", v.start_velocity_enu_m_s), ("end", v.end_velocity_enu_m_s)):
            if sign * vel[2] > limit:
                raise InfeasiblePlanError(
                    "vertical speed",
                    (v.id,),
                    f"the {where} velocity has a {what} speed of {abs(vel[2]):.3f} m/s, more "
                    f"than {name} = {limit:g} m/s",
                )
        height = sign * dz
        if height <= 0.0:
            continue
        t_min = height / limit
        if v.rest_to_rest and height >= limit * limit / spec.a_max_m_s2:
            t_min += limit / spec.a_max_m_s2  # |z̈| ≤ ‖p̈‖ ≤ a_max: accelerate and brake
        if t_min > spec.t_f_s:
            raise InfeasiblePlanError(
                "vertical speed",
                (v.id,),
                f"a {what} of {height:.3f} m with {name} = {limit:g} m/s takes at least "
                f"{t_min:.3f} s, more than t_f = {spec.t_f_s:g} s",
            )


# ----------------------------------------------------------------------------- the problem


class _Problem:
    """Decision variables, cost and sampled constraints of one planning problem.

    The free control points ``X`` (shape ``(n_v, n_free, 3)``, m) are parametrised around each
    vehicle's unconstrained optimum ``X*`` in coordinates that whiten the cost:
    ``X = X* + σ W z`` with ``H_ff = L Lᵀ`` (Cholesky), ``W = L⁻ᵀ``, so that
    ``J = J* + σ² ‖z‖²`` (exact). With ``σ² = J_ref`` the scaled cost ``J / J_ref`` has Hessian
    ``2 I``, which is what SLSQP's quasi-Newton update starts from.
    """

    def __init__(self, spec: PlanSpec) -> None:
        self.spec = spec
        n = spec.degree
        self.n = n
        self.t_f = spec.t_f_s
        self.ids = spec.vehicle_ids
        self.nv = len(spec.vehicles)
        self.free = np.arange(2, n - 1)
        self.fixed_rows = np.array([0, 1, n - 1, n])
        self.nf = self.free.size
        self.nx = self.nv * self.nf * 3
        fixed = np.empty((self.nv, 4, 3))
        for k, v in enumerate(spec.vehicles):
            p0 = np.array(v.start_enu_m)
            pn = np.array(v.end_enu_m)
            fixed[k, 0] = p0
            fixed[k, 1] = p0 + np.array(v.start_velocity_enu_m_s) * self.t_f / n
            fixed[k, 2] = pn - np.array(v.end_velocity_enu_m_s) * self.t_f / n
            fixed[k, 3] = pn
        self.fixed = fixed
        order = 2 if spec.objective == "acceleration" else 3
        self.h = cost_matrix(n, self.t_f, order)
        h_ff = self.h[np.ix_(self.free, self.free)]
        h_fx = self.h[np.ix_(self.free, self.fixed_rows)]
        if self.nf:
            chol = np.linalg.cholesky(h_ff)
            self.w = np.linalg.inv(chol).T  # X − X* = σ W z
            self.lt = chol.T  # z = Lᵀ (X − X*) / σ
            rhs = -np.einsum("rq,vqa->vra", h_fx, fixed)
            self.x_star = np.einsum("rq,vqa->vra", np.linalg.inv(h_ff), rhs)
        else:
            self.w = self.lt = np.zeros((0, 0))
            self.x_star = np.zeros((self.nv, 0, 3))
        self.j_star = self.cost_of_points(self.x_star)
        self.sigma = 1.0
        margin = spec.solver.margin
        self.d_plan = spec.d_safe_m * (1.0 + margin)
        self.v_plan = spec.v_max_m_s * (1.0 - margin)
        self.a_plan = spec.a_max_m_s2 * (1.0 - margin)
        self.vu_plan = None if spec.v_up_max_m_s is None else spec.v_up_max_m_s * (1.0 - margin)
        self.vd_plan = None if spec.v_down_max_m_s is None else spec.v_down_max_m_s * (1.0 - margin)
        pairs = list(itertools.combinations(range(self.nv), 2))
        self.pairs = np.array(pairs, dtype=int).reshape(-1, 2)
        # End points included: positions and velocities there are fixed by the boundary
        # conditions (checked before optimising), accelerations are not.
        self.s = np.linspace(0.0, 1.0, spec.solver.samples)
        self.b: dict[str, tuple[FloatArray, FloatArray]] = {}
        self._build_bases()

    # ------------------------------------------------------------------ scaling and samples

    def set_cost_scale(self, j_ref: float) -> None:
        """Choose σ² = ``j_ref`` (a typical cost increase over the unconstrained optimum)."""
        self.sigma = math.sqrt(j_ref)
        self._build_bases()

    def add_samples(self, s_new: FloatArray) -> None:
        """Merge new parameters in [0, 1] into the sample instants."""
        self.s = np.unique(np.concatenate([self.s, s_new]))
        self._build_bases()

    @property
    def interior(self) -> NDArray[np.bool_]:
        """Which samples lie strictly inside (0, 1)."""
        return (self.s > 0.0) & (self.s < 1.0)

    def _build_bases(self) -> None:
        n, t_f, s = self.n, self.t_f, self.s
        mats = {
            "p": bernstein.basis(n, s),
            "v": bernstein.basis(n - 1, s) @ bernstein.derivative_matrix(n, 1) / t_f,
            "a": bernstein.basis(n - 2, s) @ bernstein.derivative_matrix(n, 2) / t_f**2,
        }
        for name, mat in mats.items():
            free = mat[:, self.free]
            offset = np.einsum("kr,vra->vka", mat[:, self.fixed_rows], self.fixed)
            offset += np.einsum("kr,vra->vka", free, self.x_star)
            self.b[name] = (free @ (self.sigma * self.w), offset)

    # ------------------------------------------------------------------ variables

    def points(self, z: FloatArray) -> FloatArray:
        """Free control points (n_v, n_free, 3), m."""
        zz = z.reshape(self.nv, self.nf, 3)
        return self.x_star + self.sigma * np.einsum("rq,vqa->vra", self.w, zz)

    def variables(self, points: FloatArray) -> FloatArray:
        """Inverse of :meth:`points`."""
        return (np.einsum("rq,vqa->vra", self.lt, points - self.x_star) / self.sigma).reshape(-1)

    def control_points(self, z: FloatArray) -> FloatArray:
        """All control points (n_v, N + 1, 3), m."""
        p = np.empty((self.nv, self.n + 1, 3))
        p[:, self.fixed_rows] = self.fixed
        p[:, self.free] = self.points(z)
        return p

    def values(self, name: str, z: FloatArray) -> FloatArray:
        """Positions / velocities / accelerations at the samples: (n_v, n_samples, 3)."""
        free, offset = self.b[name]
        return np.einsum("kr,vra->vka", free, z.reshape(self.nv, self.nf, 3)) + offset

    # ------------------------------------------------------------------ cost

    def cost_of_points(self, free_points: FloatArray) -> float:
        """The smoothness cost J of the control points with these free rows, m²/s³ (or /s⁵)."""
        p = np.empty((self.nv, self.n + 1, 3))
        p[:, self.fixed_rows] = self.fixed
        p[:, self.free] = free_points
        return float(np.einsum("vqa,qr,vra->", p, self.h, p))

    def cost(self, z: FloatArray) -> tuple[float, FloatArray]:
        """Scaled cost ``J / σ²`` and its gradient (``J = J* + σ² ‖z‖²`` exactly)."""
        return self.j_star / self.sigma**2 + float(z @ z), 2.0 * z

    # ------------------------------------------------------------------ constraints

    def limit_constraints(
        self, name: str, limit: float, mask: NDArray[np.bool_], z: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """``1 − ‖value‖²/limit² ≥ 0`` at the masked (vehicle, sample) entries, with Jacobian."""
        vals = self.values(name, z)
        vv, kk = np.nonzero(mask)
        w = vals[vv, kk]
        g = 1.0 - np.sum(w * w, axis=1) / limit**2
        free, _ = self.b[name]
        jac = np.zeros((vv.size, self.nv, self.nf * 3))
        block = (-2.0 / limit**2) * free[kk][:, :, None] * w[:, None, :]
        jac[np.arange(vv.size), vv] = block.reshape(vv.size, self.nf * 3)
        return g, jac.reshape(vv.size, self.nx)

    def separation_constraints(
        self, mask: NDArray[np.bool_], z: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """``‖p_i − p_j‖²/d² − 1 ≥ 0`` at the masked (pair, sample) entries, with Jacobian."""
        pos = self.values("p", z)
        pp, kk = np.nonzero(mask)
        i, j = self.pairs[pp, 0], self.pairs[pp, 1]
        diff = pos[i, kk] - pos[j, kk]
        d2 = self.d_plan**2
        g = np.sum(diff * diff, axis=1) / d2 - 1.0
        free, _ = self.b["p"]
        block = ((2.0 / d2) * free[kk][:, :, None] * diff[:, None, :]).reshape(pp.size, -1)
        jac = np.zeros((pp.size, self.nv, self.nf * 3))
        rows = np.arange(pp.size)
        jac[rows, i] = block
        jac[rows, j] = -block
        return g, jac.reshape(pp.size, self.nx)

    def vertical_constraints(
        self, mask_up: NDArray[np.bool_], mask_down: NDArray[np.bool_], z: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """``1 − ż/v_up ≥ 0`` and ``1 + ż/v_down ≥ 0`` at the masked (vehicle, sample) entries
        (linear in the variables), with Jacobian."""
        vz = self.values("v", z)[:, :, 2]
        free, _ = self.b["v"]
        gs, jacs = [], []
        for mask, limit, sign in ((mask_up, self.vu_plan, 1.0), (mask_down, self.vd_plan, -1.0)):
            vv, kk = np.nonzero(mask)
            if limit is None or vv.size == 0:
                continue
            gs.append(1.0 - sign * vz[vv, kk] / limit)
            jac = np.zeros((vv.size, self.nv, self.nf, 3))
            jac[np.arange(vv.size), vv, :, 2] = (-sign / limit) * free[kk]
            jacs.append(jac.reshape(vv.size, self.nx))
        if not gs:
            return np.zeros(0), np.zeros((0, self.nx))
        return np.concatenate(gs), np.concatenate(jacs, axis=0)

    def floor_constraints(self) -> tuple[FloatArray, FloatArray] | None:
        """Linear ``(z_k − z_min)/d_safe ≥ 0`` on every free control point: ``(A, b)`` with
        constraint ``A z + b ≥ 0``; None without a floor."""
        if self.spec.z_min_m is None or self.nf == 0:
            return None
        scale = 1.0 / self.spec.d_safe_m
        a = np.zeros((self.nv, self.nf, self.nv, self.nf, 3))
        for v in range(self.nv):
            a[v, :, v, :, 2] = self.sigma * self.w * scale
        b = (self.x_star[:, :, 2] - self.spec.z_min_m) * scale
        return a.reshape(self.nv * self.nf, self.nx), b.reshape(-1)

    def all_slacks(self, z: FloatArray) -> dict[str, FloatArray]:
        """Normalised slacks of every sampled constraint: separation (pairs, k), speed and
        acceleration (n_v, k). Negative means violated at the planning limits."""
        pos = self.values("p", z)
        diff = pos[self.pairs[:, 0]] - pos[self.pairs[:, 1]]
        vel = self.values("v", z)
        acc = self.values("a", z)
        vz = vel[:, :, 2]
        unlimited = np.full(vz.shape, np.inf)
        return {
            "sep": np.sum(diff * diff, axis=2) / self.d_plan**2 - 1.0,
            "v": 1.0 - np.sum(vel * vel, axis=2) / self.v_plan**2,
            "a": 1.0 - np.sum(acc * acc, axis=2) / self.a_plan**2,
            "vu": unlimited if self.vu_plan is None else 1.0 - vz / self.vu_plan,
            "vd": unlimited if self.vd_plan is None else 1.0 + vz / self.vd_plan,
        }


# ----------------------------------------------------------------------------- initial guess


def _detours(prob: _Problem) -> FloatArray:
    """Free control points: straight unconstrained optima plus a detour for each pair that
    would come closer than d_safe (pushed apart along their closest-approach direction)."""
    x0 = prob.x_star.copy()
    if prob.nf == 0 or prob.nv < 2:
        return x0
    s = np.linspace(0.0, 1.0, 201)
    n = prob.n
    bp = bernstein.basis(n, s)
    pts = np.empty((prob.nv, n + 1, 3))
    pts[:, prob.fixed_rows] = prob.fixed
    pts[:, prob.free] = x0
    pos = np.einsum("kr,vra->vka", bp, pts)
    # velocity directions (up to the positive factor N / t_f)
    vel = np.einsum("kr,vra->vka", bernstein.basis(n - 1, s), np.diff(pts, axis=1))
    free_rows = prob.free
    push = np.zeros_like(x0)
    want = 1.25 * prob.d_plan
    for i, j in prob.pairs:
        diff = pos[i] - pos[j]
        dist = np.linalg.norm(diff, axis=1)
        k = int(np.argmin(dist))
        if dist[k] >= want:
            continue
        if dist[k] > 0.05 * prob.spec.d_safe_m:
            u = diff[k] / dist[k]
        else:
            rel = vel[i, k] - vel[j, k]
            u = np.cross(rel, np.array([0.0, 0.0, 1.0]))
            if np.linalg.norm(u) < 1e-9 * max(float(np.linalg.norm(rel)), 1.0):
                u = np.array([1.0, 0.0, 0.0])
            u = u / np.linalg.norm(u)
        w = np.exp(-((((free_rows / n) - s[k]) / 0.25) ** 2))
        gain = float(bp[k, free_rows] @ w)
        if gain <= 1e-12:
            continue
        bump = (0.5 * (want - dist[k]) / gain) * w[:, None] * u[None, :]
        push[i] += bump
        push[j] -= bump
    out = x0 + push
    if prob.spec.z_min_m is not None:
        out[:, :, 2] = np.maximum(out[:, :, 2], prob.spec.z_min_m)
    return out


# ------------------------------------------------------------------------------- the solve


def _solve(prob: _Problem, z: FloatArray, masks: dict[str, NDArray[np.bool_]]) -> Any:
    """One SLSQP solve with the masked sampled constraints (and the altitude floor)."""
    cache: dict[str, Any] = {}

    def evaluate(zz: FloatArray) -> tuple[FloatArray, FloatArray]:
        key = zz.tobytes()
        if cache.get("key") != key:
            parts = [
                prob.separation_constraints(masks["sep"], zz),
                prob.limit_constraints("v", prob.v_plan, masks["v"], zz),
                prob.limit_constraints("a", prob.a_plan, masks["a"], zz),
                prob.vertical_constraints(masks["vu"], masks["vd"], zz),
            ]
            cache["key"] = key
            cache["value"] = (
                np.concatenate([p[0] for p in parts]),
                np.concatenate([p[1] for p in parts], axis=0),
            )
        return cache["value"]

    constraints: list[dict[str, Any]] = []
    if sum(int(m.sum()) for m in masks.values()):
        constraints.append(
            {
                "type": "ineq",
                "fun": lambda zz: evaluate(zz)[0],
                "jac": lambda zz: evaluate(zz)[1],
            }
        )
    floor = prob.floor_constraints()
    if floor is not None:
        a, b = floor
        constraints.append({"type": "ineq", "fun": lambda zz: a @ zz + b, "jac": lambda zz: a})
    return minimize(
        prob.cost,
        z,
        jac=True,
        method="SLSQP",
        constraints=constraints,
        options={"maxiter": prob.spec.solver.max_iterations, "ftol": 1e-10},
    )


def _screen(prob: _Problem, z: FloatArray) -> dict[str, NDArray[np.bool_]]:
    """Working set: sampled constraints that are violated or could become active."""
    slack = prob.all_slacks(z)
    inside = prob.interior
    # separation slack is ‖D‖²/d² − 1: keep pairs closer than 1.5 d; limits: above 80 %
    # (vertical limits, linear in ż: also above 80 %).
    # Positions and velocities at the end points are fixed: no constraint there.
    return {
        "sep": (slack["sep"] < 1.25) & inside,
        "v": (slack["v"] < 0.36) & inside,
        "a": slack["a"] < 0.36,
        "vu": (slack["vu"] < 0.2) & inside,
        "vd": (slack["vd"] < 0.2) & inside,
    }


def _violated(prob: _Problem, z: FloatArray) -> dict[str, NDArray[np.bool_]]:
    """Sampled constraints violated at the planning limits (end points as in :func:`_screen`)."""
    slack = prob.all_slacks(z)
    inside = prob.interior
    return {
        "sep": (slack["sep"] < -1e-6) & inside,
        "v": (slack["v"] < -1e-6) & inside,
        "a": slack["a"] < -1e-6,
        "vu": (slack["vu"] < -1e-6) & inside,
        "vd": (slack["vd"] < -1e-6) & inside,
    }


_MAX_WORKING_SET_GROWTH = 8
"""SLSQP re-solves per round while sampled constraints outside the working set are violated."""


def plan(spec: PlanSpec) -> Plan:
    """Plan certified trajectories for ``spec``.

    Raises
    ------
    InfeasiblePlanError
        When a constraint cannot be met: the error names the constraint (``separation``,
        ``speed``, ``acceleration``, ``speed and acceleration``, ``altitude`` or
        ``vertical speed``), the vehicles and the numbers.
    """
    _check_obvious(spec)
    prob = _Problem(spec)
    start = _detours(prob)
    j0 = prob.cost_of_points(start)
    prob.set_cost_scale(max(j0 - prob.j_star, 0.01 * prob.j_star, 1e-9))
    z = prob.variables(start)
    masks = _screen(prob, z)
    solves = iterations = 0
    message = "no free control points"
    certificate: PlanCertificate | None = None
    rounds = 0
    last_constraints = 0
    for rounds in range(1, spec.solver.max_rounds + 1):  # noqa: B007 - reported below
        if prob.nf:
            # grow the working set until no sampled constraint is violated
            for _ in range(_MAX_WORKING_SET_GROWTH):
                res = _solve(prob, z, masks)
                solves += 1
                iterations += int(res.nit)
                message = str(res.message)
                last_constraints = sum(int(m.sum()) for m in masks.values())
                if not np.all(np.isfinite(res.x)):
                    message += " (non-finite iterate discarded)"
                    break
                z = np.asarray(res.x, dtype=np.float64)
                violated = _violated(prob, z)
                if not any((violated[k] & ~masks[k]).any() for k in masks):
                    break
                near = _screen(prob, z)
                masks = {k: masks[k] | near[k] | violated[k] for k in masks}
        certificate = certify_plan(spec, _curves(prob, z), early_exit=True)
        if certificate.ok:
            break
        _add_violation_samples(prob, certificate)
        masks = _screen(prob, z)
    assert certificate is not None
    curves = _curves(prob, z)
    final = certify_plan(spec, curves, early_exit=False)
    if not (certificate.ok and final.ok):
        worst = (final if not final.ok else certificate).violations()[0]
        raise InfeasiblePlanError(
            worst.constraint,
            worst.vehicles,
            f"{worst.detail}; no certified plan after {rounds} round{'s' * (rounds != 1)} "
            f"(SLSQP: {message})",
        )
    report = SolverReport(
        rounds=rounds,
        solves=solves,
        iterations=iterations,
        samples=int(prob.s.size),
        constraints=last_constraints,
        cost=prob.cost_of_points(np.stack([curves[v].control_points[prob.free] for v in prob.ids])),
        message=message,
    )
    vehicles = tuple(PlannedVehicle(vid, curves[vid]) for vid in spec.vehicle_ids)
    return Plan(spec, vehicles, final, report)


def _curves(prob: _Problem, z: FloatArray) -> dict[int, BezierCurve]:
    """The curves of ``z``, free control points rounded to 1 µm (what is certified and
    written; the fixed ones are kept exactly)."""
    pts = prob.control_points(z)
    pts[:, prob.free] = np.round(pts[:, prob.free], 6)
    return {vid: BezierCurve(pts[k], 0.0, prob.t_f) for k, vid in enumerate(prob.ids)}


def _add_violation_samples(prob: _Problem, cert: PlanCertificate) -> None:
    """Add the instants of the certified violations to the samples."""
    new_s = [p.t_min_s / prob.t_f for p in cert.pairs if not p.certified]
    for v in cert.vehicles:
        limits = (v.speed, v.acceleration, *(c for *_, c in v.vertical()))
        new_s.extend(c.t_max_s / prob.t_f for c in limits if not c.certified)
    s = np.array([x for x in new_s if 0.0 <= x <= 1.0])
    if s.size:
        prob.add_samples(s)
