"""Zenoh transport benchmarks: round trip, codec cost, subscriber CPU.

Run ``.venv/bin/python -m bench.bench_zenoh``; prints a table and writes the raw results to
``out/bench/zenoh.json``.

1. **Round trip** between two processes on loopback (the embedded default: the echoing process
   hosts the router, the pinging process is its client), 48-byte payload:

   * ``raw``: plain Zenoh put/subscribe, blocking ``recv()`` on both sides: the baseline later
     latency benchmarks compare against;
   * ``raw_callback``: plain Zenoh with a callback on both sides (Zenoh's callback thread,
     then a wake-up of the waiting thread): the threading FleetSession has;
   * ``fleet``: the same exchange as :class:`~tcpf_core.transport.wire.Coord` messages through
     :class:`~tcpf_core.transport.zenoh_transport.FleetSession` (encode, publish, validate,
     dispatch to a
     handler on Zenoh's thread), reported as a ratio to ``raw``.

2. **Codec**: encode (header and body construction included) and decode of one Coord, µs.

3. **Subscriber CPU** at 5 peers × 100 Hz (500 samples/s), over a fixed window, of a process
   that receives with one wildcard subscriber, with one subscriber per key, or with a
   FleetSession (wildcard subscriber + decode + validation + handler).
"""

from __future__ import annotations

import datetime as dt
import json
import multiprocessing as mp
import os
import platform
import resource
import statistics
import threading
import time
import timeit
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import zenoh

from tcpf_core.ports import find_free_plan
from tcpf_core.realtime import restore, set_thread_fifo
from tcpf_core.transport.wire import Coord, Header, decode, encode, fleet_tag
from tcpf_core.transport.zenoh_transport import FleetSession, Received, ZenohSettings

FLEET = "bench"
PAYLOAD = bytes(48)
ROUND_TRIPS = 3000
WARMUP = 300
PEERS = 5
RATE_HZ = 100.0
WINDOW_S = 6.0
OUT = Path("out/bench/zenoh.json")


# --------------------------------------------------------------------------------------------
# Round trip


def _raw_echo(port: int, rt_priority: int | None, conn: Connection) -> None:
    if rt_priority is not None:  # before the session: Zenoh's threads inherit it
        set_thread_fifo(rt_priority)
    session = zenoh.open(ZenohSettings.loopback_router(port).zenoh_config())
    sub = session.declare_subscriber("bench/ping")
    pub = session.declare_publisher("bench/pong", express=True)
    conn.send("ready")
    for sample in sub:
        if sample.payload.to_bytes() == b"stop":
            break
        pub.put(sample.payload)
    session.close()


def _raw_callback_echo(port: int, conn: Connection) -> None:
    session = zenoh.open(ZenohSettings.loopback_router(port).zenoh_config())
    pub = session.declare_publisher("bench/pong", express=True)
    stop = threading.Event()

    def echo(sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        if payload == b"stop":
            stop.set()
        else:
            pub.put(payload)

    sub = session.declare_subscriber("bench/ping", echo)
    conn.send("ready")
    stop.wait(600.0)
    sub.undeclare()
    session.close()


def _fleet_echo(port: int, conn: Connection) -> None:
    settings = ZenohSettings.loopback_router(port)
    with FleetSession(FLEET, settings, receive=("1/coord",)) as session:
        stop = threading.Event()

        def echo(rx: Received[Coord]) -> None:
            if rx.body.gamma < 0.0:
                stop.set()
                return
            session.publish_coord(2, rx.body.gamma, rx.body.gamma_dot, 0.0)

        session.on(Coord, echo)
        conn.send("ready")
        stop.wait(600.0)


def _percentiles(samples_s: list[float]) -> dict[str, float]:
    ms = sorted(x * 1e3 for x in samples_s)
    return {
        "n": len(ms),
        "p50_ms": statistics.median(ms),
        "p90_ms": ms[int(0.90 * (len(ms) - 1))],
        "p99_ms": ms[int(0.99 * (len(ms) - 1))],
        "mean_ms": statistics.fmean(ms),
    }


def _start(target: Any, *args: Any) -> tuple[mp.Process, Connection]:
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=target, args=(*args, child), daemon=True)
    proc.start()
    child.close()
    if not parent.poll(30.0):
        proc.kill()
        raise RuntimeError(f"{target.__name__} did not start")
    parent.recv()
    return proc, parent


def _reap(proc: mp.Process) -> None:
    proc.join(5.0)
    if proc.is_alive():
        proc.kill()
        proc.join(5.0)


