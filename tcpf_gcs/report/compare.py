"""Comparing two runs of the same fleet (a lockstep and a SITL run, or two gain settings).

Every difference is B − A. Vehicles are matched by id; vehicles present in only one run are
listed and left out of the per-vehicle differences.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from tcpf_gcs.report.summary import RunSummary
from tcpf_gcs.report.writers import num, summary_to_json

__all__ = [
    "Comparison",
    "FleetDelta",
    "VehicleDelta",
    "compare",
    "comparison_rows",
    "comparison_text",
    "comparison_to_json",
]


def _diff(a: float | None, b: float | None) -> float:
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)):
        return math.nan
    return b - a


@dataclass(frozen=True)
class VehicleDelta:
    """One vehicle in both runs (B − A)."""

    vehicle_id: int
    arrival_a_s: float | None
    arrival_b_s: float | None
    arrival_diff_s: float
    """Arrival instant B − A, s (NaN unless both arrived)."""
    final_gamma_a_s: float
    final_gamma_b_s: float
    final_gamma_diff_s: float
    """γ at each run's final instant, B − A, s."""
    peak_e_pf_a_m: float
    peak_e_pf_b_m: float
    peak_e_pf_diff_m: float
    """max ‖e_PF‖, B − A, m."""


@dataclass(frozen=True)
class FleetDelta:
    """One fleet-wide number in both runs."""

    name: str
    """Key (with its unit)."""
    a: float
    b: float
    diff: float
    """B − A (NaN if either is missing)."""


@dataclass(frozen=True)
class Comparison:
    """Two runs side by side."""

    labels: tuple[str, str]
    a: RunSummary
    b: RunSummary
    vehicles: tuple[VehicleDelta, ...]
    fleet: tuple[FleetDelta, ...]
    only_in_a: tuple[int, ...]
    only_in_b: tuple[int, ...]

    def fleet_delta(self, name: str) -> FleetDelta:
        """The fleet-wide difference called ``name``."""
        for f in self.fleet:
            if f.name == name:
                return f
        raise KeyError(f"no fleet quantity {name!r}; have {[f.name for f in self.fleet]}")


def _fleet(name: str, a: float | None, b: float | None) -> FleetDelta:
    fa = math.nan if a is None else float(a)
    fb = math.nan if b is None else float(b)
    return FleetDelta(name, fa, fb, _diff(fa, fb))


def compare(a: RunSummary, b: RunSummary, labels: tuple[str, str] = ("A", "B")) -> Comparison:
    """Differences B − A of arrival instants, final γ, peak coordination error, peak ‖e_PF‖
    and the other headline numbers."""
    ids_b = set(b.vehicle_ids)
    common = [v for v in a.vehicle_ids if v in ids_b]
    vehicles = []
    for v in common:
        va, vb = a.vehicle(v), b.vehicle(v)
        vehicles.append(
            VehicleDelta(
                v,
                va.arrival_mission_s,
                vb.arrival_mission_s,
                _diff(va.arrival_mission_s, vb.arrival_mission_s),
                va.final_gamma_s,
                vb.final_gamma_s,
                _diff(va.final_gamma_s, vb.final_gamma_s),
                va.max_e_pf_m,
                vb.max_e_pf_m,
                _diff(va.max_e_pf_m, vb.max_e_pf_m),
            )
        )
    ca, cb = a.coordination, b.coordination
    fa, fb = a.flown_separation, b.flown_separation

    def rate(s: RunSummary, which: str) -> float | None:
        fit = getattr(s.coordination, which)
        return fit.rate_per_s if fit is not None else None

    fleet = (
        _fleet("arrival_spread_s", a.arrival.spread_s, b.arrival.spread_s),
        _fleet("last_arrival_s", a.arrival.last_s, b.arrival.last_s),
        _fleet("final_max_gamma_diff_s", ca.final_max_gamma_diff_s, cb.final_max_gamma_diff_s),
        _fleet("peak_max_gamma_diff_s", ca.peak_max_gamma_diff_s, cb.peak_max_gamma_diff_s),
        _fleet(
            "final_max_gamma_dot_error", ca.final_max_gamma_dot_error, cb.final_max_gamma_dot_error
        ),
        _fleet("peak_xi_tc", ca.peak_xi_tc, cb.peak_xi_tc),
        _fleet("max_e_pf_m", a.max_e_pf_m, b.max_e_pf_m),
        _fleet("flown_min_separation_m", fa.min_m if fa else None, fb.min_m if fb else None),
        _fleet(
            "observed_rate_unforced_per_s",
            rate(a, "decay_unforced"),
            rate(b, "decay_unforced"),
        ),
        _fleet(
            "observed_rate_in_flight_per_s",
            rate(a, "decay_in_flight"),
            rate(b, "decay_in_flight"),
        ),
        _fleet("exact_rate_per_s", a.expected.exact_rate_per_s, b.expected.exact_rate_per_s),
    )
    return Comparison(
        labels=labels,
        a=a,
        b=b,
        vehicles=tuple(vehicles),
        fleet=fleet,
        only_in_a=tuple(v for v in a.vehicle_ids if v not in ids_b),
        only_in_b=tuple(v for v in b.vehicle_ids if v not in set(a.vehicle_ids)),
    )


