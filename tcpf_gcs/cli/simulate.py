"""``tcpf-gcs simulate``: fly a scenario in the lockstep harness (deterministic, no sockets)."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from tcpf_core.scenario import load_scenario
from tcpf_gcs.cli import EXIT_FAIL, EXIT_OK
from tcpf_gcs.cli.gcs_common import assumption3_verdict
from tcpf_gcs.lockstep import run_lockstep

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Install ``simulate``."""
    p = sub.add_parser(
        "simulate",
        help="fly a scenario in the lockstep harness and write a run directory",
        description=(
            "Compose the simulated vehicles, the coordination agents and the link schedule in "
            "one process with a simulated clock and fly the mission faster than real time. "
            "The run directory has the same layout as a SITL run (see docs/user-guide.md)."
        ),
    )
    p.add_argument("scenario", help="scenario TOML file (with trajectories)")
    p.add_argument("-o", "--out", help="run directory (default out/runs/<fleet>-lockstep-<time>)")
    p.add_argument("--physics-hz", type=float, default=400.0, help="physics rate (default 400)")
    p.add_argument(
        "--max-mission-s", type=float, help="stop at this mission time (default 1.5·t_f)"
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="fly a schedule that violates the Assumption 3 it claims (refused otherwise)",
    )
    p.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario)
    result, verdict = assumption3_verdict(sc)
    if result is not None and not result.holds:
        print(f"simulate: {verdict}")
        if not args.force:
            print(
                "simulate: refused (the schedule does not meet its claim); --force flies it anyway"
            )
            return EXIT_FAIL
        print("simulate: WARNING: flying a schedule that violates its claim (--force)")
    out = (
        Path(args.out)
        if args.out
        else Path("out/runs") / (f"{sc.mission.fleet}-lockstep-{time.strftime('%Y%m%d-%H%M%S')}")
    )
    result = run_lockstep(sc, out, physics_hz=args.physics_hz, max_mission_s=args.max_mission_s)
    print(f"{out}: {result.sim_s:.2f} s simulated in {result.wall_s:.2f} s wall")
    for vid, t in sorted(result.arrival_mission_s.items()):
        where = f"arrived at mission time {t:.3f} s" if t is not None else "did not arrive"
        print(f"  vehicle {vid}: {where}, final γ = {result.final_gamma[vid]:.4f} s")
    spread = result.arrival_spread_s
    if math.isnan(spread):
        print("  not every vehicle arrived")
        return EXIT_FAIL
    print(f"  arrival spread {spread * 1000:.2f} ms")
    return EXIT_OK
