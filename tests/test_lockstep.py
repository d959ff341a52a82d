"""The lockstep harness: the paper mission end to end, both controller modes, determinism."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from tcpf_core.scenario import load_scenario
from tcpf_gcs.lockstep import run_lockstep

PAPER = load_scenario("scenarios/paper_5quad.toml")


def _flight(run: Path, vid: int) -> np.ndarray:
    return np.genfromtxt(
        run / "vehicles" / str(vid) / "flight.csv",
        delimiter=",",
        names=True,
        dtype=None,
        encoding="utf-8",
    )


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("lockstep") / "paper"
    return run_lockstep(PAPER, out), out


def test_paper_mission_arrives_together(paper_run) -> None:
    result, out = paper_run
    assert all(t is not None for t in result.arrival_mission_s.values())
    assert result.arrival_spread_s <= 0.05
    run = json.loads((out / "run.json").read_text())
    assert run["kind"] == "lockstep" and run["vehicles"] == [1, 2, 3, 4, 5]
    assert (out / "scenario.toml").read_text() == PAPER.text


def test_paper_logs_tell_the_same_story(paper_run) -> None:
    result, out = paper_run
    for vid in PAPER.vehicle_ids:
        d = _flight(out, vid)
        running = d[d["phase"] == "RUNNING"]
        # The initial path-following error (the scenario's offsets) shrinks to well under 1 m.
        assert running["e_pf_m"][0] > 1.5
        late = running[(running["t_mission_s"] > 5) & (running["t_mission_s"] < 10)]
        assert late["e_pf_m"].max() < 1.0
        # γ̇ tracks γ̇_d = 0.9 after the pace change at 15.3 s.
        after = d[(d["t_mission_s"] > 17.5) & (d["t_mission_s"] < 19.5)]
        assert np.all(np.abs(after["gamma_dot"] - 0.9) < 0.05)
        summary = json.loads((out / "vehicles" / str(vid) / "summary.json").read_text())
        assert summary["arrival_mission_s"] == pytest.approx(result.arrival_mission_s[vid])
        for j, counters in summary["links"].items():
            assert int(j) in PAPER.schedule.in_neighbours[vid]
            # Every sample that reached the agent was either used or dropped by the schedule:
            # an edge is active one slot in three.
            assert counters["dropped_by_schedule"] > counters["received"] / 2
            assert counters["dropped_by_loss"] == 0 and counters["stale"] == 0
    # The coordination errors γ_i − γ_j shrink by orders of magnitude from their peak.
    g = np.stack([_flight(out, v)["gamma"] for v in PAPER.vehicle_ids])
    t = _flight(out, 1)["t_mission_s"]
    ok = np.isfinite(g).all(axis=0)
    spread = np.ptp(g[:, ok], axis=0)
    tt = t[ok]
    assert spread[(tt > 0) & (tt < 3)].max() > 10 * spread[(tt > 12) & (tt < 15)].max()


@pytest.mark.parametrize("controller", ["position", "rates"])
def test_controller_converges_from_offsets(controller: str, tmp_path: Path) -> None:
    sc = dataclasses.replace(PAPER, agent=dataclasses.replace(PAPER.agent, controller=controller))
    run_lockstep(sc, tmp_path, max_mission_s=5.0, margin_s=0.0)
    for vid in sc.vehicle_ids:
        d = _flight(tmp_path, vid)
        r = d[d["phase"] == "RUNNING"]
        assert r["e_pf_m"][0] > 1.5
        assert r["e_pf_m"][r["t_mission_s"] > 4.0].max() < 1.0
        if controller == "rates":
            r = r[2:]  # the first tick still carries the last READY (position) setpoint
            assert np.isfinite(r["sp_thrust"]).all() and np.isnan(r["sp_pos_n_m"]).all()
        else:
            assert np.isfinite(r["sp_pos_n_m"]).all()


def test_lockstep_is_deterministic(tmp_path: Path) -> None:
    # (keeping the rounds' timings, for the benchmarks, changes nothing either)
    a = run_lockstep(PAPER, tmp_path / "a", max_mission_s=2.0, margin_s=0.0, keep_rounds=True)
    b = run_lockstep(PAPER, tmp_path / "b", max_mission_s=2.0, margin_s=0.0)
    assert a.final_gamma == b.final_gamma
    assert a.timing is not None and b.timing is not None and b.timing.per_round is None
    assert a.timing.per_round is not None and len(a.timing.per_round) == a.timing.rounds
    for vid in PAPER.vehicle_ids:
        fa = (tmp_path / "a" / "vehicles" / str(vid) / "flight.csv").read_bytes()
        fb = (tmp_path / "b" / "vehicles" / str(vid) / "flight.csv").read_bytes()
        assert fa == fb


CUT_VEHICLE = 2
CUT_FROM_S, CUT_UNTIL_S = 5.0, 7.0


class _CutLink:
    """Cut vehicle 2's link between mission times 5 s and 7 s; record its vehicle's modes."""

    def __init__(self) -> None:
        self.modes: list[tuple[float, str]] = []

    def __call__(self, h) -> None:
        t = h.agents[1].mission_time()
        h.links[CUT_VEHICLE].connected = not (CUT_FROM_S <= t < CUT_UNTIL_S)
        self.modes.append((t, h.vehicles[CUT_VEHICLE].telemetry_view().flight_mode.name))


@pytest.fixture(scope="module")
def cut_run(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("lockstep") / "cut"
    cut = _CutLink()
    return run_lockstep(PAPER, out, on_round=cut), out, cut.modes


def test_a_cut_link_suspends_and_resumes_coordination(cut_run) -> None:
    result, out, modes = cut_run
    texts = [e[4] for e in result.events if e[1] == CUT_VEHICLE]
    order = ["MAVLink link lost", "coordination suspended", "MAVLink link back"]
    at = [next(i for i, t in enumerate(texts) if s in t) for s in order]
    assert at == sorted(at), texts
    # OFFBOARD asked for once, after the link is back (its failsafe held the vehicle).
    reengaged = [i for i, t in enumerate(texts) if "re-engaging OFFBOARD" in t]
    assert len(reengaged) == 1 and reengaged[0] > at[-1], texts
    assert any("coordination resumed" in t for t in texts[at[-1] :]), texts
    d = _flight(out, CUT_VEHICLE)
    # The vehicle's offboard-loss failsafe held it during the cut; OFFBOARD again after it.
    assert {m for t, m in modes if CUT_FROM_S + 1.5 < t < CUT_UNTIL_S} == {"AUTO_LOITER"}
    assert {m for t, m in modes if t > CUT_UNTIL_S + 0.5} == {"OFFBOARD"}
    lost = d[d["link_ok"] == 0]
    # Lost one link timeout (1 s) after the cut, back within a tick of the restore.
    assert CUT_FROM_S + 0.9 <= lost["t_mission_s"].min() <= CUT_FROM_S + 1.1
    assert CUT_UNTIL_S - 0.1 <= lost["t_mission_s"].max() <= CUT_UNTIL_S + 0.1
    # While suspended γ is frozen and nothing of it is exchanged.
    assert np.ptp(lost["gamma"]) == 0.0
    for j in PAPER.vehicle_ids:
        if j == CUT_VEHICLE:
            continue
        dj = _flight(out, j)
        mid = dj[(dj["t_mission_s"] > CUT_FROM_S + 1.5) & (dj["t_mission_s"] < CUT_UNTIL_S)]
        assert all(str(CUT_VEHICLE) not in r.strip("{}").split(";") for r in mid["neighbours"])
    # Once back, the fleet re-synchronises and arrives together.
    assert all(t is not None for t in result.arrival_mission_s.values())
    assert result.arrival_spread_s <= 0.1
