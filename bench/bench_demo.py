"""``make demo`` end to end with a warm ``.venv``, and fleet bring-up time.

Run ``.venv/bin/python -m bench.bench_demo [--repeat N]``; writes ``out/bench/demo.json``.

Each repeat runs ``python -m tcpf_gcs.demo`` in a fresh process exactly as ``make demo`` does
(SITL mission, lockstep mission, reports, comparison) and records its wall time, the fleet's
bring-up to all-healthy (``run.json`` ``bring_up_s``) and the time of each mission step. The
mission itself lasts t_f = 19.86 s plus the arrival delay: the baseline every other number is
compared with.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--out", default="out/bench")
    args = parser.parse_args()
    out = Path(args.out)
    runs = []
    for k in range(args.repeat):
        demo_out = out / f"demo-{k}"
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "tcpf_gcs.demo", "--out", str(demo_out)],
            capture_output=True,
            text=True,
            check=False,
        )
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            print(proc.stdout[-2000:], proc.stderr[-2000:], sep="\n")
            raise SystemExit(f"demo run {k} failed with status {proc.returncode}")
        run = json.loads((demo_out / "sitl" / "run.json").read_text())
        summary = json.loads((demo_out / "sitl" / "report" / "summary.json").read_text())
        runs.append(
            {
                "wall_s": wall,
                "bring_up_s": run["bring_up_s"],
                "mission_steps_s": run.get("mission_steps_s", {}),
                "arrival_spread_s": summary["arrival"]["spread_s"],
            }
        )
        print(
            f"demo {k}: {wall:.1f} s wall, bring-up {run['bring_up_s']:.1f} s, steps "
            + ", ".join(f"{n} {t:.1f}s" for n, t in run.get("mission_steps_s", {}).items())
        )
    med = {
        "wall_s": statistics.median(r["wall_s"] for r in runs),
        "bring_up_s": statistics.median(r["bring_up_s"] for r in runs),
    }
    print(
        f"median: make demo {med['wall_s']:.1f} s (target ≤ 90 s), bring-up "
        f"{med['bring_up_s']:.1f} s (target ≤ 10 s); mission t_f = 19.86 s"
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / "demo.json").write_text(
        json.dumps({"date": time.strftime("%Y-%m-%d"), "median": med, "runs": runs}, indent=2)
    )


if __name__ == "__main__":
    main()
