"""The committed scenarios carry certified trajectories that their specs regenerate exactly."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from tcpf_core.scenario import load_scenario
from tcpf_core.topology import circulant_schedule
from tcpf_core.trajectories import FleetTrajectories, certify_plan, load_spec, plan
from tcpf_core.trajectories.scenario_block import BEGIN_MARKER, END_MARKER, render_block

NAMES = ("paper_5quad", "scale_10", "scale_20")


def committed_block(text: str) -> str:
    start = text.index(BEGIN_MARKER)
    end = text.index(END_MARKER) + len(END_MARKER) + 1
    return text[start:end]


@pytest.mark.parametrize("name", NAMES)
def test_committed_trajectories_are_certified(name: str) -> None:
    spec = load_spec(f"scenarios/{name}.plan.toml")
    sc = load_scenario(f"scenarios/{name}.toml")
    assert sc.has_trajectories
    assert sc.mission.t_f_s == spec.t_f_s
    assert set(sc.vehicle_ids) == set(spec.vehicle_ids)
    fleet = FleetTrajectories.from_scenario_configs(sc.trajectories, sc.mission.t_f_s)
    for v in spec.vehicles:
        tr = fleet[v.id]
        np.testing.assert_array_equal(tr.position(0.0), v.start_enu_m)
        np.testing.assert_array_equal(tr.position(spec.t_f_s), v.end_enu_m)
    cert = certify_plan(spec, {vid: fleet[vid].curve for vid in fleet.vehicle_ids})
    assert cert.ok, cert.violations()[:1]


def test_scale_scenarios_use_the_circulant_schedule() -> None:
    """The scale networks are ``circulant_schedule(n, (2, 5, 6), "0.03")`` (their rate and
    Assumption 3 are checked by tests/integration/test_scale.py)."""
    for n in (10, 20):
        sc = load_scenario(f"scenarios/scale_{n}.toml")
        assert sc.vehicle_ids == tuple(range(1, n + 1))
        assert sc.mission.fleet == f"scale{n}"
        assert [(p.at_s, p.rate) for p in sc.mission.pace] == [(0.0, 1.0)]
        assert all(v.initial_offset_enu_m == (0.0, 0.0, 0.0) for v in sc.vehicles)
        expected = circulant_schedule(n, (2, 5, 6), "0.03")
        assert [(s.graph.edges, s.duration_s) for s in sc.schedule.slots] == [
            (s.graph.edges, s.duration_s) for s in expected.slots
        ]
        assert (sc.network.T_s, sc.network.delta_s) == (Fraction(9, 100), Fraction(3, 100))


@pytest.mark.parametrize(
    "name", ["paper_5quad", "scale_10", pytest.param("scale_20", marks=pytest.mark.slow)]
)
def test_the_spec_plans_again_what_it_certifies(name: str) -> None:
    """Re-planning the committed spec gives a plan with every certified property of the
    committed one — the same end points, separation, speed, acceleration and altitude bounds
    certified by Bernstein bounds — and the same generated header. Not its control points: SLSQP's
    iterates depend on the CPU's floating point (another machine's BLAS converged 1 mm away;
    on one machine the output is bit-for-bit deterministic, see test_planner)."""
    spec_path = Path(f"scenarios/{name}.plan.toml")
    spec = load_spec(spec_path)
    sc = load_scenario(f"scenarios/{name}.toml")
    fresh = plan(spec)
    curves = {pv.vehicle_id: pv.curve for pv in fresh.vehicles}
    assert set(curves) == set(sc.vehicle_ids)
    cert = certify_plan(spec, curves)
    assert cert.ok, cert.violations()[:1]
    for v in spec.vehicles:
        np.testing.assert_array_equal(curves[v.id].control_points[0], v.start_enu_m)
        np.testing.assert_array_equal(curves[v.id].control_points[-1], v.end_enu_m)
    block = committed_block(sc.text)
    assert block.splitlines()[1] == render_block(fresh, spec_path.name).splitlines()[1]
