"""The paper result, measured in the lockstep harness (issue 7, item 1).

The paper mission (``scenarios/paper_5quad.toml``) and the same disturbance without coordination
(a = 0: identical trajectories, initial offsets and pace), both flown in the lockstep harness and
read back through the report. Measured on the project machine (deterministic): spread 1.11 ms
with a = 3.75 against 186 ms with a = 0 (168×); final max|γ̇_i − γ̇_d| 0.0012; exact rate
0.560 1/s, observed unforced 0.535 1/s (the exact dynamics over the same window: 0.5345 1/s),
in flight 0.377 1/s; the paper's guaranteed λ_TC 1.3·10⁻¹⁰ 1/s.
"""

from __future__ import annotations

from types import ModuleType

import numpy as np

from tcpf_core.theory.bounds import theorem_bounds
from tcpf_core.theory.rates import exact_rate

SPREAD_REQUIRED_S = 0.05
"""The issue's (and the paper's figure's) requirement on the arrival spread."""


def test_the_fleet_arrives_together(paper) -> None:
    s = paper.summary
    assert s.arrival.not_arrived == ()
    assert s.arrival.spread_s <= SPREAD_REQUIRED_S, s.arrivals_s
    # The report's arrival instants are the agents' own (the harness's record agrees).
    for vid, t in paper.result.arrival_mission_s.items():
        assert abs(s.vehicle(vid).arrival_mission_s - t) <= 1e-6


def test_final_gamma_dot_error_is_small(paper) -> None:
    """max_i |γ̇_i − γ̇_d| at the last arrival ≤ 0.01 (1 % of γ̇_d).

    γ̇_d steps from 1 to 0.9 at 15.3 s; that step excites |γ̇_i − γ̇_d| ≈ 0.1, which the damping
    b = 4.82 1/s removes within ~1 s. What remains at the arrival is the path-following forcing:
    ᾱ_i feeds the vehicles' residual along-track errors (≈ 0.13 m as they brake onto the end
    points) into γ̈_i. Measured 0.0012; the bound is a tenth of the pace step, which a fleet
    that did not track γ̇_d (or whose γ̇ still carried the step) would exceed.
    """
    c = paper.summary.coordination
    assert c.final_max_gamma_dot_error <= 0.01
    assert max(abs(v.final_gamma_dot_error) for v in paper.summary.vehicles) <= 0.01


def test_without_coordination_the_same_disturbance_is_at_least_ten_times_worse(
    paper, uncoordinated
) -> None:
    sp, su = paper.scenario, uncoordinated.scenario
    # "The same disturbance": only the coupling gain differs.
    assert su.mission.gains.a == 0.0 and sp.mission.gains.a == 3.75
    assert su.mission.gains.b == sp.mission.gains.b
    for vid in sp.vehicle_ids:
        assert su.vehicle(vid).initial_offset_enu_m == sp.vehicle(vid).initial_offset_enu_m
        assert su.trajectory(vid) == sp.trajectory(vid)
    assert su.mission.pace == sp.mission.pace
    # ... and the vehicles did start with the same path-following errors.
    assert uncoordinated.summary.max_e_pf_m == paper.summary.max_e_pf_m
    # Everyone arrives in both, but without the coupling 10× further apart (measured 168×).
    assert uncoordinated.summary.arrival.not_arrived == ()
    assert uncoordinated.summary.arrival.spread_s >= 10 * paper.summary.arrival.spread_s
    cu, cp = uncoordinated.summary.coordination, paper.summary.coordination
    assert cu.final_max_gamma_diff_s >= 10 * cp.final_max_gamma_diff_s
    # No coupling, no convergence: the theory's exact rate is zero, no in-flight decay is seen.
    assert uncoordinated.summary.expected.exact_rate_per_s <= 1e-9
    assert cu.decay_in_flight is None


def test_observed_decay_matches_the_exact_dynamics(paper, cases: ModuleType) -> None:
    """‖ξ_TC‖ after the arrivals (ᾱ = 0): the flight *is* the theory's linear system.

    Tolerances:

    * observed unforced rate vs :func:`predicted_fit` (the exact dynamics propagated from the
      flight's own state over the same window): within 1 %. The agents integrate the law with
      RK4 steps cut at the switches, using neighbour samples one tick (10 ms) old extrapolated
      by their γ̇ — exact for this linear system up to O(γ̈ Δt²). Measured 0.02 %.
    * observed unforced rate vs the asymptotic exact rate −ln ρ(Φ)/P: within 10 %. The fit
      window is ~1 s long and the slowest modes of Φ are a complex pair (rate 0.560 1/s,
      0.34 rad/s) next to a second pair at 0.740 1/s, so ‖ξ_TC‖ over the window is not yet a
      pure exponential; the window's exact answer (above) is 0.5345 1/s = 0.954× the
      asymptotic rate.
    """
    s = paper.summary
    d = s.expected
    rate = exact_rate(paper.scenario.schedule, 3.75, 4.82)
    assert d.exact_rate_per_s == rate.rate_per_s and 0.55 < rate.rate_per_s < 0.57
    fit = s.coordination.decay_unforced
    assert fit is not None, s.coordination.decay_unforced_note
    assert fit.r_squared >= 0.99
    pred = cases.predicted_fit(paper.analysis.series, paper.scenario, fit)
    assert pred is not None
    assert abs(fit.rate_per_s / pred.rate_per_s - 1.0) <= 0.01, (fit, pred)
    assert abs(fit.rate_per_s / rate.rate_per_s - 1.0) <= 0.10, (fit, rate)


def test_the_papers_guarantee_holds_and_is_far_below_what_is_observed(paper) -> None:
    """The paper's λ_TC (Theorem 1 with Lemma 1's constants for T = 0.09 s, δ = 0.03 s) bounds
    the observed decay from below — trivially: it is 10⁻¹⁰ 1/s against the observed 0.38 1/s in
    flight. The in-flight rate is below the exact one (ᾱ keeps feeding path-following errors into
    the law; measured 0.67×)."""
    s = paper.summary
    sc = paper.scenario
    bounds = theorem_bounds(sc.n, 3.75, 4.82, sc.network.T_s, sc.network.delta_s)
    lam = s.expected.lambda_tc_paper_per_s
    assert lam is not None and np.isclose(lam, bounds.lambda_tc_paper_per_s, rtol=1e-12)
    assert 0 < lam < 1e-9
    flight = s.coordination.decay_in_flight
    assert flight is not None, s.coordination.decay_in_flight_note
    assert flight.r_squared >= 0.9
    assert lam < flight.rate_per_s < s.expected.exact_rate_per_s
    log10_lam = s.expected.log10_lambda_tc_paper
    assert log10_lam is not None and np.log10(s.expected.exact_rate_per_s) - log10_lam > 9
