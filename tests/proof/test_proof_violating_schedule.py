"""A schedule that violates Assumption 3 (issue 7, item 2): refused before flight, forced it
does not converge, and the ground station warns in flight.

The schedule (``mission_cases.split_groups``): the paper schedule without every edge between
{1, 2, 3} and {4, 5}. It is disconnected in the integral sense for *every* (T, δ) — the union
graph over all time has no spanning tree — not merely for a too-short claimed window (claiming
T = 0.06 s for the paper schedule, ``tests/gcs/test_mission_cli.py``, violates the claim while
the fleet still converges at the paper's rate). Each group agrees within itself; the groups'
consensus values, set by the initial disturbances (1, 2, 3 start ahead, 4 behind), never meet.
Measured in lockstep: spread 0.155 s (paper 0.0011 s), max|γ_i − γ_j| 0.10 s at 3 s and 0.139 s
at the last arrival, ‖ξ_TC‖ fitted after the arrivals at −0.0015 1/s (it grows); in SITL the gap
between the groups drifts from flight to flight (see the SITL test), so the non-convergence of
the outcome is checked in lockstep.

``tests/gcs/test_mission_cli.py`` already covers the refusal's wording and the *standing*
warning of a forced flight in SITL (on the T = 0.06 claim). What it cannot cover, because its
schedule converges, is the in-flight coordination-error warning and a report of a real
non-converging flight: the SITL test here flies the disconnected schedule through
``tcpf-gcs mission run --force``.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest
from fleet_helpers import assert_all_down, launch

from tcpf_core.ports import find_free_plan
from tcpf_core.theory.assumption3 import check_assumption3, min_window
from tcpf_gcs.cli import main
from tcpf_gcs.report import analyse

pytestmark = pytest.mark.wallclock

NOT_CONVERGING_RATE_PER_S = 0.05
"""|observed decay rate| below this is "no decay": a time constant ≥ 20 s, longer than the whole
mission (the paper's exact rate is 0.56 1/s, 11× this). Measured on the split schedule in
lockstep: −0.0015 1/s. (In SITL it depends on how large the gap between the groups still is,
see the SITL test: −0.003 to +0.009 1/s in most flights, +0.24 1/s in one whose gap had nearly
closed by chance.)"""


@pytest.fixture(scope="module")
def split_file(tmp_path_factory: pytest.TempPathFactory, cases: ModuleType) -> Path:
    text, removed = cases.split_groups(cases.paper_text())
    assert set(removed) == {(3, 5), (1, 5), (4, 2), (4, 3), (5, 2)}
    sc = cases.write_variant(text, tmp_path_factory.mktemp("split"), "split")
    assert sc.source is not None
    return Path(sc.source)


def test_the_schedule_is_disconnected_for_every_window(split) -> None:
    sched = split.scenario.schedule
    assert sched.union_edges == frozenset({(2, 1), (3, 2), (1, 3), (5, 4)})
    res = check_assumption3(sched, Fraction(9, 100), Fraction(3, 100))
    assert not res.holds
    assert res.counterexample is not None
    assert set(res.counterexample.unreachable) in ({4, 5}, {1, 2, 3})
    # No window length helps, however small the threshold: the union graph has no spanning tree.
    assert min_window(sched, Fraction(1, 10**6)) is None


def test_the_checker_says_so_before_flight(split_file: Path, capsys: Any) -> None:
    assert main(["topology", "check", str(split_file)]) == 1
    out = capsys.readouterr().out
    assert "FAILS" in out
    assert main(["topology", "check", str(split_file), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["holds"] is False and doc["T_min"] is None
    assert doc["delta_star"]["exact"] == "0"


def test_mission_run_refuses_it_unless_forced(split_file: Path, capsys: Any) -> None:
    nobody = find_free_plan(1, start=9000, step=300)  # no router there: nothing is contacted
    rc = main(["mission", "run", str(split_file), "--port-offset", str(nobody.offset)])
    out = capsys.readouterr()
    assert rc == 1
    assert "Assumption 3 does NOT hold for T = 0.09 s, δ = 0.03 s" in out.out
    assert "refused" in out.out and "--force" in out.out
    assert "cannot reach fleet" not in out.err  # refused before looking for the fleet


def _assert_not_converging(summary) -> None:
    """The report's verdict on a flight of the split schedule.

    "Not converging", from the summary: (1) no in-flight decay window — ‖ξ_TC‖ never falls to
    1/e of its peak; (2) after the arrivals (ᾱ = 0) ‖ξ_TC‖ neither decays nor grows faster than
    :data:`NOT_CONVERGING_RATE_PER_S`; (3) the final max|γ_i − γ_j| is at least half its peak
    (the paper's fleet ends at 1.4 % of its peak). Not "final ≥ its early value": the gap between
    the groups is a neutral mode, which path-following forcing moves either way — in SITL it
    shrank from 0.103 s at 3 s to 0.096 s at the last arrival while never decaying.
    """
    a3 = summary.expected.assumption3
    assert a3.claimed and a3.holds is False
    assert set(a3.unreachable) in ({4, 5}, {1, 2, 3})
    # The theory: ρ(Φ) = 1 (to rounding), no convergence.
    assert summary.expected.exact_rate_per_s <= 1e-9
    assert summary.expected.spectral_radius == pytest.approx(1.0, abs=1e-12)
    c = summary.coordination
    assert c.decay_in_flight is None
    assert "no convergence seen" in c.decay_in_flight_note
    if c.decay_unforced is not None:
        assert abs(c.decay_unforced.rate_per_s) <= NOT_CONVERGING_RATE_PER_S
    assert c.final_max_gamma_diff_s >= 0.5 * c.peak_max_gamma_diff_s
    assert summary.arrival.spread_s > 0.05


def test_forced_in_lockstep_the_report_shows_no_convergence(split, paper) -> None:
    s = split.summary
    _assert_not_converging(s)
    assert s.coordination.decay_unforced is not None  # the harness flies on after arrival
    # In lockstep the gap is not even below its value at 3 s (after the initial transient,
    # when the paper's fleet is at 0.039 s and falling).
    series = split.analysis.series
    early = float(np.interp(3.0, series.t_s, series.coordination_error_s))
    assert s.coordination.final_max_gamma_diff_s >= early
    # 100× the paper's final coordination error (measured 139×).
    assert s.coordination.final_max_gamma_diff_s >= 100 * (
        paper.summary.coordination.final_max_gamma_diff_s
    )
    # The removed links are silent; the kept ones carried γ as in the paper.
    assert {(lk.receiver, lk.sender) for lk in s.links.links} == {(2, 1), (3, 2), (1, 3), (5, 4)}
    assert all(lk.used > 0 for lk in s.links.links)


@pytest.fixture
def split_fleet(split_file: Path, tmp_path: Path) -> Iterator[Any]:
    launcher = launch(split_file, tmp_path / "run")
    try:
        launcher.up()
        yield launcher
    finally:
        launcher.down()
        assert_all_down(launcher)


WARN_COORD_MS = 90
"""The in-flight warning threshold of the SITL test (``--warn-coord-ms``; default 100 ms). The
paper's own fleet peaks at 71 ms; on the split schedule the coordination error peaked at
111–173 ms in nine SITL flights: 90 ms sits between, ≥ 19 ms from either."""


@pytest.mark.slow
def test_forced_in_sitl_the_gcs_warns_and_the_report_shows_why(
    split_fleet: Any, split_file: Path, capsys: Any, cases: ModuleType
) -> None:
    """The split schedule flown through ``tcpf-gcs mission run --force`` in SITL.

    What the SITL flight can show reliably is not the final spread. The gap between the groups
    is a neutral mode, and in SITL each flight has its own per-vehicle along-track biases
    (``test_proof_paper_sitl``) which move each group's pace by up to ~±50 ms over the mission:
    the gap at the arrival is whatever the biases made of the 0.14 s the disturbance set up:
    arrival spreads from 18 to 190 ms in nine flights. In two the spread (18 and 35 ms) met the
    0.05 s requirement by chance, and in the first of them ‖ξ_TC‖ after the arrivals was
    dominated by the decaying disagreement *within* the groups (rate +0.24 1/s). Non-convergence is
    therefore checked in lockstep (deterministic, above); here, what does not depend on chance:
    the verdict before flight, the in-flight warning (the error peaks at ~7 s, before the biases
    have acted much: 111–173 ms in nine flights), the report's verdict (Assumption 3 fails,
    ρ(Φ) = 1, exact rate 0), and that after the arrivals the fleet flew the exact linear system
    of *this* schedule (observed rate within 0.01 1/s of the window's exact answer).
    """
    L = split_fleet
    argv = ["mission", "run", str(split_file), "--force", "--no-land", "--json"]
    argv += ["--port-offset", str(L.plan.offset), "--start-lead-s", "1.5"]
    argv += ["--warn-coord-ms", str(WARN_COORD_MS)]
    rc = main(argv)
    out = capsys.readouterr()
    assert rc == 0, out.err  # forced, it flies, and every vehicle arrives
    doc = json.loads(out.out)
    assert "does NOT hold" in doc["assumption3"]
    assert sorted(doc["arrival_s"]) == ["1", "2", "3", "4", "5"]
    cases.keep_coordinating(L, max(doc["arrival_s"].values()))
    L.down()
    err = out.err
    # The verdict comes before anything flies ...
    assert err.index("Assumption 3 does NOT hold") < err.index("mission: arm\n")
    # ... and in flight the GCS warns that the fleet is not coordinating: the error exceeds the
    # threshold. Not "coordination error growing": that one also fires right after the start of
    # the paper's nominal flight (3 → 37 ms within 3 s, the designed transient), so it does not
    # tell a violating schedule apart.
    assert "WARNING: flying a schedule that violates its claim" in err
    fly_at = err.index("mission: fly\n")
    warned = [ln for ln in err[fly_at:].splitlines() if "WARNING: coordination error" in ln]
    assert any(ln.endswith(f"exceeds {WARN_COORD_MS} ms") for ln in warned), err
    a = analyse(L.run_dir)
    s = a.summary
    assert s.expected.assumption3.holds is False
    assert set(s.expected.assumption3.unreachable) in ({4, 5}, {1, 2, 3})
    assert s.expected.exact_rate_per_s <= 1e-9
    assert s.expected.spectral_radius == pytest.approx(1.0, abs=1e-12)
    fit = s.coordination.decay_unforced
    assert fit is not None, s.coordination.decay_unforced_note
    pred = cases.predicted_fit(a.series, a.run.scenario, fit)
    assert pred is not None and abs(fit.rate_per_s - pred.rate_per_s) <= 0.01, (fit, pred)
