"""Coordination agents in SITL: γ latency, loop jitter, CPU per agent; lockstep speed.

Run ``.venv/bin/python -m bench.bench_agent [--quick]``; writes ``out/bench/agent.json``.

For n = 5, 10, 20 (``paper_5quad``, ``scale_10``, ``scale_20``), with one agent process per
vehicle and with all agents co-hosted in one process (the simulators are co-hosted in one
process in every case), a real fleet is launched, armed, taken off, brought to its start points
and flown for ``--fly-s`` seconds of mission time. From the agents' own summaries:

* **γ latency**: transport latency of every γ sample, from the sender's publish to the
  receiver's Zenoh handler (both stamped with mission time on the same host); per link p50/p99,
  reported as the median of the links' p50 and the maximum of their p99; and the age of the γ
  each time it entered the coordination law (publish → use, which adds the wait for the next
  agent tick);
* **loop jitter**: how late each agent tick started against its deadline, p99 over the host;
* **CPU per agent**: user + system time of the agent processes during the flight window, per
  agent, as a share of one core.

The baseline, measured in the same run: a raw Zenoh ping-pong between two processes (the same
loopback router/client topology), one way = round trip / 2. The lockstep harness's wall time
for the paper mission is measured too (target ≤ 2 s).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

from bench.bench_zenoh import bench_raw_rtt
from tcpf_gcs.fleet.launcher import FleetLauncher, FleetOptions
from tcpf_gcs.gcs.fleet_view import FleetView
from tcpf_gcs.gcs.mission import run_mission
from tcpf_gcs.lockstep import run_lockstep
from tcpf_gcs.ports import find_free_plan
from tcpf_gcs.scenario import load_scenario

SCENARIOS = {
    5: "scenarios/paper_5quad.toml",
    10: "scenarios/scale_10.toml",
    20: "scenarios/scale_20.toml",
}


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (from /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks


def fleet_run(n: int, cohost_agents: bool, fly_s: float, out: Path) -> dict[str, object]:
    scenario = Path(SCENARIOS[n])
    plan = find_free_plan(n, start=4000, step=300)
    run_dir = out / f"n{n}-{'cohost' if cohost_agents else 'process'}"
    opts = FleetOptions(
        port_offset=plan.offset,
        cohost_sims=True,
        cohost=cohost_agents,
        healthy_timeout_s=60.0,
        ready_timeout_s=60.0,
    )
    L = FleetLauncher(scenario, run_dir, opts)
    cpu: dict[str, float] = {}
    t_window = 0.0
    try:
        L.up()
        agents = {name: p.pid for name, p in L.supervisor.processes.items() if "agent" in name}
        view = FleetView(L.session, L.clock.monotonic)
        marks: dict[str, tuple[float, dict[str, float]]] = {}

        def progress(msg: str) -> None:
            if msg == "fly":
                marks["start"] = (time.monotonic(), {k: _cpu_s(p) for k, p in agents.items()})

        run_mission(
            L.session, L.scenario, view, progress=progress, fly_for_s=fly_s, start_lead_s=1.0
        )
        t1, c1 = time.monotonic(), {k: _cpu_s(p) for k, p in agents.items()}
        t0, c0 = marks["start"]
        t_window = t1 - t0
        cpu = {k: (c1[k] - c0[k]) / t_window for k in agents}
        bring_up = L.bring_up_s
    finally:
        L.down()
    lat_p50, lat_p99, age_p50, age_p99, late_p99, missed = [], [], [], [], [], []
    for vid in L.scenario.vehicle_ids:
        s = json.loads((run_dir / "vehicles" / str(vid) / "summary.json").read_text())
        for link in s["links"].values():
            if link.get("latency_p50_ms") is not None and link["received"] > 0:
                lat_p50.append(link["latency_p50_ms"])
                lat_p99.append(link["latency_p99_ms"])
                age_p50.append(link["age_at_use_p50_ms"])
                age_p99.append(link["age_at_use_p99_ms"])
        loop = s.get("loop", {})
        late_p99.append(loop.get("lateness_p99_ms", float("nan")))
        missed.append(loop.get("missed_periods", 0))
    per_agent_cpu = sum(cpu.values()) / n
    return {
        "n": n,
        "agents": "cohosted" if cohost_agents else "process per agent",
        "bring_up_s": bring_up,
        "flight_window_s": t_window,
        "latency_p50_ms": statistics.median(lat_p50),
        "latency_p99_ms": max(lat_p99),
        "age_at_use_p50_ms": statistics.median(age_p50),
        "age_at_use_p99_ms": max(age_p99),
        "loop_lateness_p99_ms": max(late_p99),
        "loop_missed_periods": sum(missed),
        "cpu_per_agent_core_share": per_agent_cpu,
        "cpu_agent_processes": cpu,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--fly-s", type=float, default=8.0, help="mission seconds flown")
    parser.add_argument("--quick", action="store_true", help="n = 5 only")
    parser.add_argument("--out", default="out/bench")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    plan = find_free_plan(1, start=9000, step=50)
    raw = bench_raw_rtt(plan.zenoh(0))
    baseline = {"raw_one_way_p50_ms": raw["p50_ms"] / 2, "raw_one_way_p99_ms": raw["p99_ms"] / 2}
    sc = load_scenario(SCENARIOS[5])
    lock = run_lockstep(sc, None)
    lockstep = {
        "wall_s": lock.wall_s,
        "sim_s": lock.sim_s,
        "real_time_factor": lock.sim_s / lock.wall_s,
        "arrival_spread_s": lock.arrival_spread_s,
    }

    sizes = [5] if args.quick else [5, 10, 20]
    runs = [
        fleet_run(n, cohost, args.fly_s, out / "agent_runs")
        for n in sizes
        for cohost in (False, True)
    ]

    print(
        f"raw Zenoh one way: p50 {baseline['raw_one_way_p50_ms']:.3f} ms, "
        f"p99 {baseline['raw_one_way_p99_ms']:.3f} ms"
    )
    print(
        f"lockstep paper mission: {lockstep['wall_s']:.2f} s wall for {lockstep['sim_s']:.1f} s "
        f"(×{lockstep['real_time_factor']:.1f} real time)"
    )
    print(
        f"{'n':>3} {'agents':<18} {'lat p50':>8} {'lat p99':>8} {'p99/raw':>8} {'use p99':>8} "
        f"{'jitter p99':>10} {'missed':>6} {'CPU/agent':>9} {'bring-up':>8}"
    )
    for r in runs:
        ratio = r["latency_p99_ms"] / baseline["raw_one_way_p99_ms"]
        print(
            f"{r['n']:>3} {r['agents']:<18} {r['latency_p50_ms']:8.3f} {r['latency_p99_ms']:8.3f} "
            f"{ratio:8.1f} {r['age_at_use_p99_ms']:8.2f} {r['loop_lateness_p99_ms']:10.2f} "
            f"{r['loop_missed_periods']:6d} {100 * r['cpu_per_agent_core_share']:8.1f}% "
            f"{r['bring_up_s']:7.1f}s"
        )
    (out / "agent.json").write_text(
        json.dumps(
            {
                "date": time.strftime("%Y-%m-%d"),
                "baseline": baseline,
                "lockstep": lockstep,
                "runs": runs,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
