"""The planner: every constraint it is given holds (certified and densely sampled), and
infeasible specs fail naming the constraint."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from tcpf_core.trajectories import bernstein
from tcpf_core.trajectories.bezier import BezierCurve
from tcpf_core.trajectories.planner import InfeasiblePlanError, Plan, cost_matrix, plan
from tcpf_core.trajectories.separation import certify_separation
from tcpf_core.trajectories.spec import PlanSpec, SolverOptions, VehicleSpec, load_spec

PAPER_SPEC = "scenarios/paper_5quad.plan.toml"


@pytest.fixture(scope="module")
def paper_spec() -> PlanSpec:
    return load_spec(PAPER_SPEC)


@pytest.fixture(scope="module")
def paper_plan(paper_spec: PlanSpec) -> Plan:
    return plan(paper_spec)


def assert_satisfies(spec: PlanSpec, result: Plan) -> None:
    """Check every constraint of ``spec`` on ``result`` by dense sampling (independently of the
    certificates) and check that the certificates agree."""
    assert result.certificate.ok
    t = np.linspace(0.0, spec.t_f_s, 20001)
    by_id = {v.vehicle_id: v.trajectory for v in result.vehicles}
    assert tuple(by_id) == spec.vehicle_ids
    for v in spec.vehicles:
        tr = by_id[v.id]
        assert tr.t_f_s == spec.t_f_s and tr.degree == spec.degree
        # boundary conditions: positions exactly, velocities to rounding
        np.testing.assert_array_equal(tr.position(0.0), v.start_enu_m)
        np.testing.assert_array_equal(tr.position(spec.t_f_s), v.end_enu_m)
        np.testing.assert_allclose(tr.velocity(0.0), v.start_velocity_enu_m_s, atol=1e-9)
        np.testing.assert_allclose(tr.velocity(spec.t_f_s), v.end_velocity_enu_m_s, atol=1e-9)
        assert np.linalg.norm(tr.velocity(t), axis=1).max() <= spec.v_max_m_s
        assert np.linalg.norm(tr.acceleration(t), axis=1).max() <= spec.a_max_m_s2
        if spec.z_min_m is not None:
            assert tr.position(t)[:, 2].min() >= spec.z_min_m
        if spec.v_up_max_m_s is not None:
            assert tr.velocity(t)[:, 2].max() <= spec.v_up_max_m_s
        if spec.v_down_max_m_s is not None:
            assert -tr.velocity(t)[:, 2].min() <= spec.v_down_max_m_s
    for i, j in itertools.combinations(spec.vehicle_ids, 2):
        gap = np.linalg.norm(by_id[i].position(t) - by_id[j].position(t), axis=1)
        assert gap.min() >= spec.d_safe_m
    for c in result.certificate.pairs:
        assert c.certified and c.lower_m >= spec.d_safe_m
    for vc in result.certificate.vehicles:
        assert vc.speed.upper <= spec.v_max_m_s
        assert vc.acceleration.upper <= spec.a_max_m_s2
        for limit, c in ((spec.v_up_max_m_s, vc.climb), (spec.v_down_max_m_s, vc.descent)):
            assert (limit is None) == (c is None)
            if c is not None:
                assert c.certified and c.upper <= limit and c.limit == limit


def test_paper_mission_satisfies_every_constraint(paper_spec: PlanSpec, paper_plan: Plan) -> None:
    assert_satisfies(paper_spec, paper_plan)
    assert len(paper_plan.vehicles) == 5


def test_paper_mission_really_enforces_separation(paper_spec: PlanSpec) -> None:
    # the straight paths (start to end at the same pace) would close to 5.45 m
    curves = {
        v.id: BezierCurve(np.array([v.start_enu_m, v.end_enu_m]), 0.0, paper_spec.t_f_s)
        for v in paper_spec.vehicles
    }
    worst = min(
        certify_separation(curves[i], curves[j], paper_spec.d_safe_m).upper_m
        for i, j in itertools.combinations(curves, 2)
    )
    assert worst < 6.0
    # and the exchange really is a permutation of the start (x, z)
    starts = sorted((v.start_enu_m[0], v.start_enu_m[2]) for v in paper_spec.vehicles)
    ends = sorted((v.end_enu_m[0], v.end_enu_m[2]) for v in paper_spec.vehicles)
    assert starts == ends
    assert all(
        (v.start_enu_m[0], v.start_enu_m[2]) != (v.end_enu_m[0], v.end_enu_m[2])
        for v in paper_spec.vehicles
    )


def test_planning_is_deterministic(paper_spec: PlanSpec, paper_plan: Plan) -> None:
    again = plan(paper_spec)
    for a, b in zip(paper_plan.vehicles, again.vehicles, strict=True):
        np.testing.assert_array_equal(a.curve.control_points, b.curve.control_points)


def test_cost_matrix_is_the_exact_integral() -> None:
    rng = np.random.default_rng(0)
    p = rng.normal(size=(9, 3))
    t_f = 7.5
    x, w = np.polynomial.legendre.leggauss(12)
    t, w = 0.5 * t_f * (x + 1.0), 0.5 * t_f * w
    curve = BezierCurve(p, 0.0, t_f)
    for order in (2, 3):
        d = curve.derivative(order)(t)
        integral = float(np.sum(w[:, None] * d * d))
        h = cost_matrix(8, t_f, order)
        assert float(np.einsum("ka,kl,la->", p, h, p)) == pytest.approx(integral, rel=1e-12)
    assert not cost_matrix(2, t_f, 3).any()


def test_boundary_velocities_and_jerk_objective() -> None:
    spec = PlanSpec(
        t_f_s=15.0,
        d_safe_m=10.0,
        v_max_m_s=12.0,
        a_max_m_s2=4.0,
        degree=8,
        objective="jerk",
        vehicles=(
            VehicleSpec(1, (0.0, 0.0, 20.0), (0.0, 100.0, 20.0), (0.0, 5.0, 0.0), (0.0, 5.0, 0.0)),
            VehicleSpec(
                2, (-15.0, 0.0, 20.0), (15.0, 100.0, 20.0), (1.0, 5.0, 0.0), (0.0, 0.0, -1.0)
            ),
            VehicleSpec(3, (15.0, 0.0, 20.0), (-15.0, 100.0, 20.0)),
        ),
    )
    result = plan(spec)
    assert_satisfies(spec, result)


def test_altitude_floor_is_kept() -> None:
    spec = PlanSpec(
        t_f_s=20.0,
        d_safe_m=10.0,
        v_max_m_s=12.0,
        a_max_m_s2=4.0,
        z_min_m=8.0,
        vehicles=(
            VehicleSpec(1, (-6.0, 0.0, 10.0), (6.0, 120.0, 10.0)),
            VehicleSpec(2, (6.0, 0.0, 10.0), (-6.0, 120.0, 10.0)),
        ),
    )
    result = plan(spec)
    assert_satisfies(spec, result)
    for v in result.vehicles:  # the floor holds for the control points, hence the curve
        assert v.curve.control_points[:, 2].min() >= 8.0


def crossing_heights(**kw: object) -> PlanSpec:
    """Two vehicles swapping heights: 30 m down and 30 m up in 20 s (a minimum-acceleration
    curve peaks at about 2.3 m/s)."""
    base = {
        "t_f_s": 20.0,
        "d_safe_m": 10.0,
        "v_max_m_s": 12.0,
        "a_max_m_s2": 4.0,
        "vehicles": (
            VehicleSpec(1, (-6.0, 0.0, 40.0), (6.0, 100.0, 10.0)),
            VehicleSpec(2, (6.0, 0.0, 10.0), (-6.0, 100.0, 40.0)),
        ),
    }
    base.update(kw)
    return PlanSpec(**base)  # type: ignore[arg-type]


def test_vertical_speed_limits_are_kept() -> None:
    free = plan(crossing_heights())
    vz = [v.curve.derivative(1).control_points[:, 2] for v in free.vehicles]
    assert free.certificate.vehicles[0].climb is None  # no limit asked, none certified
    t = np.linspace(0.0, 20.0, 2001)
    fastest = max(abs(v.trajectory.velocity(t)[:, 2]).max() for v in free.vehicles)
    assert fastest > 2.0 and max(abs(c).max() for c in vz) > 2.0  # the limits below bind
    spec = crossing_heights(v_up_max_m_s=1.9, v_down_max_m_s=1.8)
    result = plan(spec)
    assert_satisfies(spec, result)
    climber, descender = result.certificate.vehicles[1], result.certificate.vehicles[0]
    assert climber.climb is not None and climber.climb.upper > 1.8  # really used
    assert descender.descent is not None and descender.descent.upper > 1.7


@pytest.mark.parametrize(
    ("kwargs", "vehicles", "numbers"),
    [
        (
            {"v_down_max_m_s": 1.4},
            (1,),
            ["descent of 30.000 m", "v_down_max = 1.4 m/s", "21.779 s", "t_f = 20 s"],
        ),
        ({"v_up_max_m_s": 1.0}, (2,), ["climb of 30.000 m", "v_up_max = 1 m/s", "30.250 s"]),
    ],
)
def test_height_change_beyond_the_vertical_limits_is_named(
    kwargs: dict, vehicles: tuple, numbers: list[str]
) -> None:
    with pytest.raises(InfeasiblePlanError) as info:
        plan(crossing_heights(**kwargs))
    err = info.value
    assert err.constraint == "vertical speed" and err.vehicles == vehicles
    assert str(err).startswith("infeasible: vertical speed constraint")
    for text in numbers:
        assert text in str(err)


def test_boundary_climb_speed_above_the_limit_is_named() -> None:
    spec = crossing_heights(
        v_up_max_m_s=2.5,
        vehicles=(
            VehicleSpec(1, (-6.0, 0.0, 40.0), (6.0, 100.0, 10.0)),
            VehicleSpec(2, (6.0, 0.0, 10.0), (-6.0, 100.0, 40.0), (0.0, 2.0, 3.0)),
        ),
    )
    with pytest.raises(InfeasiblePlanError, match=r"start velocity has a climb speed of 3\.000"):
        plan(spec)


def test_vertical_limit_beyond_a_curve_is_a_certified_violation() -> None:
    # 30 m at 1.6 m/s passes the time check (19.2 s < 20 s), but a degree-5 curve from rest to
    # rest cannot stay that flat: the certified violation is reported
    spec = crossing_heights(v_down_max_m_s=1.6, degree=5, solver=SolverOptions(max_rounds=2))
    with pytest.raises(InfeasiblePlanError) as info:
        plan(spec)
    err = info.value
    assert err.constraint == "vertical speed" and err.vehicles == (1,)
    assert "descends at" in str(err) and "v_down_max = 1.6 m/s" in str(err)
    assert "certified maximum" in str(err) and "no certified plan after" in str(err)


def test_degree_three_has_no_free_points() -> None:
    spec = PlanSpec(
        t_f_s=20.0,
        d_safe_m=10.0,
        v_max_m_s=12.0,
        a_max_m_s2=4.0,
        degree=3,
        vehicles=(
            VehicleSpec(1, (0.0, 0.0, 10.0), (0.0, 100.0, 10.0)),
            VehicleSpec(2, (20.0, 0.0, 10.0), (20.0, 100.0, 10.0)),
        ),
    )
    result = plan(spec)
    assert_satisfies(spec, result)
    assert result.solver.solves == 0


def two_vehicles(**kw: object) -> PlanSpec:
    base = {
        "t_f_s": 20.0,
        "d_safe_m": 10.0,
        "v_max_m_s": 12.0,
        "a_max_m_s2": 4.0,
        "vehicles": (
            VehicleSpec(1, (-6.0, 0.0, 20.0), (6.0, 100.0, 20.0)),
            VehicleSpec(2, (6.0, 0.0, 20.0), (-6.0, 100.0, 20.0)),
        ),
    }
    base.update(kw)
    return PlanSpec(**base)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "constraint", "vehicles", "numbers"),
    [
        ({"d_safe_m": 13.0}, "separation", (1, 2), ["12.000 m apart", "d_safe = 13 m"]),
        ({"v_max_m_s": 4.0}, "speed", (1,), ["5.036 m/s", "v_max = 4 m/s"]),
        ({"a_max_m_s2": 0.9}, "acceleration", (1,), ["a_max = 0.9 m/s²", "t_f = 20 s"]),
        (
            {"v_max_m_s": 6.0, "a_max_m_s2": 1.5},
            "speed and acceleration",
            (1,),
            ["v_max = 6 m/s", "a_max = 1.5 m/s²", "20.786 s"],
        ),
        ({"z_min_m": 25.0}, "altitude", (1,), ["z = 20.000 m", "z_min = 25 m"]),
    ],
)
def test_obviously_infeasible_specs_name_the_constraint(
    kwargs: dict, constraint: str, vehicles: tuple, numbers: list[str]
) -> None:
    with pytest.raises(InfeasiblePlanError) as info:
        plan(two_vehicles(**kwargs))
    err = info.value
    assert err.constraint == constraint
    assert err.vehicles == vehicles
    for text in numbers:
        assert text in str(err)
    assert str(err).startswith(f"infeasible: {constraint} constraint")


def test_boundary_speed_above_the_limit_is_named() -> None:
    spec = two_vehicles(
        vehicles=(
            VehicleSpec(1, (-6.0, 0.0, 20.0), (6.0, 100.0, 20.0), (0.0, 13.0, 0.0)),
            VehicleSpec(2, (6.0, 0.0, 20.0), (-6.0, 100.0, 20.0)),
        )
    )
    with pytest.raises(InfeasiblePlanError, match=r"start velocity has speed 13\.000 m/s") as info:
        plan(spec)
    assert info.value.constraint == "speed" and info.value.vehicles == (1,)


def test_infeasible_after_optimisation_names_a_certified_violation() -> None:
    # passes the bang-coast-bang time check (14.6 s < 15 s) but a degree-10 curve cannot
    # follow such a profile: the optimiser fails and the certified violation is reported
    spec = two_vehicles(
        t_f_s=15.0, v_max_m_s=8.0, solver=SolverOptions(max_rounds=1, max_iterations=30)
    )
    with pytest.raises(InfeasiblePlanError) as info:
        plan(spec)
    err = info.value
    assert err.constraint in ("separation", "speed", "acceleration")
    assert "certified" in str(err) and "no certified plan after 1 round " in str(err)
    assert "SLSQP" in str(err)


def test_equal_start_points_are_rejected_before_optimising() -> None:
    spec = two_vehicles(
        vehicles=(
            VehicleSpec(1, (0.0, 0.0, 20.0), (6.0, 100.0, 20.0)),
            VehicleSpec(2, (0.0, 0.0, 20.0), (-6.0, 100.0, 20.0)),
        )
    )
    with pytest.raises(InfeasiblePlanError, match=r"start points are 0\.000 m apart"):
        plan(spec)


def test_plan_certificate_matches_an_independent_bernstein_bound(paper_plan: Plan) -> None:
    # minimum altitude: independent per-coordinate bound of the curve
    for vc, pv in zip(paper_plan.certificate.vehicles, paper_plan.vehicles, strict=True):
        lo, _ = pv.curve.coordinate_bounds(1e-6)
        assert vc.z_min_m == pytest.approx(lo[2], abs=2e-3)
        e = bernstein.maximum(
            pv.curve.derivative(1).squared_norm_coefficients(), 0.0, pv.curve.t1_s, tol=1e-8
        )
        assert vc.speed.upper == pytest.approx(np.sqrt(e.upper), abs=2e-3)


def test_replacing_fields_keeps_the_spec_valid(paper_spec: PlanSpec) -> None:
    spec = dataclasses.replace(paper_spec, degree=7)
    result = plan(spec)
    assert_satisfies(spec, result)
