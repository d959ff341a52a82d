"""``make demo``: fly the paper's mission on loopback and write its report.

1. check the network: Assumption 3 for the scenario's (T, δ), the exact convergence rate;
2. bring up the SITL fleet (five ``tcpf-sim-vehicle`` and five ``tcpf-agent`` processes, the
   fleet's Zenoh router) and fly the mission through the ground station: arm, take off, fly to
   the start points, start, arrive together, land; then take the fleet down;
3. fly the same scenario in the lockstep harness;
4. write the report of each run and their side-by-side comparison, and print the summary.

Everything goes to ``--out`` (default ``out/``): ``out/sitl/`` and ``out/lockstep/`` are run
directories (``docs/user-guide.md``), their reports are in ``report/`` inside each, and the
comparison in ``out/comparison/``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from rich.console import Console

from tcpf_core.ports import find_free_plan
from tcpf_core.scenario import load_scenario
from tcpf_core.theory.assumption3 import check_assumption3
from tcpf_core.theory.rates import exact_rate
from tcpf_gcs.fleet.launcher import FleetError, FleetLauncher, FleetOptions
from tcpf_gcs.gcs.fleet_view import FleetView
from tcpf_gcs.gcs.mission import MissionError, run_mission
from tcpf_gcs.lockstep import run_lockstep

__all__ = ["main"]

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper_5quad.toml"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; returns the exit status."""
    parser = argparse.ArgumentParser(prog="python -m tcpf_gcs.demo", description=__doc__)
    parser.add_argument("--out", default="out", help="output directory (default out/)")
    parser.add_argument("--scenario", default=str(PAPER), help="scenario (default the paper's)")
    args = parser.parse_args(argv)
    console = Console(highlight=False)
    t_start = time.monotonic()
    out = Path(args.out)
    sc = load_scenario(args.scenario)

    def say(msg: str) -> None:
        console.print(f"[dim]{time.monotonic() - t_start:5.1f} s[/dim]  {msg}")

    # 1. The network.
    if sc.network.T_s is not None and sc.network.delta_s is not None:
        a3 = check_assumption3(sc.schedule, sc.network.T_s, sc.network.delta_s)
        rate = exact_rate(sc.schedule, sc.mission.gains.a, sc.mission.gains.b)
        verdict = "holds" if a3.holds else "FAILS"
        say(
            f"Assumption 3 with T = {float(a3.T_s):g} s, δ = {float(a3.delta_s):g} s {verdict} "
            f"(δ* = {float(a3.delta_star_s):g} s); exact convergence rate "
            f"{rate.rate_per_s:.3f} 1/s (time constant {rate.time_constant_s:.2f} s)"
        )

    # 2. SITL.
    sitl_dir = out / "sitl"
    shutil.rmtree(sitl_dir, ignore_errors=True)
    plan = find_free_plan(sc.n, start=0, step=100)
    launcher = FleetLauncher(Path(args.scenario), sitl_dir, FleetOptions(port_offset=plan.offset))
    say(f"bringing up {sc.n} simulated quadrotors and their agents (port offset {plan.offset})")
    try:
        launcher.up()
        say(
            f"fleet healthy after {launcher.bring_up_s:.1f} s; Zenoh router "
            f"{launcher.plan.zenoh_endpoint()}"
        )
        view = FleetView(
            launcher.session, launcher.clock.monotonic, sitl_dir / "gcs" / "events.csv"
        )
        try:
            mission = run_mission(launcher.session, sc, view, progress=say)
        finally:
            view.close()
        launcher.record(t0_utc_ns=mission.t0_utc_ns, mission_steps_s=mission.steps_s)
    except (FleetError, MissionError) as exc:
        console.print(f"[red]demo failed:[/red] {exc}")
        return 1
    finally:
        launcher.down()
    say("fleet down")

    # 3. Lockstep.
    lock_dir = out / "lockstep"
    shutil.rmtree(lock_dir, ignore_errors=True)
    res = run_lockstep(sc, lock_dir)
    say(f"lockstep harness: {res.sim_s:.1f} s simulated in {res.wall_s:.1f} s")

    # 4. Reports.
    from tcpf_gcs.report.build import build_comparison, build_report
    from tcpf_gcs.report.writers import summary_text

    sitl_report = build_report(sitl_dir)
    lock_report = build_report(lock_dir)
    comp = build_comparison(sitl_dir, lock_dir, out / "comparison")
    say(f"reports written: {sitl_report.out_dir}, {lock_report.out_dir}, {comp.out_dir}")
    console.print()
    console.print(summary_text(sitl_report.summary), markup=False)
    console.print(comp.comparison_txt.read_text(encoding="utf-8"), markup=False)
    console.print(
        f"[bold]Report:[/bold] {sitl_report.out_dir}/ (figures and summary), "
        f"comparison with lockstep in {comp.out_dir}/; "
        f"demo took {time.monotonic() - t_start:.0f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