def comparison_to_json(c: Comparison) -> dict[str, Any]:
    """The comparison as a JSON-ready dict, with both runs' full summaries."""
    return {
        "format": "tcpf-report-comparison/1",
        "labels": {"a": c.labels[0], "b": c.labels[1]},
        "difference": "b - a",
        "fleet": {f.name: {"a": num(f.a), "b": num(f.b), "diff": num(f.diff)} for f in c.fleet},
        "vehicles": {
            str(v.vehicle_id): {
                "arrival_a_s": num(v.arrival_a_s),
                "arrival_b_s": num(v.arrival_b_s),
                "arrival_diff_s": num(v.arrival_diff_s),
                "final_gamma_a_s": num(v.final_gamma_a_s),
                "final_gamma_b_s": num(v.final_gamma_b_s),
                "final_gamma_diff_s": num(v.final_gamma_diff_s),
                "peak_e_pf_a_m": num(v.peak_e_pf_a_m),
                "peak_e_pf_b_m": num(v.peak_e_pf_b_m),
                "peak_e_pf_diff_m": num(v.peak_e_pf_diff_m),
            }
            for v in c.vehicles
        },
        "only_in_a": list(c.only_in_a),
        "only_in_b": list(c.only_in_b),
        "a": summary_to_json(c.a),
        "b": summary_to_json(c.b),
    }


def _g(x: float, fmt: str = ".4g") -> str:
    return "n/a" if not math.isfinite(x) else f"{x:{fmt}}"


def comparison_rows(c: Comparison) -> list[list[str]]:
    """The table of the comparison figure and text: header, one row per vehicle, fleet rows."""
    rows = [
        [
            "",
            "arrival A (s)",
            "arrival B (s)",
            "Δ arrival (s)",
            "Δ final γ (s)",
            "peak ‖e_PF‖ A (m)",
            "peak ‖e_PF‖ B (m)",
            "Δ peak ‖e_PF‖ (m)",
        ]
    ]
    for v in c.vehicles:
        rows.append(
            [
                f"vehicle {v.vehicle_id}",
                _g(math.nan if v.arrival_a_s is None else v.arrival_a_s, ".4f"),
                _g(math.nan if v.arrival_b_s is None else v.arrival_b_s, ".4f"),
                _g(v.arrival_diff_s, "+.4f"),
                _g(v.final_gamma_diff_s, "+.4g"),
                _g(v.peak_e_pf_a_m, ".3f"),
                _g(v.peak_e_pf_b_m, ".3f"),
                _g(v.peak_e_pf_diff_m, "+.3f"),
            ]
        )
    for name in ("arrival_spread_s", "peak_max_gamma_diff_s", "final_max_gamma_diff_s"):
        f = c.fleet_delta(name)
        rows.append([name, _g(f.a), _g(f.b), _g(f.diff, "+.4g"), "", "", "", ""])
    return rows


def comparison_text(c: Comparison) -> str:
    """The comparison for people (``comparison.txt``)."""
    la, lb = c.labels
    lines = [
        "tcpf run comparison (Δ = B − A)",
        f"  A = {la} ({c.a.run_dir})",
        f"  B = {lb} ({c.b.run_dir})",
        "",
    ]
    width = max(len(f.name) for f in c.fleet)
    for f in c.fleet:
        lines.append(
            f"  {f.name:<{width}}  A {_g(f.a):>10}  B {_g(f.b):>10}  Δ {_g(f.diff, '+.4g'):>10}"
        )
    lines.append("")
    for v in c.vehicles:
        lines.append(
            f"  vehicle {v.vehicle_id}: Δ arrival {_g(v.arrival_diff_s, '+.4f')} s, "
            f"Δ final γ {_g(v.final_gamma_diff_s, '+.4g')} s, "
            f"Δ peak ‖e_PF‖ {_g(v.peak_e_pf_diff_m, '+.3f')} m"
        )
    if c.only_in_a or c.only_in_b:
        lines.append(f"  only in A: {list(c.only_in_a)}; only in B: {list(c.only_in_b)}")
    return "\n".join(lines) + "\n"
