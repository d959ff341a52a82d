"""``tcpf-gcs montecarlo``: a Monte Carlo campaign of lockstep runs (random wind, initial
errors and loss), in parallel over the cores, with a progress bar; writes ``results.csv`` and
``summary.json`` and prints the arrival-spread distribution."""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from tcpf_core.scenario import load_scenario
from tcpf_gcs.cli import EXIT_BAD_INPUT, EXIT_FAIL, EXIT_OK
from tcpf_gcs.montecarlo import (
    CampaignConfig,
    RunResult,
    histogram,
    machine_info,
    run_campaign,
    summarize,
    write_campaign,
)

__all__ = ["register"]

_D = CampaignConfig()
HISTOGRAM_EDGES_S = (0.0, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
"""Bins of the printed spread histogram, s (the last bin is open)."""


def _range(text: str) -> tuple[float, float]:
    """``LOW:HIGH`` or a single value (fixed)."""
    parts = text.split(":")
    try:
        values = [float(p) for p in parts]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a number or LOW:HIGH range: {text!r}") from exc
    if len(values) == 1:
        return (values[0], values[0])
    if len(values) == 2:
        return (values[0], values[1])
    raise argparse.ArgumentTypeError(f"expected LOW:HIGH, got {text!r}")


def _vec3(text: str) -> tuple[float, float, float]:
    try:
        values = [float(p) for p in text.split(",")]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected E,N,U in metres, got {text!r}") from exc
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected E,N,U in metres, got {text!r}")
    return (values[0], values[1], values[2])


def _fmt_range(r: tuple[float, float]) -> str:
    return f"{r[0]:g}:{r[1]:g}"


def register(sub: argparse._SubParsersAction) -> None:
    """Install ``montecarlo``."""
    p = sub.add_parser(
        "montecarlo",
        help="Monte Carlo campaign of lockstep runs: the distribution of the arrival spread",
        description=(
            "Fly RUNS variants of a scenario in the lockstep harness, each with a random "
            "steady wind, gust and turbulence, random initial path-following errors and random "
            "loss on every link (run i's draw depends only on the seed and i), in parallel over "
            "WORKERS processes. Writes OUT/results.csv (one row per run) and OUT/summary.json, "
            "and prints the spread distribution. Ranges are LOW:HIGH (or one value). "
            "Exit status: 0 every vehicle arrived in every run, 1 some did not, 2 bad input."
        ),
    )
    p.add_argument("scenario", help="scenario TOML file (with trajectories)")
    p.add_argument("--runs", type=int, default=_D.runs, help=f"runs (default {_D.runs})")
    p.add_argument("--seed", type=int, default=_D.seed, help="campaign seed (default 0)")
    p.add_argument("--workers", type=int, help="worker processes (default: the number of CPUs)")
    p.add_argument("-o", "--out", help="output directory (default out/montecarlo/<fleet>-<time>)")
    p.add_argument(
        "--wind-m-s",
        type=_range,
        default=_D.steady_wind_speed_range_m_s,
        metavar="LOW:HIGH",
        help=f"steady wind speed, m/s (default {_fmt_range(_D.steady_wind_speed_range_m_s)})",
    )
    p.add_argument(
        "--gust-m-s",
        type=_range,
        default=_D.gust_peak_range_m_s,
        metavar="LOW:HIGH",
        help=f"gust peak speed, m/s (default {_fmt_range(_D.gust_peak_range_m_s)})",
    )
    p.add_argument(
        "--turbulence-m-s",
        type=_range,
        default=_D.turbulence_intensity_range_m_s,
        metavar="LOW:HIGH",
        help=(
            f"turbulence intensity σ, m/s (default {_fmt_range(_D.turbulence_intensity_range_m_s)})"
        ),
    )
    p.add_argument(
        "--offset-max-m",
        type=_vec3,
        default=_D.initial_offset_max_enu_m,
        metavar="E,N,U",
        help="largest initial error per ENU axis, m (default {},{},{})".format(
            *_D.initial_offset_max_enu_m
        ),
    )
    p.add_argument(
        "--loss",
        type=_range,
        default=_D.loss_range,
        metavar="LOW:HIGH",
        help=f"loss probability per link (default {_fmt_range(_D.loss_range)})",
    )
    p.add_argument("--physics-hz", type=float, default=_D.physics_hz, help="physics rate")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=_run)


