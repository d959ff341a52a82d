"""``tcpf-gcs topology check``: Assumption 3, its constants, exact rate, consensus weights."""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from decimal import Decimal
from fractions import Fraction
from typing import Any

from rich.console import Console
from rich.table import Table

from tcpf_core.scenario import Scenario, load_scenario
from tcpf_core.theory.assumption3 import Assumption3Result, check_assumption3, max_delta, min_window
from tcpf_core.theory.bounds import TheoremBounds, max_laplacian_norm, theorem_bounds
from tcpf_core.theory.rates import ConsensusWeights, ExactRate, consensus_weights, exact_rate
from tcpf_gcs.cli import EXIT_BAD_INPUT, EXIT_FAIL, EXIT_OK

__all__ = ["TopologyReport", "register", "topology_report"]


def register(sub: argparse._SubParsersAction) -> None:
    """Install ``topology check``."""
    p = sub.add_parser("topology", help="link-schedule tools (Assumption 3, rates)")
    tsub = p.add_subparsers(dest="topology_command", metavar="ACTION", required=True)
    c = tsub.add_parser(
        "check",
        help="decide Assumption 3 and report T_min, δ*, the paper's bounds and the exact rate",
        description=(
            "Decide exactly whether ∫_t^{t+T} L contains a δ-spanning tree for every t ≥ 0. "
            "T and δ default to the scenario's [network] T_s and delta_s. "
            "Exit status: 0 holds, 1 fails, 2 bad input."
        ),
    )
    c.add_argument("scenario", help="scenario TOML file")
    c.add_argument("--T", dest="T", metavar="SECONDS", help="window length T (exact decimal)")
    c.add_argument("--delta", metavar="SECONDS", help="edge threshold δ (exact decimal)")
    c.add_argument("--json", action="store_true", help="print a JSON document instead of tables")
    c.set_defaults(handler=_run_check)


@dataclass(frozen=True)
class TopologyReport:
    """Everything ``topology check`` computes for a scenario."""

    scenario: Scenario
    T_s: Fraction | None
    delta_s: Fraction | None
    result: Assumption3Result | None
    delta_star_s: Fraction | None
    worst_window_s: Fraction | None
    T_min_s: Fraction | None
    T_min_feasible: bool
    bounds: TheoremBounds | None
    max_laplacian_norm: float
    rate: ExactRate | None
    weights: ConsensusWeights | None

    @property
    def holds(self) -> bool:
        """The verdict (without T and δ: whether some positive δ works for the given T, or
        some finite T for the given δ)."""
        if self.result is not None:
            return self.result.holds
        if self.T_s is not None:
            return self.delta_star_s is not None and self.delta_star_s > 0
        return self.T_min_feasible


def _parse_seconds(text: str | None, name: str) -> Fraction | None:
    if text is None:
        return None
    try:
        value = Fraction(text)
    except (ValueError, ZeroDivisionError) as exc:
        raise argparse.ArgumentTypeError(f"{name}: not a number: {text!r}") from exc
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{name}: must be > 0, got {text}")
    return value


def topology_report(
    scenario: Scenario, T_s: Fraction | None = None, delta_s: Fraction | None = None
) -> TopologyReport:
    """Compute the report for ``scenario`` (T, δ default to its ``[network]`` values)."""
    sched = scenario.schedule
    T = T_s if T_s is not None else scenario.network.T_s
    delta = delta_s if delta_s is not None else scenario.network.delta_s
    gains = scenario.mission.gains
    result = None
    if T is not None and delta is not None:
        if delta > T:
            raise ValueError(f"δ = {float(delta)} s exceeds T = {float(T)} s")
        result = check_assumption3(sched, T, delta)
    delta_star = worst = None
    if T is not None:
        if result is not None:
            delta_star = result.delta_star_s
            worst = result.witness.window_start_s if result.witness else None
        else:
            delta_star, worst = max_delta(sched, T)
    t_min = min_window(sched, delta) if delta is not None else None
    bounds = None
    if T is not None and delta is not None and sched.n >= 2 and gains.a > 0:
        bounds = theorem_bounds(sched.n, gains.a, gains.b, T, delta)
    rate = weights = None
    if sched.n >= 2:
        rate = exact_rate(sched, gains.a, gains.b)
        try:
            weights = consensus_weights(sched, gains.a, gains.b)
        except ValueError:
            weights = None
    return TopologyReport(
        scenario=scenario,
        T_s=T,
        delta_s=delta,
        result=result,
        delta_star_s=delta_star,
        worst_window_s=worst,
        T_min_s=t_min,
        T_min_feasible=delta is None or t_min is not None,
        bounds=bounds,
        max_laplacian_norm=max_laplacian_norm(sched),
        rate=rate,
        weights=weights,
    )


