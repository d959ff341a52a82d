"""The summary as JSON (machine: every number named with its unit) and as text (human).

JSON has no NaN or infinity: a number that does not exist (the spread when a vehicle never
arrived, a rate that was not fitted) is ``null``. Dimensionless quantities (γ̇, ‖ξ_TC‖, r²)
carry no unit suffix; ‖ξ_TC‖ mixes seconds (Qγ) and s/s (γ̇ − γ̇_d), as in the paper.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from tcpf_gcs.report.summary import DecayFit, RunSummary

__all__ = [
    "FORMAT",
    "POOR_FIT_R2",
    "num",
    "summary_text",
    "summary_to_json",
    "write_json",
    "write_text",
]

FORMAT = "tcpf-report-summary/1"
"""The ``format`` field of ``summary.json``."""
POOR_FIT_R2 = 0.9
"""Decay fits with r² below this are flagged as poor in the text."""


def num(x: float | int | None) -> float | int | None:
    """A JSON-safe number: NaN and ±inf become ``None``."""
    if x is None:
        return None
    if isinstance(x, bool):
        return x
    if isinstance(x, int):
        return x
    return float(x) if math.isfinite(x) else None


def _fit(fit: DecayFit | None, exact: float) -> dict[str, Any] | None:
    if fit is None:
        return None
    return {
        "t_start_s": num(fit.t_start_s),
        "t_end_s": num(fit.t_end_s),
        "samples": fit.samples,
        "rate_per_s": num(fit.rate_per_s),
        "r_squared": num(fit.r_squared),
        "xi_start": num(fit.xi_start),
        "xi_end": num(fit.xi_end),
        "ratio_to_exact": num(fit.rate_per_s / exact) if exact and math.isfinite(exact) else None,
    }


def summary_to_json(s: RunSummary) -> dict[str, Any]:
    """The summary as a JSON-ready dict (layout documented in ``docs/user-guide.md``)."""
    e = s.expected
    c = s.coordination
    a3 = e.assumption3
    exact = e.exact_rate_per_s
    log10_ratio = None
    if e.log10_lambda_tc_paper is not None and exact > 0:
        log10_ratio = math.log10(exact) - e.log10_lambda_tc_paper
    fs = s.flown_separation
    ps = e.planned_separation
    margin = below = None
    if fs is not None and e.d_safe_m is not None:
        margin = fs.min_m - e.d_safe_m
        below = fs.min_m < e.d_safe_m
    return {
        "format": FORMAT,
        "run": {
            "dir": s.run_dir,
            "kind": s.kind,
            "scenario": s.scenario_source,
            "fleet": s.fleet,
            "vehicles": list(s.vehicle_ids),
            "gains": {"a_per_s2": s.gains[0], "b_per_s": s.gains[1], "epsilon_m_s": s.gains[2]},
            "grid": {
                "step_s": num(s.grid_step_s),
                "start_s": num(s.grid_span_s[0]),
                "end_s": num(s.grid_span_s[1]),
            },
        },
        "arrival": {
            "t_f_s": s.arrival.t_f_s,
            "instants_mission_s": {str(v.vehicle_id): num(v.arrival_mission_s) for v in s.vehicles},
            "agent_instants_mission_s": {
                str(v.vehicle_id): num(v.agent_arrival_mission_s) for v in s.vehicles
            },
            "all_arrived": not s.arrival.not_arrived,
            "not_arrived": list(s.arrival.not_arrived),
            "spread_s": num(s.arrival.spread_s),
            "first_s": num(s.arrival.first_s),
            "last_s": num(s.arrival.last_s),
            "log_vs_agent_max_diff_s": num(s.arrival.log_vs_agent_max_diff_s),
        },
        "coordination": {
            "final_instant_s": num(c.final_instant_s),
            "final_instant_rule": c.final_instant_rule,
            "final_max_gamma_diff_s": num(c.final_max_gamma_diff_s),
            "peak_max_gamma_diff_s": num(c.peak_max_gamma_diff_s),
            "t_peak_max_gamma_diff_s": num(c.t_peak_max_gamma_diff_s),
            "final_max_gamma_dot_error": num(c.final_max_gamma_dot_error),
            "peak_xi_tc": num(c.peak_xi_tc),
            "t_peak_xi_tc_s": num(c.t_peak_xi_tc_s),
            "final_xi_tc": num(c.final_xi_tc),
            "pace_changes_s": [num(t) for t in c.pace_changes_s],
            "decay": {
                "exact_rate_per_s": num(exact),
                "exact_time_constant_s": num(e.exact_time_constant_s),
                "spectral_radius": num(e.spectral_radius),
                "lambda_tc_paper_per_s": num(e.lambda_tc_paper_per_s),
                "log10_lambda_tc_paper": num(e.log10_lambda_tc_paper),
                "log10_exact_over_lambda_tc": num(log10_ratio),
                "lambda_tc_note": e.lambda_tc_note,
                "in_flight": _fit(c.decay_in_flight, exact),
                "in_flight_note": c.decay_in_flight_note,
                "unforced": _fit(c.decay_unforced, exact),
                "unforced_note": c.decay_unforced_note,
            },
        },
        "assumption3": {
            "claimed": a3.claimed,
            "holds": a3.holds,
            "T_s": num(a3.T_s),
            "delta_s": num(a3.delta_s),
            "delta_star_s": num(a3.delta_star_s),
            "first_failure_s": num(a3.first_failure_s),
            "unreachable": list(a3.unreachable),
        },
        "path_following": {
            "max_e_pf_m": num(s.max_e_pf_m),
            "max_final_e_pf_m": num(max(v.final_e_pf_m for v in s.vehicles)),
        },
        "vehicles": {
            str(v.vehicle_id): {
                "arrival_mission_s": num(v.arrival_mission_s),
                "agent_arrival_mission_s": num(v.agent_arrival_mission_s),
                "final_gamma_s": num(v.final_gamma_s),
                "final_gamma_dot_error": num(v.final_gamma_dot_error),
                "max_e_pf_m": num(v.max_e_pf_m),
                "t_max_e_pf_s": num(v.t_max_e_pf_s),
                "final_e_pf_m": num(v.final_e_pf_m),
                "gamma_end_of_log_s": num(v.gamma_end_of_log_s),
                "mission_rows": v.mission_rows,
                "max_tick_gap_s": num(v.max_tick_gap_s),
            }
            for v in s.vehicles
        },
        "separation": {
            "flown_min_m": num(fs.min_m) if fs else None,
            "flown_pair": list(fs.pair) if fs else None,
            "flown_t_s": num(fs.t_s) if fs else None,
            "planned_min_lower_m": num(ps.lower_m) if ps else None,
            "planned_min_upper_m": num(ps.upper_m) if ps else None,
            "planned_pair": list(ps.pair) if ps else None,
            "planned_t_d_s": num(ps.t_d_s) if ps else None,
            "d_safe_m": num(e.d_safe_m),
            "d_safe_source": e.d_safe_source,
            "flown_margin_to_d_safe_m": num(margin),
            "flown_below_d_safe": below,
        },
        "links": {
            "per_link": [
                {
                    "receiver": lk.receiver,
                    "sender": lk.sender,
                    "received": lk.received,
                    "dropped_by_schedule": lk.dropped_by_schedule,
                    "dropped_by_loss": lk.dropped_by_loss,
                    "stale": lk.stale,
                    "used": lk.used,
                }
                for lk in s.links.links
            ],
            "totals": {
                "received": s.links.totals.received,
                "dropped_by_schedule": s.links.totals.dropped_by_schedule,
                "dropped_by_loss": s.links.totals.dropped_by_loss,
                "stale": s.links.totals.stale,
                "used": s.links.totals.used,
            },
            "silent": [list(e) for e in s.links.silent],
        },
        "warnings": list(s.warnings),
    }


def _f(x: float | None, fmt: str = ".4g", unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:{fmt}}{(' ' + unit) if unit else ''}"


def _fit_line(name: str, fit: DecayFit | None, note: str, exact: float) -> str:
    if fit is None:
        return f"  observed rate, {name}: none ({note})"
    ratio = f", {fit.rate_per_s / exact:.2f}× exact" if exact > 0 else ""
    if fit.r_squared < POOR_FIT_R2:
        ratio += "; poor fit: not an exponential decay"
    return (
        f"  observed rate, {name}: {fit.rate_per_s:.4g} 1/s over {fit.t_start_s:.2f}-"
        f"{fit.t_end_s:.2f} s (r² = {fit.r_squared:.3f}{ratio})"
    )


def summary_text(s: RunSummary) -> str:
    """The summary for people (``summary.txt``)."""
    e, c, a = s.expected, s.coordination, s.arrival
    lines = [
        f"tcpf mission report: {s.run_dir}",
        f"  {s.kind} run of {s.scenario_source or '?'} (fleet {s.fleet}), vehicles "
        f"{', '.join(map(str, s.vehicle_ids))}; a = {s.gains[0]:g}, b = {s.gains[1]:g}, "
        f"ε = {s.gains[2]:g} m/s",
        "",
        f"Arrival (γ = t_f = {a.t_f_s:g} s)",
    ]
    for v in s.vehicles:
        lines.append(f"  vehicle {v.vehicle_id}: {_f(v.arrival_mission_s, '.4f', 's')}")
    if a.not_arrived:
        lines.append(f"  not all arrived: {', '.join(map(str, a.not_arrived))} never reached t_f")
    lines.append(f"  arrival spread: {_f(a.spread_s, '.4g', 's')}")
    lines += [
        "",
        f"Coordination (final instant {c.final_instant_s:.3f} s, the {c.final_instant_rule})",
        f"  final max |γ_i − γ_j|: {_f(c.final_max_gamma_diff_s, '.3g', 's')}; peak "
        f"{_f(c.peak_max_gamma_diff_s, '.3g', 's')} at {c.t_peak_max_gamma_diff_s:.2f} s",
        f"  final max |γ̇_i − γ̇_d|: {_f(c.final_max_gamma_dot_error, '.3g')}",
        f"  ‖ξ_TC‖: peak {_f(c.peak_xi_tc, '.3g')} at {c.t_peak_xi_tc_s:.2f} s, final "
        f"{_f(c.final_xi_tc, '.3g')}",
        f"  exact rate {_f(e.exact_rate_per_s, '.4g', '1/s')} (time constant "
        f"{_f(e.exact_time_constant_s, '.3g', 's')})",
        _fit_line("unforced", c.decay_unforced, c.decay_unforced_note, e.exact_rate_per_s),
        _fit_line("in flight", c.decay_in_flight, c.decay_in_flight_note, e.exact_rate_per_s),
    ]
    if e.lambda_tc_paper_per_s is not None:
        lines.append(
            f"  paper's guaranteed λ_TC: {e.lambda_tc_paper_per_s:.3e} 1/s "
            f"(10^{e.log10_lambda_tc_paper:.2f})"
            + (f"; {e.lambda_tc_note}" if e.lambda_tc_note else "")
        )
    else:
        lines.append(f"  paper's guaranteed λ_TC: n/a ({e.lambda_tc_note})")
    a3 = e.assumption3
    if not a3.claimed:
        lines.append("  Assumption 3: no (T, δ) claimed by the scenario")
    else:
        verdict = "holds" if a3.holds else "FAILS"
        extra = f", δ* = {a3.delta_star_s:g} s"
        if not a3.holds and a3.first_failure_s is not None:
            extra += f"; first failing window start {a3.first_failure_s:g} s"
            if a3.unreachable:
                extra += f", unreachable {list(a3.unreachable)}"
        lines.append(f"  Assumption 3 (T = {a3.T_s:g} s, δ = {a3.delta_s:g} s): {verdict}{extra}")
    lines += ["", "Path following (‖e_PF‖)"]
    for v in s.vehicles:
        lines.append(
            f"  vehicle {v.vehicle_id}: max {_f(v.max_e_pf_m, '.3f', 'm')} at "
            f"{v.t_max_e_pf_s:.2f} s, final {_f(v.final_e_pf_m, '.3f', 'm')}"
        )
    lines += ["", "Separation"]
    fs, ps = s.flown_separation, e.planned_separation
    if fs is not None:
        lines.append(
            f"  min flown: {fs.min_m:.3f} m (vehicles {fs.pair[0]}-{fs.pair[1]} at {fs.t_s:.2f} s)"
        )
    if ps is not None:
        lines.append(
            f"  min planned (certified): ≥ {ps.lower_m:.3f} m (vehicles {ps.pair[0]}-{ps.pair[1]} "
            f"at t_d = {ps.t_d_s:.2f} s)"
        )
    if e.d_safe_m is not None:
        ok = fs is None or fs.min_m >= e.d_safe_m
        lines.append(
            f"  d_safe = {e.d_safe_m:g} m (from {e.d_safe_source}): "
            + ("kept" if ok else "VIOLATED in flight")
        )
    else:
        lines.append("  d_safe: unknown (not in the scenario; give --d-safe or --spec)")
    t = s.links.totals
    lines += [
        "",
        "Links (receiver ← sender: received / dropped by schedule / by loss / stale / used)",
    ]
    for lk in s.links.links:
        lines.append(
            f"  {lk.receiver} ← {lk.sender}: {lk.received} / {lk.dropped_by_schedule} / "
            f"{lk.dropped_by_loss} / {lk.stale} / {lk.used}"
        )
    lines.append(
        f"  total: {t.received} / {t.dropped_by_schedule} / {t.dropped_by_loss} / {t.stale} / "
        f"{t.used}"
    )
    if s.links.silent:
        lines.append("  never heard: " + ", ".join(f"{i} ← {j}" for i, j in s.links.silent))
    if s.warnings:
        lines += ["", "Warnings"] + [f"  {w}" for w in s.warnings]
    return "\n".join(lines) + "\n"


def write_json(doc: dict[str, Any], path: Path) -> Path:
    """Write ``doc`` (strict JSON: no NaN) and return the path."""
    path.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def write_text(text: str, path: Path) -> Path:
    """Write ``text`` and return the path."""
    path.write_text(text, encoding="utf-8")
    return path
