"""Synthetic run directories with known answers: γ_i = t + c_i·e^{−rt}."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from report_synthetic import PAPER_PATH, write_synthetic_run

from tcpf_gcs.report import analyse, build_report
from tcpf_gcs.report.writers import summary_text

R = 0.5
C = (0.3, -0.2, 0.1, -0.4, 0.25)
T_F = 19.86
TEXT = PAPER_PATH.read_text(encoding="utf-8")
# flight.csv keeps 12 significant digits: γ ≈ 20 s is logged to ±5e-11 s, so a difference of
# two logged γ (or ‖Qγ‖ over five of them) is exact to about 2e-10 s and no better.
LOG_ATOL_S = 2e-10


def gamma(t: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    e = np.exp(-R * t)
    return t + C[k] * e, 1.0 - R * C[k] * e


def e_pf(t: np.ndarray, k: int) -> np.ndarray:
    return 0.1 * (k + 1) * np.exp(-t)


def exact_arrival(c: float) -> float:
    """Newton on t + c·e^{−rt} = t_f (independent of the report's interpolation)."""
    t = T_F
    for _ in range(50):
        f = t + c * math.exp(-R * t) - T_F
        t -= f / (1.0 - R * c * math.exp(-R * t))
    return t


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic_run(tmp_path_factory.mktemp("syn") / "run", TEXT, gamma, e_pf=e_pf)


def test_known_arrival_spread_and_decay_rate(synthetic: Path) -> None:
    s = analyse(synthetic).summary
    arrivals = [exact_arrival(c) for c in C]
    for k, v in enumerate(s.vehicles):
        assert v.arrival_mission_s == pytest.approx(arrivals[k], abs=1e-7)
    assert s.arrival.spread_s == pytest.approx(max(arrivals) - min(arrivals), abs=1e-7)
    assert s.arrival.not_arrived == ()
    # ᾱ = 0 and γ̇_d = 1 throughout: both windows see the pure exponential e^{−rt}.
    c = s.coordination
    assert c.decay_unforced is not None and c.decay_in_flight is not None
    assert c.decay_unforced.rate_per_s == pytest.approx(R, rel=1e-6)
    assert c.decay_in_flight.rate_per_s == pytest.approx(R, rel=1e-6)
    assert c.decay_in_flight.t_start_s == pytest.approx(1.0 / R, abs=0.011)  # peak/e at t = 1/r
    assert c.decay_unforced.r_squared > 0.999999
    # max|γ_i − γ_j| = (max c − min c)·e^{−rt}: peak at 0, final at the last arrival.
    width = max(C) - min(C)
    assert c.peak_max_gamma_diff_s == pytest.approx(width, rel=1e-12)
    assert c.t_peak_max_gamma_diff_s == 0.0
    assert c.final_instant_rule == "last arrival"
    assert c.final_instant_s == pytest.approx(max(arrivals), abs=1e-7)
    assert c.final_max_gamma_diff_s == pytest.approx(width * math.exp(-R * max(arrivals)), rel=1e-5)
    # Path following: ‖e_PF,k‖ = 0.1(k+1)e^{−t}.
    for k, v in enumerate(s.vehicles):
        assert v.max_e_pf_m == pytest.approx(0.1 * (k + 1))
        assert v.t_max_e_pf_s == 0.0
        assert v.final_e_pf_m == pytest.approx(0.1 * (k + 1) * math.exp(-arrivals[k]), rel=1e-3)


def test_xi_tc_matches_the_closed_form(synthetic: Path) -> None:
    a = analyse(synthetic)
    t = a.series.t_s
    c = np.array(C)
    # ‖Qγ‖ = ‖γ − mean(γ)‖ (QᵀQ = I − 11ᵀ/n) and γ̇ − 1 = −r c e^{−rt}.
    amp = math.sqrt(float(np.sum((c - c.mean()) ** 2)) + R**2 * float(np.sum(c**2)))
    np.testing.assert_allclose(
        a.series.xi_tc_norm, amp * np.exp(-R * t), rtol=1e-8, atol=LOG_ATOL_S
    )


def test_unaligned_clocks_are_interpolated(tmp_path: Path) -> None:
    """SITL-like: every agent ticks at its own instants; the grid interpolation keeps the
    known answers."""
    run = write_synthetic_run(
        tmp_path / "run", TEXT, gamma, time_offsets_s=(0.0, 0.003, 0.007, 0.001, 0.005)
    )
    a = analyse(run)
    s = a.summary
    arrivals = [exact_arrival(c) for c in C]
    assert s.arrival.spread_s == pytest.approx(max(arrivals) - min(arrivals), abs=1e-7)
    assert s.coordination.decay_unforced is not None
    assert s.coordination.decay_unforced.rate_per_s == pytest.approx(R, rel=1e-4)
    t = a.series.t_s
    assert t[0] == pytest.approx(0.007)  # the latest first row
    width = max(C) - min(C)
    np.testing.assert_allclose(
        a.series.coordination_error_s, width * np.exp(-R * t), rtol=1e-4, atol=0
    )


def test_a_vehicle_that_never_arrives(tmp_path: Path) -> None:
    def slow(t: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        if k == 2:
            return 0.5 * t, np.full_like(t, 0.5)
        return gamma(t, k)

    run = write_synthetic_run(tmp_path / "run", TEXT, slow)
    r = build_report(run, tmp_path / "out", figures=False)
    s = r.summary
    assert s.arrival.not_arrived == (3,)
    assert math.isnan(s.arrival.spread_s)
    assert s.coordination.final_instant_rule == "end of data"
    doc = json.loads(r.summary_json.read_text())
    assert doc["arrival"]["spread_s"] is None
    assert doc["arrival"]["all_arrived"] is False and doc["arrival"]["not_arrived"] == [3]
    assert doc["arrival"]["instants_mission_s"]["3"] is None
    assert "not all arrived: 3 never reached t_f" in r.summary_txt.read_text()
    # The coordination error grows: no in-flight decay is claimed.
    assert s.coordination.decay_in_flight is None
    assert "no convergence" in s.coordination.decay_in_flight_note


def test_rows_after_a_hand_over_are_not_coordination(tmp_path: Path) -> None:
    """After LAND/HOLD/a failsafe the agent logs γ frozen (phase HANDED_OVER): those rows
    leave the mission, they are not a coordination error."""

    def frozen(t: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        g, gd = gamma(t, k)
        if k == 1:
            stop = int(np.searchsorted(t, 15.0))
            g[stop:], gd[stop:] = g[stop - 1], gd[stop - 1]
        return g, gd

    def phases(t: np.ndarray, k: int) -> list[str]:
        return ["HANDED_OVER" if k == 1 and x >= 15.0 else "RUNNING" for x in t]

    run = write_synthetic_run(tmp_path / "run", TEXT, frozen, phases=phases)
    a = analyse(run)
    s = a.summary
    assert s.arrival.not_arrived == (2,)
    assert any("vehicle 2 left the mission before arriving" in w for w in s.warnings)
    assert a.series.t_s[-1] == pytest.approx(14.99)
    width = max(C) - min(C)
    np.testing.assert_allclose(
        a.series.coordination_error_s, width * np.exp(-R * a.series.t_s), rtol=1e-9, atol=LOG_ATOL_S
    )


def test_schedule_violating_assumption3_is_reported(tmp_path: Path) -> None:
    """A forced run on a schedule that breaks Assumption 3 says so, and the theory shows that
    the coordination error does not converge."""
    one_graph = TEXT.replace('[[network.slots]]\ngraph = "D2"\nduration_s = 0.03\n\n', "").replace(
        '[[network.slots]]\ngraph = "D3"\nduration_s = 0.03\n\n', ""
    )
    assert one_graph.count("[[network.slots]]") == 1
    run = write_synthetic_run(tmp_path / "run", one_graph, gamma, t_end_s=3.0)
    s = analyse(run).summary
    a3 = s.expected.assumption3
    assert a3.claimed and a3.holds is False
    assert a3.first_failure_s == 0.0
    assert a3.unreachable  # D1 alone is not connected
    assert abs(s.expected.exact_rate_per_s) < 1e-9  # ρ(Φ) = 1: no convergence
    assert "Assumption 3 fails" in s.expected.lambda_tc_note
    assert "Assumption 3 (T = 0.09 s, δ = 0.03 s): FAILS" in summary_text(s)


def test_a_claim_too_tight_for_the_paper_schedule(tmp_path: Path) -> None:
    text = TEXT.replace("T_s = 0.09", "T_s = 0.06")
    run = write_synthetic_run(tmp_path / "run", text, gamma, t_end_s=3.0)
    a3 = analyse(run).summary.expected.assumption3
    assert a3.holds is False and a3.T_s == 0.06 and a3.delta_star_s == 0.015


def test_no_claimed_window(tmp_path: Path) -> None:
    text = TEXT.replace("T_s = 0.09", "").replace("delta_s = 0.03", "")
    run = write_synthetic_run(tmp_path / "run", text, gamma, t_end_s=3.0)
    e = analyse(run).summary.expected
    assert not e.assumption3.claimed and e.assumption3.holds is None
    assert e.lambda_tc_paper_per_s is None and "claims no (T, δ)" in e.lambda_tc_note
    assert e.exact_rate_per_s == pytest.approx(0.560, abs=1e-3)  # needs no claim
