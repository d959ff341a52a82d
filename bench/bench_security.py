"""Security and multi-host: γ latency over a real IP network, partition recovery, signing cost.

Run ``.venv/bin/python -m bench.bench_security [--repeat N] [--no-multihost]``; writes
``out/bench/security.json`` and prints the tables of ``docs/benchmarks.md`` § Security and
multi-host.

Four flights of the paper mission per repeat (arm → takeoff → prepare → start → arrival, no
landing), one fleet at a time:

* **loopback, unsigned**: the launcher's default fleet (every process on 127.0.0.1);
* **loopback, signed**: the same with ``FleetOptions(signing_key_file=...)``;
* **namespaces**: ``fly_multihost(cut=False)`` of ``tests/integration/test_multihost.py`` (one
  network namespace per vehicle host, the router on the bridge: γ crosses veth pairs and a
  bridge twice);
* **namespaces, partition**: ``fly_multihost(cut=True)`` (vehicle 2's link down for 2.5 s from
  mission time 5 s).

Measured:

* γ latency, per link j → i: the receiving agent's p50/p99 of arrival − send by mission time
  (``summary.json``; both ends read the same kernel clock); the tables give the median over the
  9 links of the schedule of each;
* CPU of the agents and the simulators, % of a core over their lifetime (``/proc/<pid>/stat``),
  signed vs unsigned; and the cost of signing itself, per frame (pymavlink's pack of a
  SET_POSITION_TARGET_LOCAL_NED, signed and unsigned; a signature check, one SHA-256), times
  the frames each agent sent and received per second;
* the partition: from the cut, when vehicle 2's peers last used its γ (the stale timeout,
  0.5 s) and when it last used vehicle 1's; from the link's return, the first use again on
  every link of vehicle 2 (recovery); the stale steps counted; the p99 latency of those links
  (the samples Zenoh delivered once TCP retransmitted); the arrival spread.

Without root, or where namespaces cannot be created, the two namespace flights are skipped
(said so) and the rest is measured.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import platform
import secrets
import statistics
import sys
import time
import timeit
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"  # before pymavlink: MAVLink 2 and working signing

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tests" / "integration")]

from fleet_helpers import assert_all_down, launch  # noqa: E402
from netns import NamespacesUnavailable  # noqa: E402
from pymavlink.dialects.v20 import common as mav2  # noqa: E402
from test_multihost import (  # noqa: E402  (the flight lives with its test)
    CUT_AT_S,
    CUT_FOR_S,
    PARTITIONED,
    PEERS_OF_PARTITIONED,
    SCENARIO,
    MultihostFlight,
    fly_multihost,
    neighbours,
    process_cpu_s,
)

from tcpf_gcs.gcs.fleet_view import FleetView  # noqa: E402
from tcpf_gcs.gcs.mission import MissionError, run_mission  # noqa: E402

_NAN = float("nan")


# ------------------------------------------------------------------------------ flights


def fly_loopback(run_dir: Path, *, signed: bool) -> MultihostFlight:
    """The paper mission on the launcher's loopback fleet; recorded like a multi-host flight
    (run directory, mission start, children's CPU)."""
    options: dict[str, Any] = {}
    if signed:
        key_file = run_dir.parent / f"{run_dir.name}.key"
        key_file.parent.mkdir(parents=True, exist_ok=True)
        key_file.write_text(secrets.token_hex(32) + "\n")
        options["signing_key_file"] = key_file
    L = launch(SCENARIO, run_dir, **options)
    f = MultihostFlight(run_dir, cut=False)
    try:
        L.up()
        view = FleetView(L.session, L.clock.monotonic, run_dir / "gcs" / "events.csv")
        out = run_mission(
            L.session, L.scenario, view, start_lead_s=1.5, land=False, hold_after_s=0.0
        )
        f.t0_ns = out.t0_utc_ns
        f.cpu_s = {n: process_cpu_s(p.pid) for n, p in L.supervisor.processes.items()}
        view.close()
    finally:
        L.down()
        assert_all_down(L)
    return f


# ------------------------------------------------------------------------------ measures


def _latency(f: MultihostFlight) -> dict[str, float]:
    p50, p99 = [], []
    for vid in range(1, 6):
        for j, c in f.summary(vid)["links"].items():
            if f.cut and PARTITIONED in (int(j), vid):
                continue  # the partitioned links are measured apart
            p50.append(c["latency_p50_ms"])
            p99.append(c["latency_p99_ms"])
    return {
        "links": len(p50),
        "latency_p50_ms": statistics.median(p50),
        "latency_p99_ms": statistics.median(p99),
        "latency_p99_max_ms": max(p99),
    }


def _cpu(f: MultihostFlight, kind: str) -> float:
    """Mean CPU of the children of a kind (``agent``, ``simulator``), % of one core."""
    shares = [100 * cpu / age for name, (cpu, age) in f.cpu_s.items() if name.endswith(kind)]
    return statistics.fmean(shares) if shares else _NAN


def _spread(f: MultihostFlight) -> float:
    ts = [f.summary(v)["arrival_mission_s"] for v in range(1, 6)]
    return max(ts) - min(ts) if all(t is not None for t in ts) else _NAN


def _frames_per_s(f: MultihostFlight) -> tuple[float, float]:
    """Mean (received, sent) MAVLink frames per second of an agent."""
    rx, tx = [], []
    for vid in range(1, 6):
        m = f.summary(vid)["mavlink"]
        cpu_age = f.cpu_s.get(f"vehicle {vid} agent")
        if cpu_age is None:
            continue
        rx.append(m["rx_frames"] / cpu_age[1])
        tx.append(m["tx_frames"] / cpu_age[1])
    return (statistics.fmean(rx), statistics.fmean(tx)) if rx else (_NAN, _NAN)


def _first_use(rows: list[dict[str, str]], sender: int, after_s: float) -> float:
    for r in rows:
        t = float(r["t_mission_s"])
        if t > after_s and sender in neighbours(r):
            return t
    return _NAN


def _last_use(rows: list[dict[str, str]], sender: int, before_s: float) -> float:
    last = _NAN
    for r in rows:
        t = float(r["t_mission_s"])
        if t > before_s:
            break
        if sender in neighbours(r):
            last = t
    return last


def _lag_gap_ms(f: MultihostFlight, lo_s: float, hi_s: float) -> float:
    """Largest |(γ₂ − t) − (γ₁ − t)| over rows of the same mission time in (lo, hi], ms."""

    def lag(r: dict[str, str]) -> float:
        return float(r["gamma"]) - float(r["t_mission_s"])

    lag1 = {round(float(r["t_mission_s"]), 2): lag(r) for r in f.rows(1)}
    gaps = [
        abs(lag(r) - lag1[k])
        for r in f.rows_between(PARTITIONED, lo_s, hi_s)
        if (k := round(float(r["t_mission_s"]), 2)) in lag1 and not math.isnan(lag(r))
    ]
    return 1000 * max(gaps) if gaps else _NAN


def measure_partition(f: MultihostFlight) -> dict[str, Any]:
    cut, restore = f.at("cut"), f.at("restore")
    # Links touching vehicle 2: (receiver, sender).
    links = [(PARTITIONED, 1)] + [(peer, PARTITIONED) for peer in PEERS_OF_PARTITIONED]
    drop, back, stale, p99 = {}, {}, {}, {}
    for rx, tx in links:
        rows = f.rows(rx)
        name = f"{tx}→{rx}"
        drop[name] = _last_use(rows, tx, restore) - cut
        back[name] = _first_use(rows, tx, restore) - restore
        c = f.summary(rx)["links"][str(tx)]
        stale[name], p99[name] = c["stale"], c["latency_p99_ms"]
    return {
        "cut_mission_s": cut,
        "restore_mission_s": restore,
        "last_use_after_cut_s": drop,
        "first_use_after_restore_s": back,
        "recovery_s": max(back.values()),
        "stale_steps": stale,
        "partitioned_links_latency_p99_ms": p99,
        "lag_gap_during_cut_ms": _lag_gap_ms(f, cut, restore + 2.0),
        "arrival_spread_s": _spread(f),
    }


def measure(f: MultihostFlight) -> dict[str, Any]:
    rx, tx = _frames_per_s(f)
    doc: dict[str, Any] = {
        **_latency(f),
        "agent_cpu_pct": _cpu(f, "agent"),
        "simulator_cpu_pct": _cpu(f, "simulator"),
        "agent_rx_frames_per_s": rx,
        "agent_tx_frames_per_s": tx,
        "arrival_spread_s": _spread(f),
    }
    if f.cut:
        doc["partition"] = measure_partition(f)
    else:
        doc["lag_gap_same_window_ms"] = _lag_gap_ms(f, CUT_AT_S, CUT_AT_S + CUT_FOR_S + 2.0)
    return doc


def signing_cost_us() -> dict[str, float]:
    """µs per frame: pymavlink pack of a setpoint unsigned and signed; one signature check."""
    key = secrets.token_bytes(32)
    plain = mav2.MAVLink(None, 1, 191)
    signed = mav2.MAVLink(None, 1, 191)
    signed.signing.secret_key = key
    signed.signing.sign_outgoing = True
    signed.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    msg = mav2.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 0, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0
    )
    frame = msg.pack(signed)
    n = 20_000

    def best(stmt: Any) -> float:
        return 1e6 * min(timeit.repeat(stmt, number=n, repeat=5)) / n

    return {
        "pack_unsigned_us": best(lambda: msg.pack(plain)),
        "pack_signed_us": best(lambda: msg.pack(signed)),
        "check_signature_us": best(lambda: hashlib.sha256(key + frame[:-6]).digest()[:6]),
    }


