"""``tcpf-agent``: run the coordination agent of one vehicle (or several, co-hosted).

    tcpf-agent --scenario S --vehicle I [--mavlink URL] [--zenoh-config F] ...
    tcpf-agent --scenario S --vehicle 1 --vehicle 2 ... (co-hosted: one process, one session)

The agent connects to its autopilot over MAVLink (default: the PX4 SITL offboard port of
instance I − 1, ``udpin://127.0.0.1:14540+offset+i``) and to the fleet over Zenoh (default: a
client of the embedded loopback router that ``tcpf-fleet`` hosts on ``PortPlan.zenoh(0)``; or a
user's JSON5 file with routers, TLS or credentials). It prints one ``ready`` line per vehicle on
stdout, runs until SIGINT/SIGTERM, then writes its logs and exits 0.
"""

from __future__ import annotations

import argparse
import gc
import json
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from tcpf_core.cli_help import CliParser, add_version
from tcpf_core.clock import SystemClock
from tcpf_core.config import ConfigError
from tcpf_core.ports import PortInUseError, PortPlan
from tcpf_core.realtime import add_rt_priority_argument, apply_rt_priority
from tcpf_core.scenario import load_scenario
from tcpf_core.transport.fleetclock.participant import ClockStall, TickClock, TickParticipant
from tcpf_core.transport.fleetclock.protocol import ParticipantId, participant_name
from tcpf_gcs.agent.link import VehicleLink
from tcpf_gcs.agent.runtime import AgentHost, coord_receive_patterns

__all__ = ["main"]


