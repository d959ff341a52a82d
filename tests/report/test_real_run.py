"""The report of a real lockstep run agrees with its logs, recomputed independently here."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from tcpf_core.scenario import Scenario
from tcpf_gcs.report import Report, build_report


def _flight(run: Path, vid: int) -> np.ndarray:
    return np.genfromtxt(
        run / "vehicles" / str(vid) / "flight.csv",
        delimiter=",",
        names=True,
        dtype=None,
        encoding="utf-8",
    )


def _summary(run: Path, vid: int) -> dict:
    return json.loads((run / "vehicles" / str(vid) / "summary.json").read_text())


@pytest.fixture(scope="module")
def flights(paper_run: Path, paper: Scenario) -> dict[int, np.ndarray]:
    return {v: _flight(paper_run, v) for v in paper.vehicle_ids}


@pytest.fixture(scope="module")
def report(paper_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Report:
    return build_report(paper_run, tmp_path_factory.mktemp("out"), figures=False)


def test_arrivals_and_spread_match_the_logs(
    report: Report, paper_run: Path, paper: Scenario, flights: dict[int, np.ndarray]
):
    t_f = paper.mission.t_f_s
    mine = {}
    for vid in paper.vehicle_ids:
        d = flights[vid]
        d = d[np.isfinite(d["gamma"])]
        k = int(np.searchsorted(d["gamma"], t_f))  # γ increases: first row with γ ≥ t_f
        seg = slice(k - 1, k + 1)
        mine[vid] = float(np.interp(t_f, d["gamma"][seg], d["t_mission_s"][seg]))
        assert _summary(paper_run, vid)["arrival_mission_s"] == pytest.approx(mine[vid], abs=1e-9)
        assert report.summary.vehicle(vid).arrival_mission_s == pytest.approx(mine[vid], abs=1e-9)
    spread = max(mine.values()) - min(mine.values())
    assert report.summary.arrival.spread_s == pytest.approx(spread, abs=1e-9)
    assert 0 < spread < 0.05
    doc = json.loads(report.summary_json.read_text())
    assert doc["arrival"]["spread_s"] == pytest.approx(spread, abs=1e-9)
    run_json = json.loads((paper_run / "run.json").read_text())
    for vid in paper.vehicle_ids:
        assert run_json["arrival_mission_s"][str(vid)] == pytest.approx(mine[vid], abs=1e-9)


def test_coordination_and_path_following_match_the_logs(
    report: Report, flights: dict[int, np.ndarray]
):
    ds = flights
    s = report.summary
    for vid, d in ds.items():
        mission = d[np.isfinite(d["t_mission_s"]) & (d["t_mission_s"] >= 0)]
        assert s.vehicle(vid).max_e_pf_m == pytest.approx(np.nanmax(mission["e_pf_m"]), abs=1e-12)
        assert s.max_e_pf_m >= s.vehicle(vid).max_e_pf_m
    # Lockstep agents tick together: rows align; the peak of max|γ_i − γ_j| over the rows.
    g = np.stack([d["gamma"] for d in ds.values()])
    ok = np.isfinite(g).all(axis=0)
    assert s.coordination.peak_max_gamma_diff_s == pytest.approx(np.ptp(g[:, ok], axis=0).max())
    # Final value: each γ_i interpolated at the last arrival.
    last = max(v.arrival_mission_s for v in s.vehicles)
    final = [np.interp(last, d["t_mission_s"][ok], d["gamma"][ok]) for d in ds.values()]
    assert s.coordination.final_max_gamma_diff_s == pytest.approx(np.ptp(final), abs=1e-12)
    assert s.coordination.final_max_gamma_diff_s < 0.01 < s.coordination.peak_max_gamma_diff_s


def test_min_separation_against_brute_force(
    report: Report, paper: Scenario, flights: dict[int, np.ndarray]
):
    pos = {}
    for vid in paper.vehicle_ids:
        d = flights[vid]
        pos[vid] = {
            round(float(r["t_mission_s"]), 6): (r["p_e_m"], r["p_n_m"], r["p_u_m"])
            for r in d
            if math.isfinite(r["t_mission_s"]) and math.isfinite(r["gamma"])
        }
    best = (math.inf, None, None)
    for i, j in itertools.combinations(paper.vehicle_ids, 2):
        for t in pos[i].keys() & pos[j].keys():
            dist = math.dist(pos[i][t], pos[j][t])
            if dist < best[0]:
                best = (dist, (i, j), t)
    fs = report.summary.flown_separation
    assert fs is not None
    assert fs.min_m == pytest.approx(best[0], abs=1e-9)
    assert fs.pair == best[1] and fs.t_s == pytest.approx(best[2], abs=1e-6)
    planned = report.summary.expected.planned_separation
    assert planned is not None and planned.lower_m == pytest.approx(10.095, abs=1e-3)
    assert report.summary.expected.d_safe_m == 10.0  # from scenarios/paper_5quad.plan.toml


def test_link_totals_match_the_summaries(report: Report, paper_run: Path, paper: Scenario):
    totals = dict.fromkeys(
        ("received", "dropped_by_schedule", "dropped_by_loss", "stale", "used"), 0
    )
    edges = set()
    for vid in paper.vehicle_ids:
        for j, counters in _summary(paper_run, vid)["links"].items():
            edges.add((vid, int(j)))
            for k in totals:
                totals[k] += counters[k]
    doc = json.loads(report.summary_json.read_text())
    assert doc["links"]["totals"] == totals
    assert {(lk["receiver"], lk["sender"]) for lk in doc["links"]["per_link"]} == edges
    assert edges == set(paper.schedule.union_edges)
    assert doc["links"]["silent"] == []
    assert totals["received"] > 0 and totals["dropped_by_schedule"] > totals["used"]


def test_observed_decay_against_the_theory(report: Report):
    """After the last arrival ᾱ = 0 and γ̇_d is constant: ‖ξ_TC‖ decays at the exact rate
    of the monodromy (up to the agents' 100 Hz sampling); in flight ᾱ slows it down; the
    paper's guarantee is ten orders of magnitude below both."""
    c, e = report.summary.coordination, report.summary.expected
    assert e.exact_rate_per_s == pytest.approx(0.560, abs=1e-3)
    assert c.decay_unforced is not None and c.decay_in_flight is not None
    assert c.decay_unforced.t_start_s > report.summary.arrival.last_s
    assert c.decay_unforced.rate_per_s == pytest.approx(e.exact_rate_per_s, rel=0.15)
    assert 0 < c.decay_in_flight.rate_per_s < e.exact_rate_per_s
    assert c.decay_in_flight.t_end_s <= c.pace_changes_s[0]
    assert e.lambda_tc_paper_per_s is not None and e.lambda_tc_paper_per_s < 1e-9
    assert e.assumption3.holds is True


DIMENSIONLESS = {
    "gamma_dot_error",
    "xi_tc",
    "xi_start",
    "xi_end",
    "r_squared",
    "spectral_radius",
    "ratio_to_exact",
    "log10_lambda_tc_paper",
    "log10_exact_over_lambda_tc",
}
COUNTS = {
    "samples",
    "mission_rows",
    "received",
    "dropped_by_schedule",
    "dropped_by_loss",
    "stale",
    "used",
    "receiver",
    "sender",
    "vehicles",
    "not_arrived",
    "flown_pair",
    "planned_pair",
    "unreachable",
    "silent",
}
UNITS = ("_s", "_m", "_per_s", "_per_s2", "_m_s")


def _numbers(doc, key=""):
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _numbers(v, k)
    elif isinstance(doc, list):
        for v in doc:
            yield from _numbers(v, key)
    elif isinstance(doc, int | float) and not isinstance(doc, bool):
        yield key, doc


def test_every_json_number_is_named_with_its_unit(report: Report):
    text = report.summary_json.read_text()
    doc = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    for key, _ in _numbers(doc):
        named = key.endswith(UNITS) or any(key.endswith(d) for d in DIMENSIONLESS)
        assert named or key in COUNTS or key.isdigit(), f"summary.json number {key!r} has no unit"
