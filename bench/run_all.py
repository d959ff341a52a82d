"""``make bench``: every benchmark in ``bench/`` in turn, then where the results are.

Runs ``python -m bench.<name>`` for every ``bench/bench_*.py`` in name order, each in its own
process (their command lines are their own, and one that fails does not stop the others), with
the output streaming to the terminal. Every benchmark writes ``out/bench/<topic>.json``;
``docs/benchmarks.md`` has a section per benchmark with the measured tables. Exit status 1 if
any benchmark failed.

Run ``.venv/bin/python -m bench.run_all [NAME ...]`` (e.g. ``bench_mission``) to run only some.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
OUT = BENCH.parent / "out" / "bench"


def benchmarks(names: list[str]) -> list[str]:
    """Module names of the benchmarks to run (all of them if ``names`` is empty)."""
    found = sorted(p.stem for p in BENCH.glob("bench_*.py"))
    unknown = sorted(set(names) - set(found))
    if unknown:
        raise SystemExit(f"unknown benchmark(s) {unknown}; have {found}")
    return [n for n in found if not names or n in names]


def main(argv: list[str] | None = None) -> int:
    names = benchmarks(list(sys.argv[1:] if argv is None else argv))
    results: list[tuple[str, int, float]] = []
    for name in names:
        print(f"\n=== {name} ===", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.run([sys.executable, "-m", f"bench.{name}"], cwd=BENCH.parent).returncode
        results.append((name, rc, time.perf_counter() - t0))
    print("\n=== summary ===")
    for name, rc, wall in results:
        print(f"  {name:<24} {'ok' if rc == 0 else f'FAILED (exit {rc})':<16} {wall:7.0f} s")
    print(f"results: {OUT}/*.json; tables: docs/benchmarks.md")
    for p in sorted(OUT.glob("*.json")):
        when = time.strftime("%Y-%m-%d %H:%M", time.localtime(p.stat().st_mtime))
        print(f"  {p.relative_to(BENCH.parent)}  (written {when})")
    return 1 if any(rc != 0 for _, rc, _ in results) else 0


if __name__ == "__main__":
    sys.exit(main())