def _ms(x: float) -> str:
    return f"{x * 1000:.2f} ms" if math.isfinite(x) else "∞ (not every vehicle arrived)"


def _run(args: argparse.Namespace) -> int:
    err = Console(stderr=True)
    try:
        config = CampaignConfig(
            runs=args.runs,
            seed=args.seed,
            steady_wind_speed_range_m_s=args.wind_m_s,
            gust_peak_range_m_s=args.gust_m_s,
            turbulence_intensity_range_m_s=args.turbulence_m_s,
            initial_offset_max_enu_m=args.offset_max_m,
            loss_range=args.loss,
            workers=args.workers,
            physics_hz=args.physics_hz,
        )
    except ValueError as exc:
        print(f"tcpf-gcs montecarlo: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    sc = load_scenario(args.scenario)
    if not sc.has_trajectories:
        print(
            f"tcpf-gcs montecarlo: error: {sc.source}: every vehicle needs a trajectory to fly",
            file=sys.stderr,
        )
        return EXIT_BAD_INPUT
    out = (
        Path(args.out)
        if args.out
        else Path("out/montecarlo") / f"{sc.mission.fleet}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    workers = min(config.resolved_workers, config.runs)
    t0 = time.perf_counter()
    load_before = list(os.getloadavg())
    with Progress(
        TextColumn("[bold]montecarlo[/]"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("worst {task.fields[worst]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err,
        disable=args.no_progress,
    ) as bar:
        task = bar.add_task("runs", total=config.runs, worst="—")
        worst = [0.0]

        def progress(done: int, total: int, r: RunResult) -> None:
            s = r.arrival_spread_s if r.all_arrived else math.inf
            worst[0] = max(worst[0], s)
            w = f"{worst[0] * 1000:.1f} ms" if math.isfinite(worst[0]) else "not arrived"
            bar.update(task, completed=done, worst=w)

        results = run_campaign(config, sc, progress=progress)
    wall = time.perf_counter() - t0
    extra = {
        "machine": machine_info() | {"load_average_before": load_before},
        "workers": workers,
        "campaign_wall_s": wall,
    }
    csv_path, json_path = write_campaign(out, config, sc, results, extra)
    s = summarize(results)
    con = Console()
    table = Table(title=f"arrival spread over {s.runs} runs of {sc.source} (seed {config.seed})")
    table.add_column("statistic")
    table.add_column("value", justify="right")
    for name, value in (
        ("median", _ms(s.spread_median_s)),
        ("p90", _ms(s.spread_p90_s)),
        ("p99", _ms(s.spread_p99_s)),
        ("max", _ms(s.spread_max_s)),
        ("within 50 ms", f"{100 * s.within_50ms_fraction:.1f} %"),
        ("within 100 ms", f"{100 * s.within_100ms_fraction:.1f} %"),
        ("every vehicle arrived", f"{s.all_arrived_runs} / {s.runs}"),
        ("runs that failed", str(s.failed_runs)),
    ):
        table.add_row(name, value)
    con.print(table)
    hist = histogram(results, HISTOGRAM_EDGES_S)
    last = max((k for k, (_, _, c) in enumerate(hist) if c), default=0)
    hist = hist[: last + 1]
    top = max((c for _, _, c in hist), default=0) or 1
    for lo, hi, c in hist:
        label = f"[{lo * 1000:g}, {hi * 1000:g}) ms" if math.isfinite(hi) else f"≥ {lo * 1000:g} ms"
        con.print(f"  {label:>16} {c:5d} {'█' * round(40 * c / top)}", highlight=False)
    con.print(
        f"{s.runs} runs on {workers} worker(s) in {wall:.1f} s wall "
        f"({s.cpu_s_total:.0f} CPU s, {s.sim_s_total:.0f} simulated s); "
        f"{csv_path}, {json_path}",
        highlight=False,
    )
    for r in results:
        if r.error is not None:
            con.print(f"  run {r.index}: {r.error}", highlight=False)
    return EXIT_OK if s.all_arrived_runs == s.runs else EXIT_FAIL
