"""``tcpf-gcs bridge --mavlink URL``: the whole fleet's MAVLink on one local UDP endpoint.

Every vehicle's MAVLink, relayed by its agent over Zenoh, is forwarded to one endpoint on the
ground station (``udpout:127.0.0.1:14550``: QGroundControl's default; ``udpin:HOST:PORT``: a
port that ground-station tools send to), and what the ground station sends is routed back to
the vehicle it is for by its target system. QGroundControl or MAVProxy then shows every
vehicle of the fleet, by its system id, without a radio to each. See
:mod:`tcpf_gcs.gcs.bridge` for the routing and :mod:`tcpf_gcs.agent.mavlink_relay` for the
agent side (it relays only while a bridge runs).

The bridge prints a ``ready`` line, its counters every ``--stats-every-s`` and at the end; it
runs until Ctrl-C, SIGTERM or ``--duration-s``. Exit status: 0 after a clean stop, 1 if the
fleet or the endpoint cannot be reached, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

from tcpf_core.ports import PortInUseError
from tcpf_gcs.cli import EXIT_BAD_INPUT, EXIT_FAIL, EXIT_OK
from tcpf_gcs.cli.gcs_common import (
    add_fleet_options,
    handle_errors,
    open_session,
    positive_seconds,
    resolve_target,
    wait_for_fleet,
)
from tcpf_gcs.gcs.bridge import BridgeCounters, GroundStationUrl, MavlinkBridge

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Install ``bridge``."""
    p = sub.add_parser(
        "bridge",
        help="forward every vehicle's MAVLink to one local endpoint (QGroundControl, MAVProxy)",
        description=__doc__.split("\n\n")[1],
    )
    p.add_argument(
        "--mavlink",
        required=True,
        metavar="URL",
        help="ground-station endpoint: udpout:HOST:PORT (e.g. udpout:127.0.0.1:14550) or "
        "udpin:HOST:PORT",
    )
    p.add_argument(
        "--system-id",
        type=int,
        default=250,
        metavar="ID",
        help="MAVLink system id of the bridge's own HEARTBEAT (default 250)",
    )
    p.add_argument("--duration-s", type=positive_seconds, metavar="S", help="stop after S s")
    p.add_argument(
        "--stats-every-s",
        type=positive_seconds,
        default=10.0,
        metavar="S",
        help="print the counters this often (default 10 s)",
    )
    add_fleet_options(p, timeout_s=None)
    p.set_defaults(handler=_run)


def _line(c: BridgeCounters) -> str:
    return (
        f"vehicles {list(c.vehicles_seen)}; down {c.down_messages} msgs {c.down_bytes} B "
        f"→ {c.down_sent} datagrams; up {c.up_datagrams} datagrams {c.up_frames} frames "
        f"→ {c.up_messages} msgs; dropped: {c.unparseable} unparseable, {c.unknown_target} "
        f"unknown target, {c.down_no_ground_station} no ground station yet"
    )


def _run(args: argparse.Namespace) -> int:
    try:
        url = GroundStationUrl.parse(args.mavlink)
    except ValueError as exc:
        print(f"tcpf-gcs: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not 1 <= args.system_id <= 255:
        print(f"tcpf-gcs: error: --system-id must be in 1..255, got {args.system_id}")
        return EXIT_BAD_INPUT
    try:
        target = resolve_target(args)
        session = open_session(target, receive=("*/mavlink/down",))
    except Exception as exc:
        return handle_errors(exc)
    stop = threading.Event()
    try:
        try:
            bridge = MavlinkBridge(session, url, vehicles=args.vehicle, system_id=args.system_id)
        except (PortInUseError, OSError) as exc:
            print(f"tcpf-gcs: error: MAVLink endpoint {url}: {exc}", file=sys.stderr)
            return EXIT_FAIL
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, lambda *_: stop.set())
        alive = wait_for_fleet(session, args.vehicle)
        host, port = bridge.local_address
        print(
            f"tcpf-gcs bridge: ready: fleet {target.fleet!r} ({len(alive)} vehicle(s) alive: "
            f"{sorted(alive)}) ↔ {url} (local {host}:{port})",
            flush=True,
        )
        t_end = None if args.duration_s is None else time.monotonic() + args.duration_s
        try:
            while not stop.is_set():
                chunk = args.stats_every_s
                if t_end is not None:
                    chunk = min(chunk, t_end - time.monotonic())
                    if chunk <= 0.0:
                        break
                bridge.run(chunk, stop)
                if not stop.is_set():
                    print(f"tcpf-gcs bridge: {_line(bridge.counters())}", flush=True)
        except KeyboardInterrupt:
            pass
        counters = bridge.counters()
        bridge.close()
    finally:
        session.close()
    if args.json:
        print(json.dumps(counters.as_dict(), indent=2))
    else:
        print(f"tcpf-gcs bridge: stopped: {_line(counters)}", flush=True)
    return EXIT_OK