# ------------------------------------------------------------------------------ output


def _med(runs: list[dict[str, Any]], *keys: str) -> float:
    values = []
    for r in runs:
        v: Any = r
        for k in keys:
            v = v.get(k, _NAN) if isinstance(v, dict) else _NAN
        if isinstance(v, int | float) and v == v:
            values.append(float(v))
    return statistics.median(values) if values else _NAN


def _rng(values: list[float], fmt: str, scale: float = 1.0) -> str:
    """``median (min–max)`` of ``values`` (just the value if one), scaled and formatted."""
    xs = sorted(scale * v for v in values if v == v)
    if not xs:
        return "—"
    med = format(statistics.median(xs), fmt)
    return med if xs[0] == xs[-1] else f"{med} ({format(xs[0], fmt)}–{format(xs[-1], fmt)})"


def _col(runs: list[dict[str, Any]], key: str, fmt: str, scale: float = 1.0) -> str:
    return _rng([r[key] for r in runs if key in r], fmt, scale)


def print_tables(doc: dict[str, Any]) -> None:
    flights = doc["flights"]
    for failure in doc.get("failed", []):
        print(f"failed flight (left out): {failure}")
    names = [
        ("loopback", "loopback, unsigned (launcher default)"),
        ("loopback_signed", "loopback, MAVLink 2 signing"),
        ("namespaces", "network namespaces, router on the bridge"),
        ("namespaces_cut", "namespaces, vehicle 2 cut 2.5 s (its links left out)"),
    ]
    print("| flight | links | γ latency p50 | p99 (median of links) | p99 worst link |", end="")
    print(" agent CPU | simulator CPU | arrival spread |")
    print("|---|---|---|---|---|---|---|---|")
    for key, label in names:
        runs = flights.get(key) or []
        if not runs:
            print(f"| {label} | skipped: {doc.get('skipped', '')} |||||||")
            continue
        print(
            f"| {label} | {runs[0]['links']} | {_col(runs, 'latency_p50_ms', '.2f')} ms | "
            f"{_col(runs, 'latency_p99_ms', '.1f')} ms | "
            f"{_col(runs, 'latency_p99_max_ms', '.1f')} ms | "
            f"{_col(runs, 'agent_cpu_pct', '.1f')} % | "
            f"{_col(runs, 'simulator_cpu_pct', '.1f')} % | "
            f"{_col(runs, 'arrival_spread_s', '.1f', 1000)} ms |"
        )
    print()
    s = doc["signing_cost"]
    lo = flights.get("loopback_signed") or flights.get("loopback") or []
    rx, tx = _med(lo, "agent_rx_frames_per_s"), _med(lo, "agent_tx_frames_per_s")
    extra_us = rx * s["check_signature_us"] + tx * (s["pack_signed_us"] - s["pack_unsigned_us"])
    print("| signing, per frame | µs |")
    print("|---|---|")
    print(f"| pymavlink pack, unsigned | {s['pack_unsigned_us']:.1f} |")
    print(f"| pymavlink pack, signed | {s['pack_signed_us']:.1f} |")
    print(f"| signature check (SHA-256 of key + frame) | {s['check_signature_us']:.2f} |")
    print(
        f"| an agent: {rx:.0f} frames/s in, {tx:.0f} out → signing's share of a core | "
        f"{extra_us / 1e4:.2f} % |"
    )
    print()
    cut = flights.get("namespaces_cut") or []
    if cut:
        parts = [r["partition"] for r in cut]
        print("| link of vehicle 2 (cut 2.5 s at t = 5 s) | last use after the cut | ", end="")
        print("first use after the return | stale steps | latency p99 |")
        print("|---|---|---|---|---|")
        for link in parts[0]["last_use_after_cut_s"]:
            lu = _rng([p["last_use_after_cut_s"][link] for p in parts], ".2f")
            fu = _rng([p["first_use_after_restore_s"][link] for p in parts], ".2f")
            st = _rng([p["stale_steps"][link] for p in parts], ".0f")
            p99 = _rng([p["partitioned_links_latency_p99_ms"][link] for p in parts], ".0f")
            print(f"| {link} | {lu} s | {fu} s | {st} | {p99} ms |")
        print()
        print("| partition | measured |")
        print("|---|---|")
        rec = _rng([p["recovery_s"] for p in parts], ".2f")
        print(f"| recovery (every link of vehicle 2 used again after the return) | {rec} s |")
        gap = _rng([p["lag_gap_during_cut_ms"] for p in parts], ".1f")
        ref = _col(flights.get("namespaces") or [], "lag_gap_same_window_ms", ".1f")
        print(
            f"| largest (γ₂ − t) − (γ₁ − t), cut to return + 2 s: partitioned / no cut | "
            f"{gap} ms / {ref} ms |"
        )
        spread = _rng([p["arrival_spread_s"] for p in parts], ".1f", 1000)
        ref = _col(flights.get("namespaces") or [], "arrival_spread_s", ".1f", 1000)
        print(f"| arrival spread: partitioned / no cut | {spread} ms / {ref} ms |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--out", default="out/bench")
    parser.add_argument("--no-multihost", action="store_true", help="loopback flights only")
    args = parser.parse_args()
    out = Path(args.out)
    doc: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "platform": platform.platform(),
            "load_before": os.getloadavg(),
        },
        "signing_cost": signing_cost_us(),
        "flights": {k: [] for k in ("loopback", "loopback_signed", "namespaces", "namespaces_cut")},
    }
    base = out / "security"
    doc["failed"] = []

    def flown(key: str, k: int, fly: Callable[[Path], MultihostFlight]) -> None:
        try:
            f = fly(base / f"{key}-{k}" / "run")
        except MissionError as exc:  # a loaded host: said, and the other flights go on
            doc["failed"].append(f"{key} {k}: {exc}")
            print(f"{key} {k}: FAILED: {exc}", flush=True)
            return
        doc["flights"][key].append(measure(f))
        print(f"{key} {k}: {json.dumps(doc['flights'][key][-1])}", flush=True)

    for k in range(args.repeat):
        flown("loopback", k, lambda d: fly_loopback(d, signed=False))
        flown("loopback_signed", k, lambda d: fly_loopback(d, signed=True))
        if args.no_multihost:
            doc["skipped"] = "--no-multihost"
            continue
        try:
            flown("namespaces", k, lambda d: fly_multihost(d, cut=False))
            flown("namespaces_cut", k, lambda d: fly_multihost(d, cut=True))
        except NamespacesUnavailable as exc:
            doc["skipped"] = str(exc)
            print(f"namespace flights skipped: {exc}", flush=True)
    doc["machine"]["load_after"] = os.getloadavg()
    out.mkdir(parents=True, exist_ok=True)
    (out / "security.json").write_text(json.dumps(doc, indent=2), encoding="utf-8")
    print(f"{doc['date']}, load {doc['machine']['load_before']} → {doc['machine']['load_after']}")
    print_tables(doc)


if __name__ == "__main__":
    main()