def _frac(x: Fraction | None) -> Any:
    if x is None:
        return None
    return {"seconds": float(x), "exact": str(x)}


def report_to_json(rep: TopologyReport) -> dict[str, Any]:
    """A JSON-ready dictionary of the report (exact values as ``"p/q"`` strings too)."""
    sc = rep.scenario
    out: dict[str, Any] = {
        "scenario": sc.source,
        "vehicles": list(sc.vehicle_ids),
        "schedule": {
            "mode": sc.network.mode,
            "slots": len(sc.schedule.slots),
            "period": _frac(sc.schedule.period_s),
        },
        "T": _frac(rep.T_s),
        "delta": _frac(rep.delta_s),
        "holds": rep.holds,
        "delta_star": _frac(rep.delta_star_s),
        "worst_window_start": _frac(rep.worst_window_s),
        "T_min": _frac(rep.T_min_s),
        "max_laplacian_norm": rep.max_laplacian_norm,
    }
    r = rep.result
    if r is not None:
        w = r.witness or r.counterexample
        assert w is not None
        out["witness" if r.holds else "counterexample"] = {
            "window_start": _frac(w.window_start_s),
            "root": w.root,
            "tree": [list(e) for e in w.tree],
            "tree_weights": [_frac(v) for _, v in w.edge_weights_s],
            "unreachable": list(w.unreachable),
        }
        out["first_failure"] = _frac(r.first_failure_s)
        if r.first_failing_interval_s is not None:
            out["first_failing_interval"] = [_frac(x) for x in r.first_failing_interval_s]
        out["windows_tested"] = r.windows_tested
    b = rep.bounds
    if b is not None:
        lem = b.lemma1
        out["lemma1"] = {
            "delta_prime": lem.delta_prime,
            "k": lem.k,
            "lambda_per_s": lem.lam_per_s,
            "log10_lambda": lem.log10_lam,
        }
        out["theorem"] = {
            "k_phi": b.k_phi,
            "lambda_tc_stated_per_s": b.lambda_tc_paper_per_s,
            "lambda_tc_proof_limit_per_s": b.lambda_tc_proof_limit_per_s,
            "log10_lambda_tc_stated": b.log10_lambda_tc_paper,
            "gain_condition_holds": b.gain_condition.holds,
            "gain_condition_beta": b.gain_condition.beta,
            "b_required_same_ratio": b.gain_condition.b_required,
            "gain_condition_reason": b.gain_condition.reason,
        }
    if rep.rate is not None:
        out["exact_rate"] = {
            "rate_per_s": rep.rate.rate_per_s,
            "time_constant_s": rep.rate.time_constant_s,
            "spectral_radius_per_period": rep.rate.spectral_radius,
        }
    if rep.weights is not None:
        out["consensus_weights"] = {
            "gamma": dict(
                zip(map(str, rep.weights.vehicle_ids), rep.weights.gamma.tolist(), strict=True)
            ),
            "gamma_dot_s": dict(
                zip(map(str, rep.weights.vehicle_ids), rep.weights.gamma_dot.tolist(), strict=True)
            ),
            "averaged_laplacian": dict(
                zip(
                    map(str, rep.weights.vehicle_ids),
                    rep.weights.averaged_laplacian.tolist(),
                    strict=True,
                )
            ),
        }
    return out


def _s(x: Fraction | None) -> str:
    """Seconds as an exact decimal when there is a short one, else float and fraction."""
    if x is None:
        return "—"
    for k in range(10):
        scaled = x * 10**k
        if scaled.denominator == 1:
            return f"{Decimal(scaled.numerator).scaleb(-k)} s"
    return f"{float(x):.6g} s (= {x} s)"


