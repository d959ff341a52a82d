"""What the scenario promises before anything flies: the theory and the plan.

* the **exact rate** of ‖ξ_TC‖ for the scenario's schedule and gains
  (:func:`tcpf_core.theory.rates.exact_rate`; ᾱ = 0, constant γ̇_d);
* the paper's **guaranteed rate** λ_TC = λ/(6nk²) for the claimed (T, δ)
  (:func:`tcpf_core.theory.bounds.theorem_bounds`);
* whether **Assumption 3** holds for the claimed (T, δ)
  (:func:`tcpf_core.theory.assumption3.check_assumption3`), so a run forced onto a schedule that
  violates it says so;
* the **planned minimum separation**, certified by Bernstein bounds
  (:func:`tcpf_core.trajectories.separation.certify_fleet_separation`), and d_safe when known.

Everything here is a pure function of the scenario (and of d_safe, which scenario files do not
carry: the caller finds it, e.g. in the planner spec).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tcpf_core.scenario import Scenario
from tcpf_core.theory.assumption3 import check_assumption3
from tcpf_core.theory.bounds import theorem_bounds
from tcpf_core.theory.rates import exact_rate
from tcpf_core.trajectories import FleetTrajectories, certify_fleet_separation

__all__ = ["Assumption3Verdict", "PlannedSeparation", "ScenarioExpectations", "expectations"]


@dataclass(frozen=True)
class Assumption3Verdict:
    """Assumption 3 for the (T, δ) the scenario claims (``[network] T_s, delta_s``)."""

    claimed: bool
    """Whether the scenario claims a (T, δ) at all."""
    holds: bool | None
    """The exact verdict (``None`` if nothing is claimed)."""
    T_s: float | None
    """Window length T, s."""
    delta_s: float | None
    """Threshold δ, s."""
    delta_star_s: float | None
    """Largest δ that holds with this T, s."""
    first_failure_s: float | None
    """If it fails: the infimum of the failing window starts, s."""
    unreachable: tuple[int, ...]
    """If it fails: vehicles the best root cannot reach in a failing window."""


@dataclass(frozen=True)
class PlannedSeparation:
    """The certified minimum distance between the planned trajectories."""

    lower_m: float
    """Certified lower bound on min_{i<j, t} ‖p_d,i(t) − p_d,j(t)‖, m."""
    upper_m: float
    """A distance the planned curves reach (within 1 mm of the minimum), m."""
    pair: tuple[int, int]
    """The pair attaining it."""
    t_d_s: float
    """The virtual time t_d at which it is attained, s."""


@dataclass(frozen=True)
class ScenarioExpectations:
    """The theory's and the plan's numbers for a scenario."""

    exact_rate_per_s: float
    """Exact asymptotic decay rate of ‖ξ_TC‖, 1/s (≤ 0: no convergence)."""
    exact_time_constant_s: float
    """1/rate, s (inf if it does not converge)."""
    spectral_radius: float | None
    """ρ(Φ) of the one-period monodromy (periodic schedules)."""
    lambda_tc_paper_per_s: float | None
    """λ_TC = λ/(6nk²), the paper's guaranteed rate, 1/s (may underflow to 0)."""
    log10_lambda_tc_paper: float | None
    """log₁₀ λ_TC (finite when λ_TC underflows)."""
    lambda_tc_note: str
    """Why λ_TC is absent, or a caveat (empty otherwise)."""
    assumption3: Assumption3Verdict
    planned_separation: PlannedSeparation | None
    """``None`` for a single vehicle."""
    d_safe_m: float | None
    """Required separation, m, if known."""
    d_safe_source: str
    """Where d_safe came from (empty if unknown)."""


def _assumption3(scenario: Scenario) -> Assumption3Verdict:
    net = scenario.network
    if net.T_s is None or net.delta_s is None:
        return Assumption3Verdict(False, None, None, None, None, None, ())
    r = check_assumption3(scenario.schedule, net.T_s, net.delta_s)
    unreachable = r.counterexample.unreachable if r.counterexample is not None else ()
    return Assumption3Verdict(
        True,
        r.holds,
        float(r.T_s),
        float(r.delta_s),
        float(r.delta_star_s),
        float(r.first_failure_s) if r.first_failure_s is not None else None,
        tuple(unreachable),
    )


def expectations(
    scenario: Scenario, d_safe_m: float | None = None, d_safe_source: str = ""
) -> ScenarioExpectations:
    """The numbers to hold a run of ``scenario`` against.

    Parameters
    ----------
    d_safe_m
        The required separation, if known (scenario files do not record it).
    d_safe_source
        Where it came from, for the report.
    """
    g = scenario.mission.gains
    n = scenario.n
    if n >= 2:
        er = exact_rate(scenario.schedule, g.a, g.b)
        rate, rho = er.rate_per_s, er.spectral_radius
    else:
        rate, rho = math.nan, None
    tau = 1.0 / rate if rate > 0 else math.inf
    a3 = _assumption3(scenario)
    lam = log10_lam = None
    note = ""
    if n < 2:
        note = "a single vehicle has nothing to coordinate"
    elif not a3.claimed:
        note = "the scenario claims no (T, δ) (network.T_s, network.delta_s)"
    elif not g.a > 0:
        note = "a = 0: the theorem needs a > 0"
    else:
        tb = theorem_bounds(n, g.a, g.b, a3.T_s, a3.delta_s)  # type: ignore[arg-type]
        lam, log10_lam = tb.lambda_tc_paper_per_s, tb.log10_lambda_tc_paper
        if not a3.holds:
            note = "Assumption 3 fails for the claimed (T, δ): the bound is not a guarantee"
        elif not tb.gain_condition.holds:
            note = "the theorem's gain condition fails for these gains (docs/theory.md)"
    planned = None
    if n >= 2:
        fleet = FleetTrajectories.from_scenario_configs(
            scenario.trajectories, scenario.mission.t_f_s
        )
        trajs = {v: fleet[v] for v in scenario.vehicle_ids}
        certs = certify_fleet_separation(trajs, d_safe_m if d_safe_m is not None else 0.0)
        c = min(certs, key=lambda c: c.lower_m)
        assert c.vehicles is not None
        planned = PlannedSeparation(c.lower_m, c.upper_m, c.vehicles, c.t_min_s)
    return ScenarioExpectations(
        exact_rate_per_s=rate,
        exact_time_constant_s=tau,
        spectral_radius=rho,
        lambda_tc_paper_per_s=lam,
        log10_lambda_tc_paper=log10_lam,
        lambda_tc_note=note,
        assumption3=a3,
        planned_separation=planned,
        d_safe_m=d_safe_m,
        d_safe_source=d_safe_source if d_safe_m is not None else "",
    )
