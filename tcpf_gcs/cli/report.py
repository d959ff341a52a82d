"""``tcpf-gcs report``: the paper's figures and a mission summary from a run directory.

    tcpf-gcs report RUN_DIR [-o OUT_DIR]              one run (default OUT_DIR = RUN_DIR/report)
    tcpf-gcs report RUN_A RUN_B --compare -o OUT_DIR  two runs side by side (B − A)

Prints the summary (a table) and where the files are. Exit status: 0 report written, 2 bad
input (a missing or garbled file of the run directory: the message names it and the problem).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from rich.console import Console
from rich.table import Table
from rich.text import Text

from tcpf_gcs.cli import EXIT_BAD_INPUT, EXIT_OK
from tcpf_gcs.report.build import ComparisonReport, Report, build_comparison, build_report
from tcpf_gcs.report.compare import comparison_to_json
from tcpf_gcs.report.rundir import RunDirError
from tcpf_gcs.report.summary import RunSummary
from tcpf_gcs.report.writers import summary_to_json

__all__ = ["print_comparison", "print_summary", "register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Install ``report``."""
    p = sub.add_parser(
        "report",
        help="figures and a mission summary from a run directory (or compare two runs)",
        description=(
            "Read a run directory (lockstep or SITL), write summary.json, summary.txt and the "
            "paper's figures (PNG) into OUT_DIR (default RUN_DIR/report), and print the "
            "summary. With --compare and two run directories, write comparison.json, "
            "comparison.txt and comparison.png into OUT_DIR. Exit status: 0 written, "
            "2 bad input."
        ),
    )
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR", help="run directory")
    p.add_argument(
        "-o",
        "--output",
        dest="out",
        type=Path,
        metavar="OUT_DIR",
        help="where to write (default RUN_DIR/report; required with --compare)",
    )
    p.add_argument(
        "--compare",
        action="store_true",
        help="compare two runs RUN_A RUN_B (differences are B − A)",
    )
    p.add_argument(
        "--d-safe",
        type=float,
        metavar="METRES",
        help="required separation d_safe (default: from the planner spec)",
    )
    p.add_argument(
        "--spec",
        type=Path,
        metavar="PLAN.toml",
        help="planner spec to take d_safe from (default: <scenario>.plan.toml "
        "beside the scenario the run recorded, if present)",
    )
    p.add_argument("--no-figures", action="store_true", help="write the summary only")
    p.add_argument(
        "--json",
        action="store_true",
        help="print the summary (or comparison) JSON instead of tables",
    )
    p.set_defaults(handler=_run)


def _g(x: float | None, fmt: str = ".4g", unit: str = "") -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{x:{fmt}}" + (f" {unit}" if unit else "")


