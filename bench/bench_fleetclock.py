"""SITL on the fleet clock (``tcpf-fleet up --clock sim``), measured (issue 12, item 6).

Run ``.venv/bin/python -m bench.bench_fleetclock [--quick] [--load K]``; writes
``out/bench/fleetclock.json`` and prints the tables of ``docs/benchmarks.md`` § Fleet clock.

* **Real-time factor** of the whole mission (bring-up excluded: arm … arrival + 1 s), fleet
  seconds per wall second at ``--speed max``, for n = 5 (the paper), 10 and 20 (the circulant
  scale scenarios), simulators and agents co-hosted (the ``--clock sim`` default), n = 5 also one
  process per vehicle; with the arrival spread and the first arrival against the lockstep
  harness, flown in the same script (the baseline).
* **Mission wall time**, sim clock against wall clock, n = 5: the ``mission run`` sequence
  (``run_mission``) timed end to end on both clocks.
* **Quiet against loaded**: the n = 5 sim flight again beside ``--load`` busy loops (default 2,
  one per core): the arrival instants' largest difference from the quiet flight.
* **Clock overhead per participant**: the authority and dummy participants (separate
  processes, each acknowledging at once) for 1, 2 and 4 participants: wall ms per tick with no
  work at all; and, from the flights, each participant's mean wait per phase.

``--quick``: n = 5 only, no per-vehicle layout, no wall-clock flight.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import platform
import re
import sys
import time
from pathlib import Path
from typing import Any

from bench import mission_cases as mc
from bench.bench_agent import background_load
from tcpf_core.ports import find_free_plan
from tcpf_core.scenario import load_scenario
from tcpf_gcs.cli.gcs_common import fleet_clock
from tcpf_gcs.fleet.launcher import FleetLauncher, FleetOptions
from tcpf_gcs.gcs.fleet_view import FleetView
from tcpf_gcs.gcs.mission import run_mission
from tcpf_gcs.lockstep import run_lockstep

OUT = Path("out/bench")
SCENARIOS = {
    5: Path("scenarios/paper_5quad.toml"),
    10: Path("scenarios/scale_10.toml"),
    20: Path("scenarios/scale_20.toml"),
}


def _clock_line(run_dir: Path, name: str) -> dict[str, Any] | None:
    """The ``clock {json}`` line a process printed at exit (None: none)."""
    for log in (run_dir / "processes").glob(f"{name}*.log"):
        for line in reversed(log.read_text().splitlines()):
            m = re.search(r" clock (\{.*\})$", line)
            if m:
                return json.loads(m.group(1))
    return None


def fly(
    n: int, clock: str, run_dir: Path, *, processes: int | None = 1, after_s: float = 1.0
) -> dict[str, Any]:
    """One mission (arm … every arrival + ``after_s``), bring-up excluded from the timing."""
    plan = find_free_plan(20, start=6000, step=300)
    opts = FleetOptions(
        port_offset=plan.offset,
        clock=clock,
        processes=processes if clock == "sim" else None,
        healthy_timeout_s=120.0,
        ready_timeout_s=60.0,
    )
    launcher = FleetLauncher(SCENARIOS[n], run_dir, opts)
    try:
        t_up = time.perf_counter()
        launcher.up()
        bring_up = time.perf_counter() - t_up
        wclock = fleet_clock(launcher.session, participate=True)
        view = FleetView(launcher.session, wclock.monotonic)
        t0 = time.perf_counter()
        f0 = wclock.monotonic()
        out = run_mission(
            launcher.session,
            launcher.scenario,
            view,
            land=False,
            clock=wclock,
            start_lead_s=1.5,
        )
        mc.wait_for_mission_time(
            view, out.arrival_s, max(out.arrival_s.values()) + after_s, 30.0, wclock
        )
        wall = time.perf_counter() - t0
        fleet_s = wclock.monotonic() - f0
        view.close()
        if hasattr(wclock, "close"):
            wclock.close()
    finally:
        launcher.down()
    arr = out.arrival_s
    doc: dict[str, Any] = {
        "n": n,
        "clock": clock,
        "processes": processes if clock == "sim" else n,
        "bring_up_s": bring_up,
        "mission_wall_s": wall,
        "mission_fleet_s": fleet_s,
        "real_time_factor": fleet_s / wall,
        "first_arrival_s": min(arr.values()),
        "spread_s": max(arr.values()) - min(arr.values()),
        "arrivals_s": {str(k): v for k, v in sorted(arr.items())},
    }
    # the agents' own arrival instants (the GCS's are telemetry-interpolated)
    own = {}
    for vid in arr:
        summ = json.loads((run_dir / "vehicles" / str(vid) / "summary.json").read_text())
        own[str(vid)] = summ["arrival_mission_s"]
    doc["agent_arrivals_s"] = own
    if clock == "sim":
        doc["participants"] = {
            name: _clock_line(run_dir, name) for name in ("simulators", "agents", "vehicle_1")
        }
        doc["authority"] = _clock_line(run_dir, "zenoh_router")
    return doc


def lockstep(n: int) -> dict[str, Any]:
    r = run_lockstep(load_scenario(SCENARIOS[n]))
    arr = {str(k): v for k, v in r.arrival_mission_s.items()}
    return {
        "n": n,
        "first_arrival_s": min(arr.values()),
        "spread_s": r.arrival_spread_s,
        "arrivals_s": arr,
        "wall_s": r.wall_s,
    }


def _dummy(port: int, role: str, name: str) -> None:
    from tcpf_core.transport.fleetclock.participant import TickClock, TickParticipant
    from tcpf_core.transport.fleetclock.protocol import ParticipantId
    from tcpf_core.transport.zenoh_transport import FleetSession, ZenohSettings

    s = FleetSession("fcbench", ZenohSettings.loopback_client(port), receive=())
    p = TickParticipant(s, ParticipantId(role, name), clock=TickClock())
    p.join()
    while (ph := p.next_phase(timeout_s=60.0)) is not None:
        p.wait_delivered(ph, zenoh=lambda _k: True)
        p.deliver(ph)
        p.ack(ph)
    p.leave()
    s.close()


def protocol_overhead(participants: int, ticks: int = 1000) -> dict[str, Any]:
    """Wall ms per tick of the clock with ``participants`` dummies (half vehicles, half agents)."""
    from tcpf_core.transport.fleetclock.authority import ClockAuthority
    from tcpf_core.transport.fleetclock.protocol import ParticipantId
    from tcpf_core.transport.zenoh_transport import FleetSession, ZenohSettings

    port = find_free_plan(1, start=9700).zenoh(0)
    router = FleetSession("fcbench", ZenohSettings.loopback_router(port), receive=())
    roles = [("vehicle" if i % 2 == 0 else "agent", f"p{i}") for i in range(participants)]
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_dummy, args=(port, r, n)) for r, n in roles]
    for p in procs:
        p.start()
    auth = ClockAuthority(
        router, step_ns=10_000_000, expect=[ParticipantId(r, n) for r, n in roles]
    )
    try:
        auth.run(lambda: False, max_ticks=ticks)
    finally:
        for p in procs:
            p.join(20)
        router.close()
    st = auth.stats
    return {
        "participants": participants,
        "ticks": ticks,
        "wall_s": st.wall_s,
        "ms_per_tick": 1e3 * st.wall_s / ticks,
        "real_time_factor": st.real_time_factor,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_fleetclock", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--load", type=int, default=2, help="busy loops beside the loaded flight")
    args = ap.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    runs = OUT / "fleetclock_runs"
    sizes = (5,) if args.quick else (5, 10, 20)
    doc: dict[str, Any] = {
        "when": time.strftime("%Y-%m-%d %H:%M:%S"),
        "machine": {
            "cpus": mp.cpu_count(),
            "python": platform.python_version(),
            "processor": platform.processor() or platform.machine(),
        },
        "lockstep": {},
        "sim": {},
        "protocol": [],
    }
    for n in sizes:
        doc["lockstep"][str(n)] = lockstep(n)
        doc["sim"][str(n)] = fly(n, "sim", runs / f"sim{n}")
        print(f"n={n}: sim RTF {doc['sim'][str(n)]['real_time_factor']:.2f}", flush=True)
    if not args.quick:
        doc["sim_per_vehicle_5"] = fly(5, "sim", runs / "sim5pv", processes=None)
        doc["wall_5"] = fly(5, "wall", runs / "wall5")
    with background_load(args.load):
        doc["sim_loaded_5"] = fly(5, "sim", runs / "sim5loaded")
    doc["load"] = args.load
    for k in (1, 2, 4):
        doc["protocol"].append(protocol_overhead(k))
    (OUT / "fleetclock.json").write_text(json.dumps(doc, indent=2))
    report(doc)
    return 0


def report(doc: dict[str, Any]) -> None:
    print(f"\nFleet clock ({doc['when']}, {doc['machine']['cpus']} CPUs)")
    print(
        "| n | layout | RTF (max) | mission wall s | fleet s | first arrival − lockstep ms "
        "| spread ms (lockstep) |"
    )
    print("|---|---|---|---|---|---|---|")
    rows = [(doc["sim"][k], "co-hosted") for k in sorted(doc["sim"], key=int)]
    if "sim_per_vehicle_5" in doc:
        rows.append((doc["sim_per_vehicle_5"], "process per vehicle"))
    for r, layout in rows:
        ls = doc["lockstep"][str(r["n"])]
        print(
            f"| {r['n']} | {layout} | {r['real_time_factor']:.2f} | {r['mission_wall_s']:.1f} | "
            f"{r['mission_fleet_s']:.1f} | "
            f"{1e3 * (min(r['agent_arrivals_s'].values()) - ls['first_arrival_s']):+.2f} | "
            f"{1e3 * r['spread_s']:.2f} ({1e3 * ls['spread_s']:.2f}) |"
        )
    if "wall_5" in doc:
        w, s = doc["wall_5"], doc["sim"]["5"]
        print(
            f"\nmission wall time n=5: wall clock {w['mission_wall_s']:.1f} s, sim clock "
            f"{s['mission_wall_s']:.1f} s: ratio {s['mission_wall_s'] / w['mission_wall_s']:.2f}"
        )
    q, ld = doc["sim"]["5"], doc["sim_loaded_5"]
    diffs = [
        abs(q["agent_arrivals_s"][v] - ld["agent_arrivals_s"][v]) for v in q["agent_arrivals_s"]
    ]
    print(
        f"quiet vs {doc['load']} busy loops: largest arrival difference {max(diffs):.3e} s; "
        f"RTF {q['real_time_factor']:.2f} vs {ld['real_time_factor']:.2f}"
    )
    for p in doc["protocol"]:
        print(
            f"clock alone, {p['participants']} dummy participants: {p['ms_per_tick']:.2f} ms/tick "
            f"({p['real_time_factor']:.1f}x)"
        )
    for name, st in doc["sim"]["5"].get("participants", {}).items():
        if st:
            print(
                f"  n=5 {name}: waits {st['phase_wait_ms_mean']:.2f} ms/phase for the phase, "
                f"{st['delivery_wait_ms_mean']:.2f} for deliveries, acks "
                f"{st['ack_ms_mean']:.2f} ms"
            )
    if not math.isfinite(q["real_time_factor"]):
        sys.exit(1)


if __name__ == "__main__":
    raise SystemExit(main())