def bench_raw_rtt(port: int, rt_priority: int | None = None) -> dict[str, float]:
    """Plain Zenoh ping-pong: the baseline.

    With ``rt_priority`` the echoing process and the pinging thread run under ``SCHED_FIFO``
    (the pinging process's Zenoh threads are as they are: for a baseline of real-time agents,
    ping from a process whose Zenoh runtime is real-time too, e.g. a launcher's).
    """
    proc, _ = _start(_raw_echo, port, rt_priority)
    before = None if rt_priority is None else set_thread_fifo(rt_priority)
    try:
        session = zenoh.open(ZenohSettings.loopback_client(port).zenoh_config())
        sub = session.declare_subscriber("bench/pong")
        pub = session.declare_publisher("bench/ping", express=True)
        rtts = []
        for i in range(WARMUP + ROUND_TRIPS):
            t0 = time.perf_counter()
            pub.put(PAYLOAD)
            sub.recv()
            if i >= WARMUP:
                rtts.append(time.perf_counter() - t0)
        pub.put(b"stop")
        session.close()
    finally:
        if before is not None:
            restore([before])
        _reap(proc)
    return _percentiles(rtts)


def bench_raw_callback_rtt(port: int) -> dict[str, float]:
    """Plain Zenoh ping-pong with callbacks on both sides (the threading FleetSession uses)."""
    proc, _ = _start(_raw_callback_echo, port)
    try:
        session = zenoh.open(ZenohSettings.loopback_client(port).zenoh_config())
        got = threading.Event()
        sub = session.declare_subscriber("bench/pong", lambda _s: got.set())
        pub = session.declare_publisher("bench/ping", express=True)
        rtts = []
        for i in range(WARMUP + ROUND_TRIPS):
            got.clear()
            t0 = time.perf_counter()
            pub.put(PAYLOAD)
            if not got.wait(5.0):
                raise RuntimeError(f"round trip {i} lost")
            if i >= WARMUP:
                rtts.append(time.perf_counter() - t0)
        pub.put(b"stop")
        sub.undeclare()
        session.close()
    finally:
        _reap(proc)
    return _percentiles(rtts)


def bench_fleet_rtt(port: int) -> dict[str, float]:
    """Coord ping-pong through FleetSession on both sides."""
    proc, _ = _start(_fleet_echo, port)
    try:
        with FleetSession(FLEET, ZenohSettings.loopback_client(port), receive=("2/coord",)) as s:
            got = threading.Event()
            s.on(Coord, lambda rx: got.set())
            rtts = []
            for i in range(WARMUP + ROUND_TRIPS):
                got.clear()
                t0 = time.perf_counter()
                s.publish_coord(1, float(i), 1.0, 0.0)
                if not got.wait(5.0):
                    raise RuntimeError(f"round trip {i} lost")
                if i >= WARMUP:
                    rtts.append(time.perf_counter() - t0)
            s.publish_coord(1, -1.0, 1.0, 0.0)
    finally:
        _reap(proc)
    return _percentiles(rtts)


# --------------------------------------------------------------------------------------------
# Codec


def bench_codec() -> dict[str, float]:
    """µs per Coord: header + body construction + encode; decode; both without building."""
    tag = fleet_tag(FLEET)
    header = Header(tag, 3, time.time_ns(), 12345, 1.5)
    body = Coord(1.25, 0.98)
    payload = encode(header, body)
    n = 50_000

    def per_call(fn: Any) -> float:
        return min(timeit.repeat(fn, number=n, repeat=5)) / n * 1e6

    return {
        "encode_us": per_call(lambda: encode(Header(tag, 3, 7, 12345, 1.5), Coord(1.25, 0.98))),
        "encode_prebuilt_us": per_call(lambda: encode(header, body)),
        "decode_us": per_call(lambda: decode(payload)),
        "payload_bytes": len(payload),
    }


# --------------------------------------------------------------------------------------------
# Subscriber CPU at PEERS × RATE_HZ


def _router(port: int, conn: Connection) -> None:
    session = zenoh.open(ZenohSettings.loopback_router(port).zenoh_config())
    conn.send("ready")
    conn.recv()
    session.close()


def _publisher(port: int, duration_s: float, conn: Connection) -> None:
    with FleetSession(FLEET, ZenohSettings.loopback_client(port), receive=()) as session:
        conn.send("ready")
        conn.recv()  # go
        period = 1.0 / RATE_HZ
        start = time.monotonic()
        k = 0
        while True:
            deadline = start + k * period
            now = time.monotonic()
            if now - start > duration_s:
                break
            if deadline > now:
                time.sleep(deadline - now)
            for v in range(1, PEERS + 1):
                session.publish_coord(v, k * period, 1.0, k * period)
            k += 1
        conn.send(k * PEERS)