def print_summary(s: RunSummary, console: Console) -> None:
    """The headline numbers and the per-vehicle table."""
    e, c, a = s.expected, s.coordination, s.arrival
    head = Table(title=f"{s.kind} run {s.run_dir}", show_header=False, title_justify="left")
    head.add_column("quantity")
    head.add_column("value")
    spread = _g(a.spread_s, ".4g", "s")
    if a.not_arrived:
        spread = f"not all arrived (never: {', '.join(map(str, a.not_arrived))})"
    head.add_row("arrival spread", spread)
    head.add_row(
        f"final max |γ_i − γ_j| ({c.final_instant_rule})", _g(c.final_max_gamma_diff_s, ".3g", "s")
    )
    head.add_row(
        "peak max |γ_i − γ_j|",
        f"{_g(c.peak_max_gamma_diff_s, '.3g', 's')} at {c.t_peak_max_gamma_diff_s:.2f} s",
    )
    head.add_row("final max |γ̇_i − γ̇_d|", _g(c.final_max_gamma_dot_error, ".3g"))
    head.add_row("exact rate of ‖ξ_TC‖", _g(e.exact_rate_per_s, ".4g", "1/s"))
    for fit, note, name in (
        (c.decay_unforced, c.decay_unforced_note, "observed rate, unforced"),
        (c.decay_in_flight, c.decay_in_flight_note, "observed rate, in flight"),
    ):
        if fit is None:
            head.add_row(name, f"n/a ({note})")
        else:
            head.add_row(
                name,
                f"{fit.rate_per_s:.4g} 1/s over {fit.t_start_s:.2f}-"
                f"{fit.t_end_s:.2f} s (r² {fit.r_squared:.3f})",
            )
    lam = e.lambda_tc_paper_per_s
    head.add_row(
        "paper's λ_TC", f"{lam:.3e} 1/s" if lam is not None else f"n/a ({e.lambda_tc_note})"
    )
    a3 = e.assumption3
    if a3.claimed:
        verdict = "holds" if a3.holds else "[bold red]fails[/]"
        head.add_row(f"Assumption 3 (T = {a3.T_s:g} s, δ = {a3.delta_s:g} s)", verdict)
    else:
        head.add_row("Assumption 3", "no (T, δ) claimed")
    head.add_row("max ‖e_PF‖", _g(s.max_e_pf_m, ".3f", "m"))
    fs, ps = s.flown_separation, e.planned_separation
    if fs is not None:
        head.add_row(
            "min separation flown",
            f"{fs.min_m:.3f} m ({fs.pair[0]}-{fs.pair[1]} at {fs.t_s:.2f} s)",
        )
    if ps is not None:
        head.add_row("min separation planned", f"≥ {ps.lower_m:.3f} m ({ps.pair[0]}-{ps.pair[1]})")
    head.add_row("d_safe", f"{e.d_safe_m:g} m" if e.d_safe_m is not None else "unknown")
    t = s.links.totals
    head.add_row(
        "links: received / dropped (schedule, loss) / stale / used",
        f"{t.received} / {t.dropped_by_schedule}, {t.dropped_by_loss} / {t.stale} / {t.used}",
    )
    console.print(head)
    per = Table(title="vehicles", title_justify="left")
    for col in ("id", "arrival (s)", "final γ (s)", "max ‖e_PF‖ (m)", "final ‖e_PF‖ (m)"):
        per.add_column(col, justify="right")
    for v in s.vehicles:
        per.add_row(
            str(v.vehicle_id),
            _g(v.arrival_mission_s, ".4f"),
            _g(v.final_gamma_s, ".4f"),
            _g(v.max_e_pf_m, ".3f"),
            _g(v.final_e_pf_m, ".3f"),
        )
    console.print(per)
    for w in s.warnings:
        console.print(Text("warning: ", style="yellow") + Text(w))


def print_comparison(r: ComparisonReport, console: Console) -> None:
    """The fleet-wide differences of a comparison."""
    c = r.comparison
    table = Table(title=f"A = {c.labels[0]}, B = {c.labels[1]}", title_justify="left")
    for col in ("quantity", "A", "B", "B − A"):
        table.add_column(col, justify="right" if col != "quantity" else "left")
    for f in c.fleet:
        table.add_row(f.name, _g(f.a), _g(f.b), _g(f.diff, "+.4g"))
    for v in c.vehicles:
        table.add_row(
            f"vehicle {v.vehicle_id} arrival_s",
            _g(v.arrival_a_s, ".4f"),
            _g(v.arrival_b_s, ".4f"),
            _g(v.arrival_diff_s, "+.4f"),
        )
    console.print(table)


def _where(files: list[Path], out: Path) -> None:
    """Where the files are (plain print: paths must not be wrapped)."""
    print(f"written to {out}/:")
    for p in files:
        print(f"  {p}")


def _error(message: str) -> int:
    print(f"tcpf-gcs report: error: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _run(args: argparse.Namespace) -> int:
    console = Console(highlight=False)
    try:
        if args.compare:
            if len(args.runs) != 2:
                return _error("--compare needs exactly two run directories")
            if args.out is None:
                return _error("--compare needs -o OUT_DIR")
            rc = build_comparison(
                args.runs[0],
                args.runs[1],
                args.out,
                figures=not args.no_figures,
                d_safe_m=args.d_safe,
            )
            if args.json:
                sys.stdout.write(json.dumps(comparison_to_json(rc.comparison), indent=2) + "\n")
            else:
                print_comparison(rc, console)
                files = [rc.comparison_json, rc.comparison_txt]
                if rc.figure is not None:
                    files.append(rc.figure)
                _where(files, rc.out_dir)
            return EXIT_OK
        if len(args.runs) != 1:
            return _error("give one RUN_DIR (or two with --compare)")
        r: Report = build_report(
            args.runs[0],
            args.out,
            figures=not args.no_figures,
            d_safe_m=args.d_safe,
            spec_path=args.spec,
        )
    except RunDirError as exc:
        return _error(str(exc))
    if args.json:
        sys.stdout.write(json.dumps(summary_to_json(r.summary), indent=2) + "\n")
    else:
        print_summary(r.summary, console)
        _where([r.summary_json, r.summary_txt, *r.figures.values()], r.out_dir)
    return EXIT_OK