def build_parser() -> argparse.ArgumentParser:
    p = CliParser(prog="tcpf-agent", description=__doc__)
    add_version(p, "tcpf-agent")
    p.add_argument("--scenario", required=True, help="scenario TOML file")
    p.add_argument(
        "--vehicle",
        type=int,
        action="append",
        required=True,
        metavar="ID",
        help="vehicle id to fly (repeat to co-host several agents in this process)",
    )
    p.add_argument(
        "--mavlink",
        action="append",
        metavar="URL",
        help="MAVLink URL of the vehicle (udpin://HOST:PORT or udpout://HOST:PORT); one per "
        "--vehicle, in order; default the PX4 SITL offboard port of each vehicle",
    )
    p.add_argument("--port-offset", type=int, default=0, help="PortPlan offset (default 0)")
    p.add_argument("--signing-key-file", help="MAVLink 2 signing key (64 hex digits)")
    z = p.add_mutually_exclusive_group()
    z.add_argument("--zenoh-config", help="Zenoh JSON5 configuration file (routers, TLS, auth)")
    z.add_argument(
        "--zenoh-router",
        action="store_true",
        help="host the fleet's loopback Zenoh router in this process (default: be its client)",
    )
    p.add_argument("--zenoh-user", help="Zenoh user name (user/password authentication)")
    p.add_argument("--zenoh-password-file", help="file holding the Zenoh password")
    p.add_argument("--log-dir", help="write flight logs to LOG_DIR/<vehicle id>/")
    p.add_argument("--duration-s", type=float, help="stop after this long (tests)")
    p.add_argument(
        "--no-mavlink-relay",
        action="store_true",
        help="never relay the vehicle's MAVLink to `tcpf-gcs bridge` (default: relay on demand)",
    )
    p.add_argument(
        "--clock",
        choices=("wall", "sim"),
        default="wall",
        help="wall: tick in real time (a real deployment); sim: tick only on the fleet "
        "clock's phases (tcpf-fleet up --clock sim)",
    )
    p.add_argument(
        "--stall-timeout-s",
        type=float,
        default=10.0,
        metavar="S",
        help="--clock sim: bound on waiting for what the ledger says was sent (default 10)",
    )
    add_rt_priority_argument(p, "the agent loop and its Zenoh threads")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``tcpf-agent``; returns the exit status."""
    args = build_parser().parse_args(argv)
    # Imported here: pymavlink and zenoh are only loaded by the process that uses them.
    from tcpf_core.transport.zenoh_transport import FleetSession, TransportError, ZenohSettings
    from tcpf_gcs.agent.mavlink_link import (
        MavlinkLink,
        MavlinkSettings,
        load_signing_key,
        offboard_url,
    )
    from tcpf_gcs.agent.mavlink_relay import MavlinkRelay, relay_receive_patterns

    try:
        scenario = load_scenario(args.scenario)
        for vid in args.vehicle:
            scenario.vehicle(vid)
            scenario.trajectory(vid)
    except (ConfigError, KeyError) as exc:
        print(f"tcpf-agent: error: {exc}", file=sys.stderr)
        return 2
    plan = PortPlan(offset=args.port_offset)
    urls = args.mavlink or []
    if urls and len(urls) != len(args.vehicle):
        print("tcpf-agent: error: give one --mavlink per --vehicle", file=sys.stderr)
        return 2
    key = None
    try:
        if args.signing_key_file:
            key = load_signing_key(args.signing_key_file)
        if args.zenoh_config:
            zs = ZenohSettings.from_file(args.zenoh_config)
        elif args.zenoh_router:
            zs = ZenohSettings.loopback_router(plan.zenoh(0))
        else:
            zs = ZenohSettings.loopback_client(plan.zenoh(0))
        if args.zenoh_user:
            if not args.zenoh_password_file:
                raise ValueError("--zenoh-user needs --zenoh-password-file")
            zs = zs.with_password_file(args.zenoh_user, args.zenoh_password_file)
    except (ValueError, OSError, ConfigError) as exc:
        print(f"tcpf-agent: error: {exc}", file=sys.stderr)
        return 2

    # Before the Zenoh session: its runtime threads, created with it, inherit the policy.
    if (status := apply_rt_priority(args.rt_priority, "tcpf-agent")) is not None:
        return status
    clock: SystemClock | TickClock = SystemClock() if args.clock == "wall" else TickClock()
    log_dir = Path(args.log_dir) if args.log_dir else None
    links: dict[int, VehicleLink] = {}
    session = None
    participant = None
    try:
        session = FleetSession(
            scenario.mission.fleet,
            zs,
            clock=clock.monotonic,
            receive=coord_receive_patterns(scenario, args.vehicle)
            + (() if args.no_mavlink_relay else relay_receive_patterns(args.vehicle)),
        )
        for k, vid in enumerate(args.vehicle):
            url = urls[k] if urls else offboard_url(plan.vehicle(vid - 1))
            tlog = log_dir / str(vid) / "mavlink.tlog" if log_dir else None
            if tlog is not None:
                tlog.parent.mkdir(parents=True, exist_ok=True)
            links[vid] = MavlinkLink(
                url,
                vid,
                clock=clock,
                settings=MavlinkSettings(signing_key=key, tlog_path=tlog),
            )
            if not args.no_mavlink_relay:  # on demand: idle unless a bridge is running
                links[vid] = MavlinkRelay(session, links[vid], clock=clock.monotonic).wrap()
        if isinstance(clock, TickClock):
            # Join and take the fleet time of the first phase before the agents are built:
            # they start their own clocks (log time, link time) from it.
            participant = _join_clock(session, args, clock)
        host = AgentHost(scenario, links, session, clock=clock, log_dir=log_dir)
    except (TransportError, PortInUseError, OSError, ValueError, ClockStall) as exc:
        for link in links.values():
            link.close()
        if session is not None:
            session.close()
        print(f"tcpf-agent: error: {exc}", file=sys.stderr)
        return 1

    def _stop(_signum: int, _frame: object) -> None:
        host.stop()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    for vid, link in links.items():
        print(
            f"tcpf-agent: vehicle {vid} ready (mavlink {getattr(link, 'url', '?')}, "
            f"zenoh {zs.describe()})",
            flush=True,
        )
    # Everything built so far (scenario, trajectories, zenoh, numpy) lives for the whole run:
    # out of the collector's reach, full collections stay short instead of pausing the loop.
    gc.freeze()
    status = 0
    try:
        if participant is None:
            host.run(args.duration_s)
        else:
            host.run_ticks(participant, host.stopping)
    except ClockStall as exc:
        print(f"tcpf-agent: error: {exc}", file=sys.stderr, flush=True)
        status = 1
    finally:
        host.close()
        if participant is not None:
            participant.leave()
        session.close()
    if participant is not None:
        doc = {**participant.stats.as_dict(), **host.clock_work}
        print(f"tcpf-agent: clock {json.dumps(doc)}", flush=True)
    loop = host.stats.summary()
    print(
        f"tcpf-agent: stopped after {loop['ticks']} ticks; lateness p99 "
        f"{loop['lateness_p99_ms']:.2f} ms, missed periods {loop['missed_periods']}",
        flush=True,
    )
    return status


def _join_clock(session: object, args: argparse.Namespace, clock: TickClock) -> TickParticipant:
    """Join the fleet clock as the agent(s) of ``args.vehicle``; wait (bounded) for the first
    phase, which sets ``clock``."""
    participant = TickParticipant(
        session,
        ParticipantId("agent", participant_name("agent", args.vehicle)),
        clock=clock,
        stall_timeout_s=args.stall_timeout_s,
    )
    participant.join()
    if not participant.wait_first_phase(timeout_s=120.0):
        raise ClockStall(f"{participant.who.describe()}: no phase of the fleet clock in 120 s")
    return participant


if __name__ == "__main__":
    sys.exit(main())
