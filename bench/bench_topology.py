"""Assumption-3 checker cost: the issue's case (1,000 slots over 100 vehicles) and growth.

Run: ``.venv/bin/python -m bench.bench_topology``. Writes ``out/bench/topology.json``.

Schedules are random but reproducible: slot k carries the ring edge (k+1 mod n) ← (k mod n)
plus ``extra`` random edges, for 10–30 ms. Each configuration is checked at (T_min(δ), δ) with
δ = 5 ms, the tightest window that holds, so every window start is really examined. The
baseline is the same sweep with the local tree repair disabled (a full spanning-tree search at
every tested interval), measured in the same run; timings are medians of ``--repeat`` runs.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import statistics
import time
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path

import numpy as np

from tcpf_core.theory import assumption3 as a3
from tcpf_core.topology import Schedule

DELTA = Fraction(5, 1000)


def random_schedule(n_slots: int, n: int, extra: int = 3, seed: int = 0) -> Schedule:
    """A periodic schedule whose union graph contains a directed ring (so T_min exists)."""
    rng = random.Random(seed)
    ids = list(range(1, n + 1))
    slots = []
    for k in range(n_slots):
        edges = {((k + 1) % n + 1, k % n + 1)}
        while len(edges) < 1 + extra:
            i, j = rng.sample(ids, 2)
            edges.add((i, j))
        slots.append((sorted(edges), Fraction(rng.randint(10, 30), 1000)))
    return Schedule.from_edge_lists(ids, slots)


def _median_time(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _without_repair(fn: Callable[[], object]) -> Callable[[], object]:
    def run() -> object:
        original = a3._Arborescence._repair
        a3._Arborescence._repair = lambda self: False  # force a full search
        try:
            return fn()
        finally:
            a3._Arborescence._repair = original

    return run


def measure(n_slots: int, n: int, repeat: int) -> dict[str, float]:
    sched = random_schedule(n_slots, n)
    t_min = a3.min_window(sched, DELTA)
    assert t_min is not None
    verdict = a3.check_assumption3(sched, t_min, DELTA)
    assert verdict.holds
    below = a3.check_assumption3(sched, t_min - Fraction(1, 4000), DELTA)
    assert not below.holds
    return {
        "slots": n_slots,
        "vehicles": n,
        "edges": len(sched.union_edges),
        "T_min_s": float(t_min),
        "windows_tested": verdict.windows_tested,
        "sweep_s": _median_time(lambda: a3._sweep(sched, t_min, DELTA), repeat),
        "sweep_no_repair_s": _median_time(
            _without_repair(lambda: a3._sweep(sched, t_min, DELTA)), repeat
        ),
        "full_verdict_s": _median_time(lambda: a3.check_assumption3(sched, t_min, DELTA), repeat),
        "t_min_search_s": _median_time(lambda: a3.min_window(sched, DELTA), repeat),
    }


def _slope(xs: list[float], ys: list[float]) -> float:
    return float(np.polyfit(np.log(xs), np.log(ys), 1)[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--out", default="out/bench/topology.json")
    args = parser.parse_args()

    main_case = measure(1000, 100, args.repeat)
    by_slots = [measure(s, 100, max(1, args.repeat // 2)) for s in (125, 250, 500, 2000, 4000)]
    by_slots.insert(3, main_case)
    by_n = [measure(1000, n, max(1, args.repeat // 2)) for n in (10, 25, 50, 200, 400)]
    by_n.insert(3, main_case)

    growth = {
        "full_verdict_vs_slots": _slope(
            [r["slots"] for r in by_slots], [r["full_verdict_s"] for r in by_slots]
        ),
        "full_verdict_vs_vehicles": _slope(
            [r["vehicles"] for r in by_n], [r["full_verdict_s"] for r in by_n]
        ),
        "t_min_vs_slots": _slope(
            [r["slots"] for r in by_slots], [r["t_min_search_s"] for r in by_slots]
        ),
        "t_min_vs_vehicles": _slope(
            [r["vehicles"] for r in by_n], [r["t_min_search_s"] for r in by_n]
        ),
    }
    print("Assumption-3 checker, δ = 5 ms, T = T_min(δ) (median seconds)")
    header = (
        f"{'slots':>6} {'veh':>4} {'edges':>6} {'tested':>7} {'sweep':>8} "
        f"{'no-repair':>9} {'ratio':>6} {'verdict':>8} {'T_min':>8}"
    )
    print(header)
    for r in [*by_slots, *(x for x in by_n if x is not main_case)]:
        ratio = r["sweep_no_repair_s"] / r["sweep_s"]
        print(
            f"{r['slots']:>6} {r['vehicles']:>4} {r['edges']:>6} {r['windows_tested']:>7} "
            f"{r['sweep_s']:>8.4f} {r['sweep_no_repair_s']:>9.4f} {ratio:>6.1f} "
            f"{r['full_verdict_s']:>8.3f} {r['t_min_search_s']:>8.3f}"
        )
    print(f"growth exponents (time ∝ size^k): { {k: round(v, 2) for k, v in growth.items()} }")
    print(
        f"issue case (1,000 slots, 100 vehicles): full verdict {main_case['full_verdict_s']:.3f} s "
        f"(target ≤ 1 s), T_min search {main_case['t_min_search_s']:.3f} s (target ≤ 5 s)"
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "main": main_case,
                "by_slots": by_slots,
                "by_vehicles": by_n,
                "growth": growth,
                "date": time.strftime("%Y-%m-%d"),
            },
            indent=2,
        )
    )
    assert math.isfinite(main_case["full_verdict_s"])


if __name__ == "__main__":
    main()
