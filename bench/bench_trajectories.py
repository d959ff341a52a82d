"""Benchmarks of the trajectory tools: planning, certification, evaluation.

Run with ``.venv/bin/python -m bench.bench_trajectories``. Prints a table and writes the raw
results to ``out/bench/trajectories.json``.

Targets (issue 3): paper mission planned in ≤ 10 s; 20 vehicles in ≤ 2 min; certification of
all pairs of the paper mission in ≤ 0.5 s; evaluation of 5 trajectories at 10,000 instants in
≤ 5 ms. Evaluation is also compared with a naive baseline measured in the same run: de
Casteljau's algorithm vectorised over instants in numpy (O(N²) per instant). The evaluation
rows are measured twice: in this process (OpenBLAS with its default threads) and in a child
process with ``OPENBLAS_NUM_THREADS=1``, because on a loaded 2-core machine OpenBLAS's threads
make small matrix products up to 10× slower.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from tcpf_core.scenario import load_scenario
from tcpf_core.trajectories import (
    FleetTrajectories,
    certify_fleet_separation,
    certify_plan,
    load_spec,
    plan,
)

OUT = Path("out/bench/trajectories.json")


def _timed(fn: Callable[[], Any], repeat: int, number: int = 1) -> list[float]:
    """Wall-clock seconds per call, ``repeat`` samples of ``number`` calls each."""
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number)
    return samples


def _fleet(name: str) -> FleetTrajectories:
    sc = load_scenario(f"scenarios/{name}.toml")
    return FleetTrajectories.from_scenario_configs(sc.trajectories, sc.mission.t_f_s)


def _row(name: str, samples: list[float], target_s: float | None, **extra: Any) -> dict[str, Any]:
    return {
        "name": name,
        "median_s": statistics.median(samples),
        "min_s": min(samples),
        "samples": len(samples),
        "target_s": target_s,
        **extra,
    }


def _evaluation_rows() -> list[dict[str, Any]]:
    """Evaluation of the paper's 5 trajectories at 10,000 instants, against de Casteljau, and
    the controller-rate calls."""
    paper = _fleet("paper_5quad")
    trajs = {vid: paper[vid] for vid in paper.vehicle_ids}
    t = np.linspace(0.0, paper.t_f_s, 10_000)
    per_vehicle = _timed(lambda: [tr.position(t) for tr in trajs.values()], 30, 5)
    fleet_eval = _timed(lambda: paper.positions(t), 30, 5)
    baseline = _timed(lambda: [tr.curve.evaluate_de_casteljau(t) for tr in trajs.values()], 10)
    ref = np.stack([tr.curve.evaluate_de_casteljau(t) for tr in trajs.values()], axis=1)
    err = float(np.abs(paper.positions(t) - ref).max())
    base_med = statistics.median(baseline)
    s20 = _fleet("scale_20")
    tr1 = trajs[1]
    gam = np.linspace(1.0, 18.0, 5)
    gam20 = np.linspace(1.0, 28.0, 20)
    return [
        _row(
            "evaluate 5 trajectories × 10,000 instants (Trajectory.position each)",
            per_vehicle,
            5e-3,
            speedup_vs_de_casteljau=base_med / statistics.median(per_vehicle),
        ),
        _row(
            "evaluate 5 trajectories × 10,000 instants (FleetTrajectories.positions)",
            fleet_eval,
            5e-3,
            speedup_vs_de_casteljau=base_med / statistics.median(fleet_eval),
            max_abs_diff_vs_de_casteljau_m=err,
        ),
        _row("baseline: de Casteljau in numpy, 5 × 10,000", baseline, None),
        _row(
            "Trajectory.state(γ) (p, ṗ, p̈ at one instant)",
            _timed(lambda: tr1.state(7.3), 20, 2000),
            None,
        ),
        _row(
            "FleetTrajectories.states(γ) (5 vehicles)",
            _timed(lambda: paper.states(gam), 20, 2000),
            None,
        ),
        _row(
            "FleetTrajectories.states(γ) (20 vehicles)",
            _timed(lambda: s20.states(gam20), 20, 2000),
            None,
        ),
    ]


def main() -> dict[str, Any]:
    results: dict[str, Any] = {
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "rows": [],
    }
    rows: list[dict[str, Any]] = results["rows"]

    def row(name: str, samples: list[float], target_s: float | None, **extra: Any) -> None:
        rows.append(_row(name, samples, target_s, **extra))

    # --- planning
    paper_spec = load_spec("scenarios/paper_5quad.plan.toml")
    result = plan(paper_spec)
    row(
        "plan paper mission (5 vehicles, degree 10)",
        _timed(lambda: plan(paper_spec), 5),
        10.0,
        iterations=result.solver.iterations,
        rounds=result.solver.rounds,
    )
    spec10 = load_spec("scenarios/scale_10.plan.toml")
    r10 = plan(spec10)
    row(
        "plan scale_10 (10 vehicles)",
        _timed(lambda: plan(spec10), 2),
        None,
        iterations=r10.solver.iterations,
    )
    spec20 = load_spec("scenarios/scale_20.plan.toml")
    r20_holder: list[Any] = []
    row(
        "plan scale_20 (20 vehicles)",
        _timed(lambda: r20_holder.append(plan(spec20)), 2),
        120.0,
        iterations=0,
    )
    rows[-1]["iterations"] = r20_holder[-1].solver.iterations

    # --- certification
    paper = _fleet("paper_5quad")
    trajs = {vid: paper[vid] for vid in paper.vehicle_ids}
    row(
        "certify all 10 pairs of the paper mission (1 mm bracket)",
        _timed(lambda: certify_fleet_separation(trajs, 10.0, tol_m=1e-3), 20),
        0.5,
    )
    row(
        "certify all 10 pairs, early exit (verdict only)",
        _timed(lambda: certify_fleet_separation(trajs, 10.0, early_exit=True), 20),
        None,
    )
    curves = {vid: paper[vid].curve for vid in paper.vehicle_ids}
    row(
        "certify the whole paper plan (pairs, speed, accel, altitude, lengths)",
        _timed(lambda: certify_plan(paper_spec, curves), 10),
        None,
    )
    s20 = _fleet("scale_20")
    trajs20 = {vid: s20[vid] for vid in s20.vehicle_ids}
    row(
        "certify all 190 pairs of scale_20 (1 mm bracket)",
        _timed(lambda: certify_fleet_separation(trajs20, 10.0), 3),
        None,
    )

    # --- evaluation, in this process and in one with single-threaded OpenBLAS
    for r in _evaluation_rows():
        rows.append(r)
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    child = subprocess.run(
        [sys.executable, "-m", "bench.bench_trajectories", "--evaluation-json"],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        check=True,
    )
    for r in json.loads(child.stdout):
        r["name"] += " [OpenBLAS 1 thread]"
        rows.append(r)

    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    _print(results)
    return results


def _fmt(seconds: float) -> str:
    if seconds >= 1.0:
        return f"{seconds:.2f} s"
    if seconds >= 1e-3:
        return f"{seconds * 1e3:.2f} ms"
    return f"{seconds * 1e6:.1f} µs"


def _print(results: dict[str, Any]) -> None:
    print(f"trajectories benchmark, {results['date']}, {results['machine']['cpus']} CPUs")
    width = max(len(r["name"]) for r in results["rows"])
    print(f"{'benchmark':<{width}}  {'median':>10}  {'target':>8}  notes")
    for r in results["rows"]:
        target = "" if r["target_s"] is None else _fmt(r["target_s"])
        ok = (
            ""
            if r["target_s"] is None
            else ("  met" if r["median_s"] <= r["target_s"] else "  MISSED")
        )
        notes = []
        if "speedup_vs_de_casteljau" in r:
            notes.append(f"×{r['speedup_vs_de_casteljau']:.1f} vs de Casteljau")
        if r.get("iterations"):
            notes.append(f"{r['iterations']} SLSQP iterations")
        print(
            f"{r['name']:<{width}}  {_fmt(r['median_s']):>10}  {target:>8}{ok}  {'; '.join(notes)}"
        )
    print(f"wrote {OUT}")


if __name__ == "__main__":
    if sys.argv[1:] == ["--evaluation-json"]:
        print(json.dumps(_evaluation_rows()))
    else:
        main()