def _subscriber(port: int, variant: str, window_s: float, conn: Connection) -> None:
    count = [0]
    lock = threading.Lock()

    def on_sample(_sample: Any) -> None:
        with lock:
            count[0] += 1

    if variant == "fleet":
        session = FleetSession(FLEET, ZenohSettings.loopback_client(port))
        session.on(Coord, on_sample)
        close = session.close
    else:
        raw = zenoh.open(ZenohSettings.loopback_client(port).zenoh_config())
        keys = (
            [f"tcpf/{FLEET}/**"]
            if variant == "wildcard"
            else [f"tcpf/{FLEET}/{v}/coord" for v in range(1, PEERS + 1)]
        )
        subs = [raw.declare_subscriber(k, on_sample) for k in keys]
        close = raw.close
    conn.send("ready")
    conn.recv()  # the publisher is running: measure a window in its steady state
    time.sleep(0.5)
    r0, c0, t0 = resource.getrusage(resource.RUSAGE_SELF), count[0], time.monotonic()
    time.sleep(window_s)
    r1, c1, t1 = resource.getrusage(resource.RUSAGE_SELF), count[0], time.monotonic()
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    conn.send({"cpu_s": cpu, "wall_s": t1 - t0, "samples": c1 - c0})
    conn.recv()
    if variant != "fleet":
        del subs
    close()


def bench_subscriber_cpu(port: int) -> dict[str, dict[str, float]]:
    """CPU of the receiving process for each subscription variant."""
    out: dict[str, dict[str, float]] = {}
    router, router_conn = _start(_router, port)
    try:
        for variant in ("wildcard", "per_key", "fleet"):
            sub, sub_conn = _start(_subscriber, port, variant, WINDOW_S)
            pub, pub_conn = _start(_publisher, port, WINDOW_S + 1.5)
            try:
                pub_conn.send("go")
                sub_conn.send("measure")
                if not sub_conn.poll(WINDOW_S + 30.0):
                    raise RuntimeError(f"{variant} subscriber did not report")
                m = sub_conn.recv()
                sub_conn.send("stop")
                pub_conn.poll(30.0)
                pub_conn.recv()
            finally:
                _reap(pub)
                _reap(sub)
            rate = m["samples"] / m["wall_s"]
            out[variant] = {
                "samples_per_s": rate,
                "cpu_percent_of_core": 100.0 * m["cpu_s"] / m["wall_s"],
                "cpu_us_per_sample": 1e6 * m["cpu_s"] / max(m["samples"], 1),
            }
    finally:
        router_conn.send("stop")
        _reap(router)
    base = out["wildcard"]["cpu_percent_of_core"]
    for variant in out:
        out[variant]["cpu_ratio_to_wildcard"] = out[variant]["cpu_percent_of_core"] / base
    return out


# --------------------------------------------------------------------------------------------


def main() -> None:
    """Run every benchmark, print the table, write the JSON."""
    plan = find_free_plan(0, n_zenoh=4, start=1000 + 300 * (os.getpid() % 100))
    results: dict[str, Any] = {
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "zenoh": getattr(zenoh, "__version__", "1.10"),
            "load_average": os.getloadavg(),
            "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        },
        "config": {
            "round_trips": ROUND_TRIPS,
            "payload_bytes": len(PAYLOAD),
            "peers": PEERS,
            "rate_hz": RATE_HZ,
            "window_s": WINDOW_S,
        },
    }
    results["rtt_raw"] = bench_raw_rtt(plan.zenoh(0))
    results["rtt_raw_callback"] = bench_raw_callback_rtt(plan.zenoh(1))
    results["rtt_fleet"] = bench_fleet_rtt(plan.zenoh(2))
    for name in ("rtt_raw", "rtt_raw_callback", "rtt_fleet"):
        for q in ("p50", "p99"):
            results[name][f"{q}_ratio_to_raw"] = (
                results[name][f"{q}_ms"] / results["rtt_raw"][f"{q}_ms"]
            )
    results["codec"] = bench_codec()
    results["subscriber_cpu"] = bench_subscriber_cpu(plan.zenoh(3))

    print(
        f"Zenoh transport benchmarks ({results['machine']['date']}, "
        f"{results['machine']['cpus']} CPUs, load {results['machine']['load_average'][0]:.2f})"
    )
    print()
    print(f"{'round trip, 48 B, 2 processes':<34} {'p50 ms':>8} {'p99 ms':>8} {'ratio p50':>10}")
    for name in ("rtt_raw", "rtt_raw_callback", "rtt_fleet"):
        r = results[name]
        print(f"{name:<34} {r['p50_ms']:8.3f} {r['p99_ms']:8.3f} {r['p50_ratio_to_raw']:10.2f}")
    print()
    c = results["codec"]
    print(
        f"Coord codec: encode {c['encode_us']:.2f} µs (prebuilt {c['encode_prebuilt_us']:.2f} "
        f"µs), decode {c['decode_us']:.2f} µs, {c['payload_bytes']} B"
    )
    print()
    print(
        f"{'subscriber, 5 peers x 100 Hz':<34} {'samples/s':>10} {'CPU %':>8} {'µs/sample':>10} "
        f"{'ratio':>7}"
    )
    for name, r in results["subscriber_cpu"].items():
        print(
            f"{name:<34} {r['samples_per_s']:10.0f} {r['cpu_percent_of_core']:8.2f} "
            f"{r['cpu_us_per_sample']:10.1f} {r['cpu_ratio_to_wildcard']:7.2f}"
        )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(results, indent=2))
    print(f"\nwrote {OUT}")


if __name__ == "__main__":
    main()
