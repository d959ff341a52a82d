"""sim_vehicles: CPU of a real-time vehicle process, 20 co-hosted vehicles, hover error, costs.

Run: ``.venv/bin/python -m bench.bench_sim_vehicles``. Writes ``out/bench/sim_vehicles.json``.

1. **One vehicle** (``tcpf-sim-vehicle``, physics 400 Hz, PX4 SITL stream rates on both links)
   hovering in real time: CPU of the child process over a steady-state window, from
   ``/proc/<pid>/stat`` (user + system time; ``getrusage`` of the reaped child, which also
   counts interpreter start-up, is reported beside it).
2. **20 co-hosted vehicles** in one process, all taken off and hovering, once with the
   batched rigid-body stepper and once with the scalar one: real-time factor, missed
   physics deadlines and their causes (late wake-up, preemption, the process's own CPU
   overrun), step-time p50/p99 (all 20 vehicles), CPU — from the process's own loop
   statistics (``--only-cohosted``: the scalar PX4-rates run alone, ``--repeat`` times).
3. **Hover hold error** without wind after a real takeoff (and, for information, in a
   5 m/s wind with 1 m/s Dryden turbulence), in simulation.
4. **Costs** measured in this process (CPU time of the thread, best of 7): one RK4 step
   (scalar) against the batched stepper per vehicle at N = 1, 5, 20 (ratio against the scalar
   baseline), a full SimVehicle step and the same step of the pre-optimisation implementation
   kept by the tests (``tests/sim_vehicles/sim_reference``), and the telemetry cost per
   MAVLink message.

Every vehicle the benchmark starts is stopped and reaped; sockets bind 127.0.0.1 only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import socket
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sim_vehicles.dynamics import BatchedDynamics, model_constants, step_flat
from sim_vehicles.mavlink_endpoint import MavlinkEndpoint
from sim_vehicles.px4 import FlightMode
from sim_vehicles.vehicle import SimVehicle
from tcpf_core.ports import PortPlan, find_free_plan
from tcpf_core.vehicle_model import QuadrotorParams, TurbulenceParams, WindParams

OUT = Path("out/bench/sim_vehicles.json")
PREFIX = "tcpf-sim-vehicle"


# ------------------------------------------------------------------------ processes


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _Fleet:
    """A tcpf-sim-vehicle child plus raw sockets bound to its default remotes (drained)."""

    def __init__(self, plan: PortPlan, count: int, extra: list[str]) -> None:
        self.plan = plan
        self.count = count
        # One sink per distinct remote port (the GCS port is shared by every vehicle).
        by_port: dict[int, socket.socket] = {}

        def sink(port: int) -> socket.socket:
            if port not in by_port:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.bind(("127.0.0.1", port))
                s.setblocking(False)
                by_port[port] = s
            return by_port[port]

        self.api = [sink(plan.vehicle(i).offboard_remote) for i in range(count)]
        sink(plan.vehicle(0).gcs_remote)
        self.sinks = list(by_port.values())
        cmd = [
            sys.executable,
            "-m",
            "sim_vehicles.cli",
            "--instance",
            "0",
            "--count",
            str(count),
            "--port-offset",
            str(plan.offset),
            *extra,
        ]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        ready = 0
        deadline = time.monotonic() + 60
        while ready < count:
            line = self.proc.stdout.readline()
            if not line or time.monotonic() > deadline:
                self.close()
                raise RuntimeError(f"{cmd} did not become ready")
            ready += line.startswith(f"{PREFIX} ready ")
        self.enc = mavlink.MAVLink(None, 245, 190)

    def drain(self) -> int:
        n = 0
        for s in self.sinks:
            try:
                while True:
                    s.recv(65535)
                    n += 1
            except BlockingIOError:
                pass
        return n

    def command(self, i: int, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        msg = mavlink.MAVLink_command_long_message(i + 1, 1, cmd, 0, *p)
        buf = msg.pack(self.enc)
        self.enc.seq = (self.enc.seq + 1) % 256
        self.api[i].sendto(buf, ("127.0.0.1", self.plan.vehicle(i).offboard_listen))

    def take_off_all(self) -> None:
        for i in range(self.count):
            self.command(i, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            self.command(i, mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7)

    def idle(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.drain()
            time.sleep(0.005)

    def close(self) -> dict[str, object]:
        stats: dict[str, object] = {}
        if self.proc.poll() is None:
            self.proc.terminate()
        out, _ = self.proc.communicate(timeout=60)
        for line in out.splitlines():
            if line.startswith(f"{PREFIX} loop "):
                stats = json.loads(line.split(" ", 2)[2])
        for s in self.sinks:
            s.close()
        return stats


def bench_one_vehicle(window_s: float, quiet: tuple[float | None, float]) -> dict[str, object]:
    load0 = wait_for_quiet(*quiet)
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t_start = time.monotonic()
    fleet = _Fleet(find_free_plan(1, start=20000), 1, [])
    try:
        fleet.take_off_all()
        fleet.idle(10.0)  # spool-up, ramp, climb to MIS_TAKEOFF_ALT, settle
        c0, t0 = _cpu_s(fleet.proc.pid), time.monotonic()
        datagrams = 0
        end = t0 + window_s
        while time.monotonic() < end:
            datagrams += fleet.drain()
            time.sleep(0.01)
        c1, t1 = _cpu_s(fleet.proc.pid), time.monotonic()
    finally:
        loop = fleet.close()
    total_wall = time.monotonic() - t_start
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    total_cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    return {
        "rusage_cpu_s_including_startup": total_cpu,
        "rusage_cpu_fraction_including_startup": total_cpu / total_wall,
        "window_s": t1 - t0,
        "cpu_fraction_of_core": (c1 - c0) / (t1 - t0),
        "datagrams_per_s": datagrams / (t1 - t0),
        "process_wall_s": total_wall,
        "load_avg_1m_before": load0,
        "load_avg_1m": os.getloadavg()[0],
        "loop": loop,
    }


def bench_cohosted(
    n: int, stepper: str, gcs: str, window_s: float, quiet: tuple[float | None, float]
) -> dict[str, object]:
    load0 = wait_for_quiet(*quiet)
    fleet = _Fleet(find_free_plan(n, start=24000), n, ["--stepper", stepper, "--gcs-rates", gcs])
    try:
        fleet.take_off_all()
        fleet.idle(10.0)
        c0, t0 = _cpu_s(fleet.proc.pid), time.monotonic()
        fleet.idle(window_s)
        c1, t1 = _cpu_s(fleet.proc.pid), time.monotonic()
    finally:
        loop = fleet.close()
    return {
        "stepper": stepper,
        "gcs_rates": gcs,
        "vehicles": n,
        "cpu_fraction_of_core": (c1 - c0) / (t1 - t0),
        "load_avg_1m_before": load0,
        "load_avg_1m": os.getloadavg()[0],
        "loop": loop,
    }


def wait_for_quiet(max_load: float | None, timeout_s: float) -> float:
    """Wait (bounded) until the 1-minute load average is below ``max_load``; the load."""
    deadline = time.monotonic() + timeout_s
    while max_load is not None and os.getloadavg()[0] >= max_load:
        if time.monotonic() > deadline:
            break
        time.sleep(5.0)
    return os.getloadavg()[0]


# ------------------------------------------------------------------------ in-process


def bench_hover(seconds: float) -> dict[str, object]:
    def hold_error(wind: WindParams | None) -> dict[str, float]:
        v = SimVehicle(1, wind=wind)
        v.arm()
        v.takeoff()
        while v.telemetry().flight_mode is not FlightMode.AUTO_LOITER:
            v.step()
        target = (0.0, 0.0, -v.get_param("MIS_TAKEOFF_ALT"))
        v.run_for(10.0)
        errs = []
        for _ in range(round(seconds / v.dt_s)):
            v.step()
            errs.append(math.dist(v.state.position_ned_m, target))
        a = np.array(errs)
        return {"max_m": float(a.max()), "rms_m": float(np.sqrt(np.mean(a * a)))}

    windy = WindParams(
        steady_enu_m_s=(5.0, 0.0, 0.0),
        turbulence=TurbulenceParams(intensity_m_s=1.0, length_scale_m=50.0),
        seed=1,
    )
    return {"seconds": seconds, "no_wind": hold_error(None), "wind_5ms_turb_1ms": hold_error(windy)}


def _best_us(fn, number: int, repeat: int = 7) -> float:
    """Best of ``repeat`` mean CPU times (this thread's) of ``fn``, µs: on a shared machine
    the wall clock also counts the time other processes hold the core."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.thread_time()
        for _ in range(number):
            fn()
        best = min(best, (time.thread_time() - t0) / number)
    return best * 1e6


def _reference_vehicle_class() -> type | None:
    """The pre-optimisation ``SimVehicle`` kept by the tests (``tests/sim_vehicles/
    sim_reference``), the baseline of the vehicle step; ``None`` outside a checkout."""
    here = Path(__file__).resolve().parents[1] / "tests" / "sim_vehicles"
    if not (here / "sim_reference").is_dir():
        return None
    sys.path.insert(0, str(here))
    try:
        from sim_reference.vehicle import SimVehicle as Reference
    finally:
        sys.path.remove(str(here))
    return Reference


def bench_costs() -> dict[str, object]:
    p = QuadrotorParams()
    c = model_constants(p)
    v = SimVehicle(1)
    v.reset_hovering((0.0, 0.0, -10.0))
    x = v.flat_state
    cmd = (800.0, 790.0, 795.0, 805.0)
    scalar = _best_us(lambda: step_flat(x, cmd, (1.0, 0.0, 0.0), 0.0025, c), 2000)
    batched = {}
    for n in (1, 5, 20):
        b = BatchedDynamics(p)
        xs = np.tile(np.array(x), (n, 1))
        us = np.tile(np.array(cmd), (n, 1))
        ws = np.zeros((n, 3))
        batched[n] = _best_us(lambda b=b, xs=xs, us=us, ws=ws: b.step(xs, us, ws, 0.0025), 300) / n
    vehicle_step = _best_us(v.step, 2000)
    ref_cls = _reference_vehicle_class()
    ref_step = None
    if ref_cls is not None:
        r = ref_cls(1)
        r.reset_hovering((0.0, 0.0, -10.0))
        ref_step = _best_us(r.step, 2000)
        vehicle_step = min(vehicle_step, _best_us(v.step, 2000))  # interleaved: same load
    plan = find_free_plan(1, start=28000)
    ep = MavlinkEndpoint(v, plan.vehicle(0), unix_clock=time.time)
    try:
        m0 = ep.counters.messages_out
        spent = 0.0
        steps = 8000
        clock = time.perf_counter
        for _ in range(steps):
            v.step()
            t0 = clock()
            ep.send_due()
            spent += clock() - t0
        msgs = ep.counters.messages_out - m0
    finally:
        ep.close()
    per_msg = spent / msgs * 1e6
    return {
        "rk4_scalar_us": scalar,
        "rk4_batched_us_per_vehicle": batched,
        "batched_over_scalar": {n: batched[n] / scalar for n in batched},
        "sim_vehicle_step_us": vehicle_step,
        "reference_sim_vehicle_step_us": ref_step,
        "sim_vehicle_step_over_rk4": vehicle_step / scalar,
        "reference_step_over_rk4": None if ref_step is None else ref_step / scalar,
        "sim_vehicle_step_over_reference": None if ref_step is None else vehicle_step / ref_step,
        "load_avg_1m": os.getloadavg()[0],
        "telemetry_us_per_message": per_msg,
        "telemetry_messages_per_s": msgs / (steps * v.dt_s),
    }


# ------------------------------------------------------------------------ report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--window", type=float, default=30.0, help="measurement window, s")
    ap.add_argument("--count", type=int, default=20, help="co-hosted vehicles")
    ap.add_argument(
        "--only-one-vehicle", action="store_true", help="measure the one-vehicle CPU only"
    )
    ap.add_argument(
        "--only-cohosted",
        action="store_true",
        help="the co-hosted runs only (scalar stepper, PX4 SITL GCS rates), --repeat times",
    )
    ap.add_argument("--repeat", type=int, default=3, help="one-vehicle windows (median kept)")
    ap.add_argument(
        "--quiet-load",
        type=float,
        default=None,
        help="before each process measurement, wait until the 1-min load average is below this",
    )
    ap.add_argument("--quiet-timeout", type=float, default=600.0, help="bound of that wait, s")
    args = ap.parse_args()
    quiet = (args.quiet_load, args.quiet_timeout)
    if args.only_cohosted:
        runs = []
        for _ in range(args.repeat):
            c = bench_cohosted(args.count, "scalar", "sitl", args.window, quiet)
            runs.append(c)
            lp = c["loop"]
            print(
                f"{args.count} co-hosted (scalar, sitl): rtf {lp['real_time_factor']:.4f}, "
                f"late {lp['missed_deadlines']} / {lp['steps'] // lp['steps_per_tick']} "
                f"(wake-up {lp['late_wakeups']}, preemption {lp['late_after_preemption']}, "
                f"overrun {lp['late_after_overrun']}), CPU overruns {lp['cpu_overruns']}, "
                f"preempted {lp['preempted_ticks']}, step p50/p99 "
                f"{1e3 * lp['step_time_p50_s']:.2f}/{1e3 * lp['step_time_p99_s']:.2f} ms, "
                f"lateness p99/max {1e3 * lp['start_lateness_p99_s']:.1f}/"
                f"{1e3 * lp['start_lateness_max_s']:.1f} ms, CPU "
                f"{100 * c['cpu_fraction_of_core']:.1f} %, load {c['load_avg_1m_before']:.2f}/"
                f"{c['load_avg_1m']:.2f}, invol. switches {lp['involuntary_switches']}"
            )
        path = OUT.with_name("sim_vehicles_cohosted.json")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(runs, indent=2), encoding="utf-8")
        print(f"wrote {path}")
        return
    if args.only_one_vehicle:
        for _ in range(3):
            one = bench_one_vehicle(args.window, quiet)
            print(
                f"one vehicle hovering: {100 * one['cpu_fraction_of_core']:.2f} % of a core, "
                f"missed {one['loop']['missed_deadlines']} ticks, load {os.getloadavg()[0]:.2f}"
            )
        return
    res: dict[str, object] = {
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "load_avg_1m_at_start": os.getloadavg()[0],
        },
    }
    res["costs"] = bench_costs()
    res["hover"] = bench_hover(60.0)
    runs = [bench_one_vehicle(args.window, quiet) for _ in range(args.repeat)]
    cpus = sorted(r["cpu_fraction_of_core"] for r in runs)
    res["one_vehicle"] = runs[[r["cpu_fraction_of_core"] for r in runs].index(cpus[len(cpus) // 2])]
    res["one_vehicle_runs"] = runs
    res["cohosted"] = [
        bench_cohosted(args.count, stepper, gcs, args.window, quiet)
        for stepper, gcs in (("scalar", "normal"), ("batched", "normal"), ("scalar", "sitl"))
    ]
    res["machine"]["load_avg_1m_at_end"] = os.getloadavg()[0]  # type: ignore[index]
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(res, indent=2), encoding="utf-8")

    k = res["costs"]
    one = res["one_vehicle"]
    calm = res["hover"]["no_wind"]
    windy = res["hover"]["wind_5ms_turb_1ms"]
    print(f"sim_vehicles benchmark ({res['date']}, {os.cpu_count()} CPUs)")
    print(f"{'quantity':66s} {'value':>16s}")
    rows = [
        ("RK4 step, scalar floats (baseline)", f"{k['rk4_scalar_us']:.1f} µs"),
        *[
            (
                f"RK4 step, batched numpy, N={n} (per vehicle; × baseline)",
                f"{u:.1f} µs ×{k['batched_over_scalar'][n]:.2f}",
            )
            for n, u in k["rk4_batched_us_per_vehicle"].items()
        ],
        (
            "SimVehicle.step hovering (autopilot + RK4 + battery; × RK4)",
            f"{k['sim_vehicle_step_us']:.1f} µs ×{k['sim_vehicle_step_over_rk4']:.2f}",
        ),
        (
            "  the same, pre-optimisation reference (× RK4)",
            "n/a"
            if k["reference_sim_vehicle_step_us"] is None
            else f"{k['reference_sim_vehicle_step_us']:.1f} µs ×{k['reference_step_over_rk4']:.2f}",
        ),
        ("telemetry cost per MAVLink message", f"{k['telemetry_us_per_message']:.1f} µs"),
        ("telemetry messages per vehicle (both links)", f"{k['telemetry_messages_per_s']:.0f} /s"),
        (
            "hover error, no wind: max / RMS",
            f"{calm['max_m'] * 1000:.1f} / {calm['rms_m'] * 1000:.1f} mm",
        ),
        (
            "hover error, 5 m/s wind + 1 m/s turbulence: max / RMS",
            f"{windy['max_m']:.2f} / {windy['rms_m']:.2f} m",
        ),
        (
            "one vehicle, real time, hovering: CPU of a core (median; min–max)",
            f"{100 * cpus[len(cpus) // 2]:.2f} %; {100 * cpus[0]:.2f}–{100 * cpus[-1]:.2f}",
        ),
        (
            "one vehicle: CPU of each run (load before)",
            ", ".join(
                f"{100 * r['cpu_fraction_of_core']:.2f} % ({r['load_avg_1m_before']:.2f})"
                for r in res["one_vehicle_runs"]
            ),
        ),
        (
            "one vehicle: missed deadlines / ticks",
            f"{one['loop']['missed_deadlines']} / "
            f"{one['loop']['steps'] // one['loop']['steps_per_tick']}",
        ),
    ]
    for c in res["cohosted"]:
        lp = c["loop"]
        tag = f"{c['vehicles']} co-hosted ({c['stepper']}, GCS {c['gcs_rates']})"
        rows += [
            (
                f"{tag}: real-time factor",
                f"{lp['real_time_factor']:.4f}",
            ),
            (
                f"{tag}: missed deadlines / ticks",
                f"{lp['missed_deadlines']} / {lp['steps'] // lp['steps_per_tick']}",
            ),
            (
                f"{tag}: step p50 / p99 (all vehicles)",
                f"{lp['step_time_p50_s'] * 1e3:.2f} / {lp['step_time_p99_s'] * 1e3:.2f} ms",
            ),
            (
                f"{tag}: CPU of a core",
                f"{100 * c['cpu_fraction_of_core']:.1f} %",
            ),
            (
                f"{tag}: late after: wake-up / preemption / overrun (own)",
                f"{lp.get('late_wakeups')} / {lp.get('late_after_preemption')} / "
                f"{lp.get('late_after_overrun')}",
            ),
            (
                f"{tag}: ticks over a period: wall / CPU; preempted ticks",
                f"{lp.get('overruns')} / {lp.get('cpu_overruns')}; {lp.get('preempted_ticks')}",
            ),
            (
                f"{tag}: start lateness p99 / max; longest catch-up",
                f"{1e3 * lp.get('start_lateness_p99_s', 0):.1f} / "
                f"{1e3 * lp.get('start_lateness_max_s', 0):.1f} ms; "
                f"{lp.get('catch_up_ticks_max')} ticks",
            ),
            (
                f"{tag}: involuntary switches; GC runs, longest",
                f"{lp.get('involuntary_switches')}; {lp.get('gc_collections')}, "
                f"{1e3 * lp.get('gc_pause_max_s', 0):.2f} ms",
            ),
            (
                f"{tag}: load before / after",
                f"{c['load_avg_1m_before']:.2f} / {c['load_avg_1m']:.2f}",
            ),
        ]
    for name, value in rows:
        print(f"{name:66s} {value:>16s}")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
