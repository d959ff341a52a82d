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
loopback router/client topology), one way = round trip / 2; once before the fleets (the
machine as quiet as it gets) and once in every fleet run, during the flight, so that it shares
the fleet's load (its ~0.5 s of back-to-back round trips also load the fleet for that time).
A γ sample crosses two hops (agent → the fleet's router process → agent), a ping one.

The lockstep harness's wall time for the paper mission (target ≤ 2 s), repeated
(``--lockstep-repeats``, median reported), without logs (``run_lockstep(scenario)``, the target)
and with the run directory written (``tcpf-gcs simulate``), split by the harness's own
:class:`~tcpf_gcs.lockstep.RoundTiming` into physics, agent ticks and delivery; the agent-tick
micro-benchmark is the mean wall time of one ``Agent.tick()`` in those runs. Its baseline, in
the same script: the simulator alone, the same five vehicles stepped (hovering, no agents) for
the same simulated time, so that the agents' share is a ratio of two measurements taken side
by side on the same (shared) machine.

Besides the medians, the lockstep part reports the agents' and the physics' time as the sum
over rounds of each round's minimum over the repeats (``RoundTiming.per_round``): the runs are
deterministic, so round k is the same work in every repeat, and the minimum filters out the
rounds another job on the machine slowed down (a lower bound: what the work costs on a quiet
machine).

**Scheduling** (``--rt-priority N``): every fleet is flown twice, back to back, under the default
time-sharing policy and with ``FleetOptions(rt_priority=N)`` (agents and the router process
under ``SCHED_FIFO`` N, the simulators at N − 10; the raw ping-pong's echo process during
such a flight at N too, its pinging thread in this process as well). **Background load**
(``--background-load K``): K CPU-bound processes (plain busy loops under the default policy,
started after the quiet wait and stopped after the flight) stand for the rest of a companion
computer's work, or for other jobs on a shared host.

The machine is described in the output (cores, CPU model, Python) with the 1-minute load
average sampled every 2 s during each part: on a shared 2-core machine, jitter and latency
percentiles depend on what else runs. Each part first waits (bounded, ``--quiet-load``,
``--quiet-timeout-s``) for the load average to fall below a threshold.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from bench.bench_zenoh import bench_raw_rtt
from tcpf_core.ports import find_free_plan
from tcpf_core.scenario import load_scenario
from tcpf_gcs.fleet.launcher import FleetLauncher, FleetOptions
from tcpf_gcs.gcs.fleet_view import FleetView
from tcpf_gcs.gcs.mission import run_mission
from tcpf_gcs.lockstep import LockstepHarness, run_lockstep
from tcpf_gcs.montecarlo import machine_info, wait_for_quiet

SCENARIOS = {
    5: "scenarios/paper_5quad.toml",
    10: "scenarios/scale_10.toml",
    20: "scenarios/scale_20.toml",
}


class LoadSampler:
    """The 1-minute load average, sampled every ``period_s`` in a thread, per named part."""

    def __init__(self, period_s: float = 2.0) -> None:
        self.period_s = period_s
        self.samples: dict[str, list[float]] = {}
        self._part = "start"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def part(self, name: str) -> None:
        """Samples from now on belong to ``name``."""
        self._part = name
        self.samples.setdefault(name, []).append(os.getloadavg()[0])

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.samples.setdefault(self._part, []).append(os.getloadavg()[0])

    def summary(self) -> dict[str, dict[str, float]]:
        """min / mean / max load average per part."""
        self._stop.set()
        return {
            k: {"min": min(v), "mean": statistics.fmean(v), "max": max(v)}
            for k, v in self.samples.items()
            if v
        }


def quiet_wait(max_load: float | None, timeout_s: float) -> dict[str, float]:
    """:func:`~tcpf_gcs.montecarlo.wait_for_quiet` (none if ``max_load`` is None), timed:
    ``waited_s`` and the ``load`` when done waiting (above ``max_load`` on a timeout)."""
    t0 = time.monotonic()
    value = os.getloadavg()[0] if max_load is None else wait_for_quiet(max_load, timeout_s)
    return {"waited_s": time.monotonic() - t0, "load": value}


def _per_round_minimum(runs: list[list[tuple[float, float, float]]]) -> tuple[float, ...]:
    """Sum over rounds of each round's minimum over the repeats: (physics, agents, bus), s."""
    n = len(runs[0])
    assert all(len(r) == n for r in runs), "lockstep runs differ in their rounds"
    return tuple(sum(min(r[k][c] for r in runs) for k in range(n)) for c in range(3))


def lockstep_runs(repeats: int, out: Path) -> dict[str, object]:
    """The paper mission in the lockstep harness, ``repeats`` times without and with logs."""
    sc = load_scenario(SCENARIOS[5])
    result: dict[str, object] = {}
    for label, run_dir in (("no logs", None), ("with logs", out / "lockstep_run")):
        runs = []
        rounds = []
        for _ in range(repeats):
            c0 = time.process_time()
            r = run_lockstep(sc, run_dir, keep_rounds=True)
            cpu = time.process_time() - c0
            tm = r.timing
            assert tm is not None and tm.per_round is not None
            rounds.append(tm.per_round)
            runs.append(
                {
                    "wall_s": r.wall_s,
                    "cpu_s": cpu,
                    "sim_s": r.sim_s,
                    "arrival_spread_s": r.arrival_spread_s,
                    "physics_s": tm.physics_s,
                    "agents_s": tm.agents_s,
                    "bus_s": tm.bus_s,
                    "agent_ticks": tm.agent_ticks,
                    "tick_mean_us": tm.tick_mean_us,
                    "arrival_mission_s": {str(k): v for k, v in r.arrival_mission_s.items()},
                }
            )
        phys_min, agents_min, bus_min = _per_round_minimum(rounds)
        result[label] = {
            "runs": runs,
            "per_round_min": {
                "physics_s": phys_min,
                "agents_s": agents_min,
                "bus_s": bus_min,
                "tick_us": 1e6 * agents_min / runs[0]["agent_ticks"],  # type: ignore[operator]
            },
            **{
                f"{k}_median": statistics.median(x[k] for x in runs)
                for k in ("wall_s", "cpu_s", "physics_s", "agents_s", "bus_s", "tick_mean_us")
            },
            "wall_s_min": min(x["wall_s"] for x in runs),
            "tick_mean_us_min": min(x["tick_mean_us"] for x in runs),
        }
    sim_s = result["no logs"]["runs"][0]["sim_s"]  # type: ignore[index]
    result["simulator only"] = simulator_only(sc, sim_s, repeats)
    return result


def simulator_only(sc: object, sim_s: float, repeats: int) -> dict[str, object]:
    """The same vehicles as the lockstep harness builds, stepped without agents (hovering)."""
    walls = []
    for _ in range(repeats):
        h = LockstepHarness(sc)  # type: ignore[arg-type]
        vehicles = list(h.vehicles.values())
        steps = round(sim_s / h.dt)
        t0 = time.perf_counter()
        for _ in range(steps):
            for v in vehicles:
                v.step()
        walls.append(time.perf_counter() - t0)
    return {"sim_s": sim_s, "wall_s_runs": walls, "wall_s_median": statistics.median(walls)}


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (from /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks


@contextlib.contextmanager
def background_load(processes: int) -> Iterator[None]:
    """``processes`` CPU-bound busy loops (default policy) while the block runs; reaped."""
    burners = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(processes)
    ]
    try:
        yield
    finally:
        for b in burners:
            b.kill()
        for b in burners:
            b.wait(10.0)


def scheduling_label(rt_priority: int | None) -> str:
    """ "normal" (time-sharing) or "SCHED_FIFO N": how a fleet was scheduled, in results."""
    return "normal" if rt_priority is None else f"SCHED_FIFO {rt_priority}"


def fleet_run(
    n: int, cohost_agents: bool, fly_s: float, out: Path, rt_priority: int | None = None
) -> dict[str, object]:
    scenario = Path(SCENARIOS[n])
    plan = find_free_plan(n, start=4000, step=300)
    fifo = "" if rt_priority is None else "-fifo"
    run_dir = out / f"n{n}-{'cohost' if cohost_agents else 'process'}{fifo}"
    opts = FleetOptions(
        port_offset=plan.offset,
        cohost_sims=True,
        cohost=cohost_agents,
        healthy_timeout_s=60.0,
        ready_timeout_s=60.0,
        rt_priority=rt_priority,
    )
    L = FleetLauncher(scenario, run_dir, opts)
    cpu: dict[str, float] = {}
    t_window = 0.0
    try:
        L.up()
        agents = {name: p.pid for name, p in L.supervisor.processes.items() if "agent" in name}
        view = FleetView(L.session, L.clock.monotonic)
        marks: dict[str, tuple[float, dict[str, float]]] = {}

        loaded: dict[str, float] = {}

        def raw_during_flight() -> None:
            port = find_free_plan(1, start=9000, step=50).zenoh(0)
            raw = bench_raw_rtt(port, rt_priority)
            loaded.update(one_way_p50_ms=raw["p50_ms"] / 2, one_way_p99_ms=raw["p99_ms"] / 2)

        pinger = threading.Thread(target=raw_during_flight, daemon=True)

        def progress(msg: str) -> None:
            if msg == "fly":
                marks["start"] = (time.monotonic(), {k: _cpu_s(p) for k, p in agents.items()})
                pinger.start()

        run_mission(
            L.session, L.scenario, view, progress=progress, fly_for_s=fly_s, start_lead_s=1.0
        )
        t1, c1 = time.monotonic(), {k: _cpu_s(p) for k, p in agents.items()}
        pinger.join(60.0)
        t0, c0 = marks["start"]
        t_window = t1 - t0
        cpu = {k: (c1[k] - c0[k]) / t_window for k in agents}
        bring_up = L.bring_up_s
    finally:
        L.down()
    lat_p50, lat_p99, age_p50, age_p99, late_p99, missed = [], [], [], [], [], []
    tick_mean_us: list[float] = []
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
        # The host's tick duration is per period, for all the agents it hosts.
        per_host = n if cohost_agents else 1
        tick_mean_us.append(1e3 * loop.get("tick_mean_ms", float("nan")) / per_host)
    per_agent_cpu = sum(cpu.values()) / n
    return {
        "n": n,
        "agents": "cohosted" if cohost_agents else "process per agent",
        "scheduling": scheduling_label(rt_priority),
        "bring_up_s": bring_up,
        "flight_window_s": t_window,
        "latency_p50_ms": statistics.median(lat_p50),
        "latency_p99_ms": max(lat_p99),
        "age_at_use_p50_ms": statistics.median(age_p50),
        "age_at_use_p99_ms": max(age_p99),
        "loop_lateness_p99_ms": max(late_p99),
        # Co-hosted agents share one loop: its missed periods are in every agent's summary.
        "loop_missed_periods": max(missed) if cohost_agents else sum(missed),
        "tick_mean_us": statistics.median(tick_mean_us),
        "cpu_per_agent_core_share": per_agent_cpu,
        "cpu_agent_processes": cpu,
        "raw_during_flight": loaded,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--fly-s", type=float, default=8.0, help="mission seconds flown")
    parser.add_argument("--quick", action="store_true", help="n = 5 only")
    parser.add_argument(
        "--sizes", type=int, nargs="+", choices=sorted(SCENARIOS), help="fleet sizes to fly"
    )
    parser.add_argument("--lockstep-repeats", type=int, default=5)
    parser.add_argument("--skip-sitl", action="store_true", help="the lockstep part only")
    parser.add_argument("--out", default="out/bench")
    parser.add_argument(
        "--quiet-load",
        type=float,
        default=1.5,
        help="before each part, wait for the 1-minute load average to fall below this",
    )
    parser.add_argument("--quiet-timeout-s", type=float, default=300.0, help="bound of each wait")
    parser.add_argument(
        "--rt-priority",
        type=int,
        help="fly every fleet a second time with the agents under SCHED_FIFO at this priority",
    )
    parser.add_argument(
        "--background-load",
        type=int,
        default=0,
        metavar="K",
        help="K CPU-bound busy processes during each fleet's flight (default 0)",
    )
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    load = LoadSampler()
    host = machine_info()
    waits: dict[str, dict[str, float]] = {}

    def part(name: str) -> None:
        waits[name] = quiet_wait(args.quiet_load, args.quiet_timeout_s)
        load.part(name)

    part("lockstep")
    lockstep = lockstep_runs(args.lockstep_repeats, out)

    baseline: dict[str, float] = {}
    runs: list[dict[str, object]] = []
    if not args.skip_sitl:
        part("zenoh baseline")
        plan = find_free_plan(1, start=9000, step=50)
        raw = bench_raw_rtt(plan.zenoh(0))
        baseline = {
            "raw_one_way_p50_ms": raw["p50_ms"] / 2,
            "raw_one_way_p99_ms": raw["p99_ms"] / 2,
        }
        sizes = args.sizes or ([5] if args.quick else [5, 10, 20])
        variants = [None] if args.rt_priority is None else [None, args.rt_priority]
        for n, cohost, prio in ((n, c, p) for n in sizes for c in (False, True) for p in variants):
            agents = "cohosted" if cohost else "process per agent"
            name = f"sitl n={n} {agents} {scheduling_label(prio)}"
            part(name)
            try:
                with background_load(args.background_load):
                    runs.append(fleet_run(n, cohost, args.fly_s, out / "agent_runs", prio))
            except Exception as exc:  # a fleet that did not fly: recorded, the rest goes on
                err = f"{type(exc).__name__}: {exc}"
                runs.append(
                    {"n": n, "agents": agents, "scheduling": scheduling_label(prio), "error": err}
                )
                print(f"{name}: failed: {exc}", flush=True)
            runs[-1]["background_load"] = args.background_load
            _write(out, host, load.samples, waits, baseline, lockstep, runs)
    loads = load.summary()

    print(
        f"machine: {host['cpus']} cores, {host['cpu_model']}, Python {host['python']}, "
        f"{host['date']}"
    )
    for name, la in loads.items():
        w = waits.get(name)
        waited = f" (waited {w['waited_s']:.0f} s for it to reach {w['load']:.2f})" if w else ""
        print(f"  load average during {name}: {la['min']:.1f}–{la['max']:.1f}{waited}")
    sim_only = lockstep["simulator only"]
    for label in ("no logs", "with logs"):
        r = lockstep[label]
        print(
            f"lockstep paper mission ({label}): wall median {r['wall_s_median']:.2f} s "
            f"(min {r['wall_s_min']:.2f}), CPU {r['cpu_s_median']:.2f} s; physics "
            f"{r['physics_s_median']:.2f} s, agents {r['agents_s_median']:.2f} s, delivery "
            f"{r['bus_s_median']:.3f} s; {r['tick_mean_us_median']:.1f} µs per agent tick "
            f"(min {r['tick_mean_us_min']:.1f})"
        )
        m = r["per_round_min"]
        print(
            f"  per-round minimum over the repeats: physics {m['physics_s']:.2f} s, agents "
            f"{m['agents_s']:.2f} s ({m['tick_us']:.1f} µs per tick), delivery "
            f"{m['bus_s']:.3f} s"
        )
    print(f"  arrival instants: {lockstep['no logs']['runs'][0]['arrival_mission_s']}")
    print(
        f"simulator only (same vehicles, {sim_only['sim_s']:.1f} s simulated, no agents): "
        f"{sim_only['wall_s_median']:.2f} s; lockstep/simulator-only "
        f"{lockstep['no logs']['wall_s_median'] / sim_only['wall_s_median']:.2f}"
    )
    if baseline:
        print(
            f"raw Zenoh one way: p50 {baseline['raw_one_way_p50_ms']:.3f} ms, "
            f"p99 {baseline['raw_one_way_p99_ms']:.3f} ms"
        )
        print(
            f"{'n':>3} {'agents':<18} {'scheduling':<13} {'lat p50':>8} {'lat p99':>8} "
            f"{'p99/raw':>8} "
            f"{'use p99':>8} {'jitter p99':>10} {'missed':>6} {'CPU/agent':>9} {'tick':>7} "
            f"{'bring-up':>8}"
        )
    for r in runs:
        if "error" in r:
            print(f"{r['n']:>3} {r['agents']:<18} {r['scheduling']:<13} did not fly: {r['error']}")
            continue
        ratio = r["latency_p99_ms"] / baseline["raw_one_way_p99_ms"]
        loaded = r["raw_during_flight"]
        print(
            f"{r['n']:>3} {r['agents']:<18} {r['scheduling']:<13} "
            f"{r['latency_p50_ms']:8.3f} {r['latency_p99_ms']:8.3f} "
            f"{ratio:8.1f} {r['age_at_use_p99_ms']:8.2f} {r['loop_lateness_p99_ms']:10.2f} "
            f"{r['loop_missed_periods']:6d} {100 * r['cpu_per_agent_core_share']:8.1f}% "
            f"{r['tick_mean_us']:5.0f}µs {r['bring_up_s']:7.1f}s  raw during the flight: "
            f"p50 {loaded.get('one_way_p50_ms', math.nan):.3f} "
            f"p99 {loaded.get('one_way_p99_ms', math.nan):.3f} ms"
        )
    _write(out, host, loads, waits, baseline, lockstep, runs)


def _write(out: Path, host: object, loads: object, waits: object, *parts: object) -> None:
    """``out/agent.json`` (rewritten after every fleet run: a later failure loses nothing)."""
    baseline, lockstep, runs = parts
    doc = {
        "machine": host,
        "load_average": loads,
        "quiet_waits": waits,
        "baseline": baseline,
        "lockstep": lockstep,
        "runs": runs,
    }
    (out / "agent.json").write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
