"""Monte Carlo campaign: the distribution of the arrival spread, and the parallel speed-up.

Run ``.venv/bin/python -m bench.bench_montecarlo [--runs N] [--seed S] [--scenario FILE]``;
writes ``out/bench/montecarlo.json`` and the campaign's ``results.csv``/``summary.json`` under
``out/bench/montecarlo/``, and prints the tables of ``docs/benchmarks.md`` § Monte Carlo.

1. **Campaign**: ``--runs`` (200) lockstep runs of the scenario (default the paper's), each with
   a random steady wind (0–5 m/s), one gust (0–3 m/s peak, 1–4 s), Dryden turbulence
   (σ 0–1 m/s), random initial path-following errors (|e|, |n|, |u| ≤ 2, 4, 1 m) and random loss
   on every link (0–50 %) — the defaults of :class:`~tcpf_gcs.montecarlo.CampaignConfig` —
   flown by :func:`~tcpf_gcs.montecarlo.run_campaign` over every core, with a progress bar.
   Reported: the spread distribution (median, p90, p99, max, fractions within 50/100 ms), a
   text histogram, the worst runs with what was drawn for them, and the campaign's wall time
   against the sum of its runs' CPU times (the parallelism it really got).
2. **Speed-up**: the first ``--speedup-runs`` (6) runs again with one worker (in this process)
   and with every core; the ratio of wall times, and a check that both gave identical results.

The machine is shared: before each part the script waits (bounded by ``--quiet-wait-s``) for the
1-minute load average to drop below ``--max-load``, and records the load before and after it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from tcpf_core.scenario import load_scenario
from tcpf_gcs.montecarlo import (
    CampaignConfig,
    RunResult,
    histogram,
    machine_info,
    run_campaign,
    summarize,
    wait_for_quiet,
    write_campaign,
)

ROOT = Path(__file__).resolve().parent.parent
EDGES_S = (0.0, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1)


def _campaign(
    config: CampaignConfig, scenario: Any, label: str
) -> tuple[tuple[RunResult, ...], float]:
    with Progress(
        TextColumn(f"[bold]{label}[/]"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
    ) as bar:
        task = bar.add_task(label, total=config.runs)
        t0 = time.perf_counter()
        results = run_campaign(
            config, scenario, progress=lambda done, _t, _r: bar.update(task, completed=done)
        )
        return results, time.perf_counter() - t0


def _outcome(r: RunResult) -> tuple[object, ...]:
    """Everything of a run but its timings (identical across worker counts)."""
    return (r.draw, r.arrival_mission_s, r.sim_s, r.error)


def _ms(x: float | None) -> str:
    return "∞" if x is None or not math.isfinite(x) else f"{1000 * x:.2f} ms"


def _correlations(results: tuple[RunResult, ...]) -> dict[str, float]:
    """Spearman rank correlation of the spread with each drawn quantity (arrived runs)."""
    ok = [r for r in results if r.all_arrived]
    if len(ok) < 3:
        return {}
    spread = np.array([r.arrival_spread_s for r in ok])
    drawn = {
        "steady_wind_speed_m_s": [r.draw.steady_wind_speed_m_s for r in ok],
        "gust_peak_m_s": [r.draw.gust_peak_m_s for r in ok],
        "turbulence_intensity_m_s": [r.draw.turbulence_intensity_m_s for r in ok],
        "loss": [r.draw.loss for r in ok],
        "max_initial_offset_m": [r.draw.max_initial_offset_m for r in ok],
    }

    def ranks(x: np.ndarray) -> np.ndarray:
        return np.argsort(np.argsort(x)).astype(float)

    rs = ranks(spread)
    return {k: float(np.corrcoef(ranks(np.array(v)), rs)[0, 1]) for k, v in drawn.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=200, help="campaign runs (default 200)")
    parser.add_argument("--seed", type=int, default=1, help="campaign seed (default 1)")
    parser.add_argument("--scenario", default="scenarios/paper_5quad.toml")
    parser.add_argument("--workers", type=int, help="worker processes (default: every CPU)")
    parser.add_argument("--speedup-runs", type=int, default=6, help="runs of the speed-up part")
    parser.add_argument("--out", default="out/bench")
    parser.add_argument("--max-load", type=float, default=2.0, help="wait for a load below this")
    parser.add_argument("--quiet-wait-s", type=float, default=300.0, help="longest such wait, s")
    args = parser.parse_args()
    os.chdir(ROOT)
    scenario = load_scenario(args.scenario)
    out = Path(args.out)
    config = CampaignConfig(runs=args.runs, seed=args.seed, workers=args.workers)
    workers = min(config.resolved_workers, config.runs)
    doc: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "machine": machine_info(),
        "scenario": scenario.source,
        "config": asdict(config),
        "workers": workers,
    }

    wait_for_quiet(args.max_load, args.quiet_wait_s)
    load0 = os.getloadavg()
    results, wall = _campaign(config, scenario, f"campaign ({workers} workers)")
    s = summarize(results)
    write_campaign(out / "montecarlo", config, scenario, results, {"campaign_wall_s": wall})
    worst = sorted(
        results, key=lambda r: r.arrival_spread_s if r.all_arrived else math.inf, reverse=True
    )[:5]
    doc["campaign"] = {
        "summary": {
            k: (v if not isinstance(v, float) or math.isfinite(v) else None)
            for k, v in s.__dict__.items()
        },
        "wall_s": wall,
        "cpu_s_total": s.cpu_s_total,
        "parallelism": s.cpu_s_total / wall,
        "run_cpu_s_median": float(np.median([r.cpu_s for r in results])),
        "run_wall_s_median": float(np.median([r.wall_s for r in results])),
        "histogram": [
            [lo, hi if math.isfinite(hi) else None, c] for lo, hi, c in histogram(results, EDGES_S)
        ],
        "spearman_vs_drawn": _correlations(results),
        "worst_runs": [
            {
                "index": r.index,
                "spread_s": r.arrival_spread_s if r.all_arrived else None,
                "error": r.error,
                "steady_wind_speed_m_s": r.draw.steady_wind_speed_m_s,
                "gust_peak_m_s": r.draw.gust_peak_m_s,
                "gust_start_s": r.draw.gust_start_s,
                "turbulence_intensity_m_s": r.draw.turbulence_intensity_m_s,
                "loss": r.draw.loss,
                "max_initial_offset_m": r.draw.max_initial_offset_m,
            }
            for r in worst
        ],
        "load_before": load0,
        "load_after": os.getloadavg(),
    }

    k = min(args.speedup_runs, args.runs)
    wait_for_quiet(args.max_load, args.quiet_wait_s)
    load1 = os.getloadavg()
    serial, serial_wall = _campaign(replace_runs(config, k, 1), scenario, "speed-up, 1 worker")
    parallel, parallel_wall = _campaign(
        replace_runs(config, k, workers), scenario, f"speed-up, {workers} workers"
    )
    doc["speedup"] = {
        "runs": k,
        "workers": workers,
        "serial_wall_s": serial_wall,
        "parallel_wall_s": parallel_wall,
        "speedup": serial_wall / parallel_wall,
        "efficiency": serial_wall / parallel_wall / workers,
        "serial_cpu_s": sum(r.cpu_s for r in serial),
        "parallel_cpu_s": sum(r.cpu_s for r in parallel),
        "identical_results": [_outcome(r) for r in serial] == [_outcome(r) for r in parallel],
        "same_as_campaign": [_outcome(r) for r in serial] == [_outcome(r) for r in results[:k]],
        "load_before": load1,
        "load_after": os.getloadavg(),
    }
    doc["machine"]["load_after"] = os.getloadavg()
    out.mkdir(parents=True, exist_ok=True)
    (out / "montecarlo.json").write_text(json.dumps(doc, indent=2, default=str), encoding="utf-8")
    print_tables(doc)
    if not doc["speedup"]["identical_results"] or not doc["speedup"]["same_as_campaign"]:
        print("ERROR: the results depend on the number of workers", file=sys.stderr)
        sys.exit(1)


def replace_runs(config: CampaignConfig, runs: int, workers: int) -> CampaignConfig:
    """``config`` with another number of runs and workers (same seed: the same first runs)."""
    return replace(config, runs=runs, workers=workers)


def print_tables(doc: dict[str, Any]) -> None:
    m, c, sp = doc["machine"], doc["campaign"], doc["speedup"]
    s = c["summary"]
    print(
        f"\n{doc['date']}, {m['cpus']} × {m['cpu_model']}, load {m['load_average'][0]:.2f} → "
        f"{m['load_after'][0]:.2f}; {doc['scenario']}, seed {doc['config']['seed']}"
    )
    print("\n| statistic | arrival spread |\n| --- | --- |")
    for name, key in (
        ("median", "spread_median_s"),
        ("p90", "spread_p90_s"),
        ("p99", "spread_p99_s"),
        ("max", "spread_max_s"),
    ):
        print(f"| {name} | {_ms(s[key])} |")
    print(f"| within 50 ms | {100 * s['within_50ms_fraction']:.1f} % of {s['runs']} runs |")
    print(f"| within 100 ms | {100 * s['within_100ms_fraction']:.1f} % |")
    print(f"| every vehicle arrived | {s['all_arrived_runs']} / {s['runs']} runs |")
    print("\nhistogram of the arrival spread")
    top = max(cnt for _, _, cnt in c["histogram"]) or 1
    for lo, hi, cnt in c["histogram"]:
        label = f"[{1000 * lo:g}, {1000 * hi:g}) ms" if hi is not None else f"≥ {1000 * lo:g} ms"
        print(f"  {label:>14} {cnt:4d} {'█' * round(40 * cnt / top)}")
    print("\nSpearman correlation of the spread with what was drawn:")
    for key, rho in c["spearman_vs_drawn"].items():
        print(f"  {key:<26} {rho:+.2f}")
    print("\nworst runs:")
    for w in c["worst_runs"]:
        print(
            f"  run {w['index']:3d}: {_ms(w['spread_s'])}, wind {w['steady_wind_speed_m_s']:.1f} "
            f"m/s, gust {w['gust_peak_m_s']:.1f} m/s at {w['gust_start_s']:.1f} s, σ "
            f"{w['turbulence_intensity_m_s']:.2f} m/s, loss {100 * w['loss']:.0f} %, offset ≤ "
            f"{w['max_initial_offset_m']:.1f} m{'; ' + w['error'] if w['error'] else ''}"
        )
    print("\n| campaign | value |\n| --- | --- |")
    print(f"| runs × workers | {s['runs']} × {doc['workers']} |")
    print(f"| wall time | {c['wall_s']:.0f} s ({60 * s['runs'] / c['wall_s']:.0f} runs/min) |")
    print(
        f"| CPU time, sum over the runs | {c['cpu_s_total']:.0f} s "
        f"(median {c['run_cpu_s_median']:.2f} s per run) |"
    )
    print(f"| parallelism (CPU / wall) | {c['parallelism']:.2f} |")
    print(
        f"| speed-up, {sp['runs']} runs, 1 → {sp['workers']} workers | "
        f"{sp['serial_wall_s']:.1f} s → {sp['parallel_wall_s']:.1f} s: "
        f"×{sp['speedup']:.2f} (efficiency {100 * sp['efficiency']:.0f} %) |"
    )
    print(
        f"| identical results for 1 and {sp['workers']} workers | "
        f"{'yes' if sp['identical_results'] and sp['same_as_campaign'] else 'NO'} |"
    )


if __name__ == "__main__":
    main()
