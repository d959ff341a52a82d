"""Scale: n = 5, 10, 20 in the lockstep harness and in co-hosted SITL — real-time factor, CPU,
arrival spread.

Run ``.venv/bin/python -m bench.bench_scale [--sizes 5,10,20] [--sitl-sizes 10,20]
[--no-sitl] [--max-load 2] [--quiet-wait-s 300]``; writes ``out/bench/scale.json`` (and the SITL
run directories under ``out/bench/scale_runs/``)
and prints the tables of ``docs/benchmarks.md`` § Scale.

Scenarios, flown as shipped: ``paper_5quad`` (n = 5), ``scale_10`` and ``scale_20`` (planned
trajectories within 2.5 m/s climb and descent, ``MPC_Z_VEL_MAX_DN`` 3 m/s, 3-slot circulant
schedules ``circulant_schedule(n, (2, 5, 6), "0.03")`` satisfying Assumption 3 with T = 0.09 s,
δ = 0.03 s). Each row records the exact asymptotic rate of the scenario's schedule (``tcpf-gcs
topology check``). The flight helpers are ``tests/integration/test_scale.py``'s.

* **Lockstep** (one process, simulated clock, 400 Hz physics, 100 Hz agents): wall time, CPU
  time, real-time factor (simulated s / wall s: the harness flies start, mission and a 2 s margin
  at one pace), CPU seconds per simulated second for the fleet and per vehicle, arrival spread.
* **Co-hosted SITL** (``FleetOptions(cohost=True)``: one simulator process stepping every vehicle,
  one agent process hosting every agent, the launcher's embedded Zenoh router, the GCS mission
  sequence in this process): bring-up, the whole flight's wall time, the simulator host's own
  real-time factor and missed deadlines, the agents' loop lateness, CPU per process over the
  mission window (START to the last arrival, from ``/proc/<pid>/stat``), arrival spread. SITL
  runs on the wall clock, so one simulated second is one wall second while the simulator keeps
  real time (its real-time factor says whether it did).

The machine is shared with other jobs: before each measurement the script waits (bounded by
``--quiet-wait-s``) for the 1-minute load average to drop below ``--max-load`` and records the
load with every measurement; CPU seconds are less sensitive to the load than wall times.

Exit status 1 if some fleet did not arrive, or arrived further apart than the tests' bounds
(``LOCKSTEP_SPREAD_BOUND_S``, ``SITL_SPREAD_BOUND_S``); CI flies the 10-vehicle SITL flight too,
the 20-vehicle one is checked only here (docs/benchmarks.md § Scale).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tests" / "integration")]

from test_scale import (  # noqa: E402  (the flights live with their tests)
    LOCKSTEP_SPREAD_BOUND_S,
    SITL_SPREAD_BOUND_S,
    fly_cohosted,
    fly_lockstep,
    planned_vertical_speeds_m_s,
    schedule_rate_per_s,
    vertical_limits_m_s,
)

from tcpf_core.scenario import load_scenario  # noqa: E402
from tcpf_gcs.montecarlo import machine_info, wait_for_quiet  # noqa: E402

SCENARIOS = {
    5: Path("scenarios/paper_5quad.toml"),
    10: Path("scenarios/scale_10.toml"),
    20: Path("scenarios/scale_20.toml"),
}


def _sizes(text: str) -> list[int]:
    sizes = [int(x) for x in text.split(",") if x]
    unknown = sorted(set(sizes) - set(SCENARIOS))
    if unknown:
        raise argparse.ArgumentTypeError(f"no scenario for n = {unknown}; have {list(SCENARIOS)}")
    return sizes


def _finite(x: float) -> float | None:
    return x if isinstance(x, float) and math.isfinite(x) else None


def measure_lockstep(n: int, quiet: tuple[float, float]) -> dict[str, Any]:
    scenario = load_scenario(SCENARIOS[n])
    climb, descent = planned_vertical_speeds_m_s(scenario)
    load = wait_for_quiet(*quiet)
    r, cpu = fly_lockstep(scenario)
    arrivals = [t for t in r.arrival_mission_s.values() if t is not None]
    return {
        "n": n,
        "scenario": str(SCENARIOS[n]),
        "t_f_s": scenario.mission.t_f_s,
        "exact_rate_per_s": schedule_rate_per_s(scenario),
        "planned_climb_m_s": climb,
        "planned_descent_m_s": descent,
        "limits_m_s": vertical_limits_m_s(scenario),
        "arrived": len(arrivals),
        "spread_s": _finite(r.arrival_spread_s),
        "arrival_range_s": [min(arrivals), max(arrivals)] if arrivals else None,
        "wall_s": r.wall_s,
        "cpu_s": cpu,
        "sim_s": r.sim_s,
        "real_time_factor": r.sim_s / r.wall_s,
        "cpu_s_per_sim_s": cpu / r.sim_s,
        "cpu_s_per_sim_s_per_vehicle": cpu / r.sim_s / n,
        "load_before": load,
        "load_after": os.getloadavg(),
    }


def measure_sitl(n: int, runs_dir: Path, quiet: tuple[float, float]) -> dict[str, Any]:
    load = wait_for_quiet(*quiet)
    scenario = SCENARIOS[n]
    f = fly_cohosted(scenario, runs_dir / f"sitl_{n}")
    cpu_total = sum(f.cpu_s.values())
    # A fleet that never started the mission has an empty window: its rates are NaN, not errors.
    window_s = f.mission_wall_s if f.mission_wall_s > 0 else math.nan
    sim_s = window_s * f.sim_loop.get("real_time_factor", math.nan)
    return {
        "n": n,
        "scenario": str(scenario),
        "exact_rate_per_s": schedule_rate_per_s(f.scenario),
        "error": f.error,
        "arrived": sum(t is not None for t in f.arrivals.values()),
        "spread_s": _finite(f.spread_s),
        "arrivals": f.arrivals,
        "bring_up_s": f.bring_up_s,
        "flight_wall_s": f.flight_wall_s,
        "mission_wall_s": f.mission_wall_s,
        "mission_span_s": f.mission_span_s,
        "cpu_s": f.cpu_s,
        "cpu_cores_used": cpu_total / window_s,
        "cpu_s_per_sim_s": cpu_total / sim_s,
        "cpu_s_per_sim_s_per_vehicle": cpu_total / sim_s / n,
        "sim_cpu_s_per_sim_s_per_vehicle": f.cpu_s["simulators"] / sim_s / n,
        "agent_cpu_s_per_sim_s_per_vehicle": f.cpu_s["agents"] / sim_s / n,
        "sim_real_time_factor": f.sim_loop.get("real_time_factor"),
        "sim_missed_deadline_fraction": f.sim_loop.get("missed_deadline_fraction"),
        "sim_busy_fraction": f.sim_loop.get("busy_fraction"),
        "sim_resyncs": f.sim_loop.get("resyncs"),
        "agent_lateness_p99_ms_max": max(a["lateness_p99_ms"] for a in f.agent_loop.values()),
        "agent_lateness_max_ms_max": max(a["lateness_max_ms"] for a in f.agent_loop.values()),
        "sim_start_lateness_max_s": f.sim_loop.get("start_lateness_max_s"),
        "sim_catch_up_ticks_max": f.sim_loop.get("catch_up_ticks_max"),
        "load_before": load,
        "load_at_arrival": f.load_average,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=_sizes, default=[5, 10, 20], help="lockstep sizes")
    parser.add_argument("--sitl-sizes", type=_sizes, default=[10, 20], help="SITL sizes")
    parser.add_argument("--no-sitl", action="store_true", help="lockstep only")
    parser.add_argument("--max-load", type=float, default=2.0, help="wait for a load below this")
    parser.add_argument("--quiet-wait-s", type=float, default=300.0, help="longest such wait, s")
    parser.add_argument("--out", default="out/bench")
    args = parser.parse_args()
    os.chdir(ROOT)  # the scenarios are named relative to the repository
    out = Path(args.out)
    doc: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "machine": machine_info(),
        "lockstep": [],
        "sitl": [],
    }
    quiet = (args.max_load, args.quiet_wait_s)
    for n in args.sizes:
        doc["lockstep"].append(measure_lockstep(n, quiet))
        print(f"lockstep n = {n}: {json.dumps(doc['lockstep'][-1])}", flush=True)
    if not args.no_sitl:
        for n in args.sitl_sizes:  # one fleet at a time
            doc["sitl"].append(measure_sitl(n, out / "scale_runs", quiet))
            print(f"SITL n = {n}: {json.dumps(doc['sitl'][-1], default=str)}", flush=True)
    doc["machine"]["load_after"] = os.getloadavg()
    out.mkdir(parents=True, exist_ok=True)
    (out / "scale.json").write_text(json.dumps(doc, indent=2, default=str), encoding="utf-8")
    print_tables(doc)
    failed = [
        f"{kind} n = {row['n']}: {row['arrived']}/{row['n']} arrived, spread {row['spread_s']}"
        for kind, rows, bounds in (
            ("lockstep", doc["lockstep"], LOCKSTEP_SPREAD_BOUND_S),
            ("co-hosted SITL", doc["sitl"], SITL_SPREAD_BOUND_S),
        )
        for row in rows
        if row["arrived"] != row["n"]
        or row["spread_s"] is None
        or row["spread_s"] > bounds.get(row["n"], math.inf)
    ]
    failed += [f"co-hosted SITL n = {r['n']}: {r['error']}" for r in doc["sitl"] if r["error"]]
    for line in failed:
        print(f"FAILED: {line}", file=sys.stderr)
    if failed:
        sys.exit(1)


def _ms(x: float | None) -> str:
    return "—" if x is None else (f"{1000 * x:.1f} ms" if x < 1.0 else f"{x:.2f} s")


def print_tables(doc: dict[str, Any]) -> None:
    m = doc["machine"]
    print(
        f"\n{doc['date']}, {m['cpus']} × {m['cpu_model']}, load {m['load_average'][0]:.2f} → "
        f"{m['load_after'][0]:.2f}"
    )
    print(
        "\n| lockstep, n | t_f | exact rate | planned climb / descent, limits UP / DN | wall | CPU "
        "| real-time factor | CPU ms / sim s per vehicle | arrival spread | load |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for f in doc["lockstep"]:
        up, dn = f["limits_m_s"]
        print(
            f"| {f['n']} | {f['t_f_s']:g} s | {f['exact_rate_per_s']:.3f} 1/s | "
            f"{f['planned_climb_m_s']:.2f} / "
            f"{f['planned_descent_m_s']:.2f} m/s, {up:g} / {dn:g} m/s | {f['wall_s']:.1f} s | "
            f"{f['cpu_s']:.1f} s | {f['real_time_factor']:.2f} | "
            f"{1000 * f['cpu_s_per_sim_s_per_vehicle']:.1f} | "
            f"{f['arrived']}/{f['n']}, {_ms(f['spread_s'])} | {f['load_before']:.1f} |"
        )
    if not doc["sitl"]:
        return
    print(
        "\n| co-hosted SITL, n | bring-up | whole flight | simulator RTF | missed deadlines "
        "| agents' lateness p99 | CPU (sims + agents + launcher) over the mission "
        "| CPU ms / sim s per vehicle (sims, agents) | arrival spread | load |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in doc["sitl"]:
        c = r["cpu_s"]
        print(
            f"| {r['n']} | {r['bring_up_s']:.1f} s | {r['flight_wall_s']:.0f} s | "
            f"{r['sim_real_time_factor']:.3f} | {100 * r['sim_missed_deadline_fraction']:.1f} % | "
            f"{r['agent_lateness_p99_ms_max']:.1f} ms | {c['simulators']:.1f} + {c['agents']:.1f} "
            f"+ {c['launcher']:.1f} s in {r['mission_wall_s']:.1f} s "
            f"({r['cpu_cores_used']:.2f} cores) | "
            f"{1000 * r['sim_cpu_s_per_sim_s_per_vehicle']:.0f}, "
            f"{1000 * r['agent_cpu_s_per_sim_s_per_vehicle']:.0f} | "
            f"{r['arrived']}/{r['n']}, {_ms(r['spread_s'])}"
            f"{' (mission stopped)' if r['error'] else ''} | {r['load_before']:.1f} → "
            f"{r['load_at_arrival'][0]:.1f} |"
        )


if __name__ == "__main__":
    main()