def _print_report(rep: TopologyReport, console: Console) -> None:
    sc = rep.scenario
    sched = sc.schedule
    console.print(
        f"[bold]{sc.source}[/bold]: {sched.n} vehicles, {len(sched.slots)} slots, "
        f"{sc.network.mode} (period {_s(sched.period_s)})"
    )
    verdict = "[green]HOLDS[/green]" if rep.holds else "[red]FAILS[/red]"
    console.print(f"Assumption 3 with T = {_s(rep.T_s)}, δ = {_s(rep.delta_s)}: {verdict}")
    r = rep.result
    if r is not None and r.witness is not None:
        w = r.witness
        tree = ", ".join(f"{i}←{j} ({float(v):.6g} s)" for (i, j), v in w.edge_weights_s)
        console.print(
            f"  worst window starts at t = {_s(w.window_start_s)}: root {w.root}, tree {tree}"
        )
    if r is not None and r.counterexample is not None:
        c = r.counterexample
        assert r.first_failing_interval_s is not None
        a, b = r.first_failing_interval_s
        console.print(
            f"  windows starting in ({_s(a)}, {_s(b)}) fail, the first to do so; "
            f"at t = {_s(c.window_start_s)} the best root {c.root} cannot reach "
            f"{', '.join(map(str, c.unreachable))}"
        )
    t = Table(title="Connectivity", show_header=False)
    t.add_row("δ*(T): largest δ that holds", _s(rep.delta_star_s))
    if rep.delta_s is not None:
        t.add_row("T_min(δ): smallest T that holds", _s(rep.T_min_s) if rep.T_min_s else "none")
    n = sched.n
    t.add_row("max ‖L(t)‖₂ (the proof assumes ≤ n)", f"{rep.max_laplacian_norm:.4g} (n = {n})")
    console.print(t)
    if rep.bounds is not None:
        b, lem = rep.bounds, rep.bounds.lemma1
        tb = Table(title="Paper's guaranteed constants (sufficient bounds)", show_header=False)
        tb.add_row("Lemma 1 δ'", f"{lem.delta_prime:.6g}")
        tb.add_row("Lemma 1 k", f"{lem.k:.12g}")
        tb.add_row("Lemma 1 λ", f"{lem.lam_per_s:.6g} 1/s (log10 {lem.log10_lam:.3f})")
        tb.add_row("k_φ = √(2n) k", f"{b.k_phi:.6g}")
        tb.add_row(
            "λ_TC stated, λ/(6nk²)",
            f"{b.lambda_tc_paper_per_s:.6g} 1/s (log10 {b.log10_lambda_tc_paper:.3f})",
        )
        tb.add_row("λ_TC proof limit, 2λ/(3k_φ²)", f"{b.lambda_tc_proof_limit_per_s:.6g} 1/s")
        gc = b.gain_condition
        tb.add_row(
            "gain condition U − 3λ_TC M₂ ⪰ 0",
            f"holds (β = {gc.beta:.3g})" if gc.holds else f"fails: {gc.reason}",
        )
        tb.add_row("b needed with the same a/b", f"{gc.b_required:.4g} 1/s")
        console.print(tb)
    if rep.rate is not None:
        tr = Table(title="Exact convergence of ξ_TC (ᾱ = 0, constant γ̇_d)", show_header=False)
        rr = rep.rate
        tr.add_row("asymptotic rate", f"{rr.rate_per_s:.6g} 1/s")
        tr.add_row("time constant", f"{rr.time_constant_s:.6g} s")
        if rr.spectral_radius is not None:
            tr.add_row("ρ(monodromy) per period", f"{rr.spectral_radius:.9g}")
        if rr.rate_per_s > 0 and rep.bounds is not None and rep.bounds.lambda_tc_paper_per_s > 0:
            ratio = math.log10(rr.rate_per_s / rep.bounds.lambda_tc_paper_per_s)
            tr.add_row("exact / stated λ_TC", f"10^{ratio:.2f}")
        console.print(tr)
    if rep.weights is not None:
        tw = Table(title="Consensus weights (where γ settles)")
        tw.add_column("vehicle")
        tw.add_column("ℓ_γ (exact, periodic)")
        tw.add_column("ℓ_γ̇ [s]")
        tw.add_column("averaged-L left null vector")
        wt = rep.weights
        for k, vid in enumerate(wt.vehicle_ids):
            tw.add_row(
                str(vid),
                f"{wt.gamma[k]:.6f}",
                f"{wt.gamma_dot[k]:.6f}",
                f"{wt.averaged_laplacian[k]:.6f}",
            )
        console.print(tw)


def _run_check(args: argparse.Namespace) -> int:
    try:
        T = _parse_seconds(args.T, "--T")
        delta = _parse_seconds(args.delta, "--delta")
    except argparse.ArgumentTypeError as exc:
        print(f"tcpf-gcs topology check: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    scenario = load_scenario(args.scenario)
    if (
        T is None
        and delta is None
        and scenario.network.T_s is None
        and scenario.network.delta_s is None
    ):
        print(
            f"tcpf-gcs topology check: error: {args.scenario}: network: give T and/or δ "
            "([network] T_s / delta_s, or --T / --delta)",
            file=sys.stderr,
        )
        return EXIT_BAD_INPUT
    try:
        rep = topology_report(scenario, T, delta)
    except ValueError as exc:
        print(f"tcpf-gcs topology check: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.json:
        print(json.dumps(report_to_json(rep), indent=2))
    else:
        _print_report(rep, Console(highlight=False))
    return EXIT_OK if rep.holds else EXIT_FAIL
