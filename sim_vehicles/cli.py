"""``tcpf-sim-vehicle``: one simulated PX4-like quadrotor, or N co-hosted, over MAVLink 2/UDP.

    tcpf-sim-vehicle --instance 0                        # sysid 1, PX4 SITL ports 14580/18570
    tcpf-sim-vehicle --instance 0 --count 5 --scenario scenarios/paper_5quad.toml
    tcpf-sim-vehicle --instance 2 --port-offset 1000 --signing-key-file key.hex

When a vehicle is ready the process prints one line per vehicle on stdout::

    tcpf-sim-vehicle ready sysid=1 instance=0 offboard_listen=14580 offboard_remote=14540 \
gcs_listen=18570 gcs_remote=14550

SIGINT or SIGTERM stops it cleanly (sockets closed, exit status 0) after printing
``tcpf-sim-vehicle stats {json}`` per vehicle (the endpoint's drop counters) and
``tcpf-sim-vehicle loop {json}`` (real-time factor, missed deadlines, step times).
Exit status 2 means a configuration error (message on stderr).
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from sim_vehicles.mavlink_endpoint import (
    GCS_LINK_NORMAL_RATES_HZ,
    MavlinkEndpoint,
    SigningConfig,
    load_signing_key,
    parse_signing_key,
)
from sim_vehicles.runner import VehicleHost
from sim_vehicles.vehicle import SimVehicle
from tcpf_core.cli_help import CliParser, add_version
from tcpf_core.config import ConfigError
from tcpf_core.ports import PortPlan
from tcpf_core.realtime import add_rt_priority_argument, apply_rt_priority
from tcpf_core.scenario import Scenario, load_scenario

__all__ = ["build_parser", "main"]

PREFIX = "tcpf-sim-vehicle"

log = logging.getLogger("sim_vehicles")


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}: {value!r} is not a number") from None


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser."""
    p = CliParser(prog=PREFIX, description=__doc__)
    add_version(p, PREFIX)
    p.add_argument("--instance", type=int, required=True, help="PX4 SITL instance i (sysid i+1)")
    p.add_argument("--count", type=int, default=1, help="co-host instances i..i+N-1 (default 1)")
    p.add_argument(
        "--scenario", type=Path, help="scenario TOML (origin, spawn points, model, wind)"
    )
    p.add_argument("--port-offset", type=int, default=0, help="PortPlan offset (default 0: PX4's)")
    p.add_argument("--bind", default="127.0.0.1", help="address to listen on (default loopback)")
    p.add_argument(
        "--remote-host", default="127.0.0.1", help="host of the default remotes (default loopback)"
    )
    key = p.add_mutually_exclusive_group()
    key.add_argument("--signing-key-file", type=Path, help="file with a 64-hex-digit signing key")
    key.add_argument("--signing-key", help="MAVLink 2 signing key, 64 hex digits")
    p.add_argument("--speedup", type=float, default=1.0, help="simulation speed / real time")
    p.add_argument("--physics-hz", type=float, default=400.0, help="physics rate (default 400)")
    p.add_argument(
        "--param",
        type=_param,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="initial autopilot parameter (repeatable), e.g. COM_OBL_RC_ACT=4",
    )
    p.add_argument(
        "--gcs-rates",
        choices=("sitl", "normal"),
        default="sitl",
        help="GCS-link stream rates: PX4 SITL's 50 Hz set (default) or PX4's 'normal' mode",
    )
    p.add_argument(
        "--steps-per-tick",
        type=int,
        default=4,
        help="physics steps per I/O iteration (default 4: 100 Hz I/O at 400 Hz physics)",
    )
    p.add_argument(
        "--stepper",
        choices=("scalar", "batched"),
        default="scalar",
        help="rigid-body integration of co-hosted vehicles (default: scalar, faster here)",
    )
    p.add_argument(
        "--clock",
        choices=("wall", "sim"),
        default="wall",
        help="wall: keep (scaled) real time; sim: step only on the fleet clock's phases "
        "(tcpf-fleet up --clock sim), a participant of the fleet's Zenoh router",
    )
    p.add_argument(
        "--fleet",
        help="fleet name for --clock sim (default: the scenario's [mission] fleet)",
    )
    p.add_argument(
        "--stall-timeout-s",
        type=float,
        default=10.0,
        metavar="S",
        help="--clock sim: bound on waiting for the agents' datagrams of a phase (default 10)",
    )
    p.add_argument(
        "--log-level",
        default="WARNING",
        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
        help="what to log on stderr (default WARNING)",
    )
    add_rt_priority_argument(p, "the simulation loop")
    return p


def _fail(message: str) -> int:
    print(f"{PREFIX}: error: {message}", file=sys.stderr)
    return 2


def _build_vehicles(args: argparse.Namespace, scenario: Scenario | None) -> list[SimVehicle]:
    overrides = dict(args.param)
    out = []
    for instance in range(args.instance, args.instance + args.count):
        vid = instance + 1
        if scenario is not None:
            v = SimVehicle.from_scenario(
                scenario, vid, physics_hz=args.physics_hz, param_overrides=overrides
            )
        else:
            v = SimVehicle(vid, physics_hz=args.physics_hz, param_overrides=overrides)
        out.append(v)
    return out


def _join_clock(
    args: argparse.Namespace,
    fleet: str,
    plan: PortPlan,
    vehicles: list[SimVehicle],
    tick_clock: object,
) -> object:
    """A participant of the fleet clock for these vehicles (a Zenoh client of the fleet's
    loopback router), joined."""
    from tcpf_core.transport.fleetclock.participant import TickParticipant
    from tcpf_core.transport.fleetclock.protocol import ParticipantId, participant_name
    from tcpf_core.transport.zenoh_transport import FleetSession, ZenohSettings

    name = participant_name("vehicle", [v.vehicle_id for v in vehicles])
    session = FleetSession(
        fleet,
        ZenohSettings.loopback_client(plan.zenoh(0)),
        clock=tick_clock.monotonic,  # type: ignore[attr-defined]
        receive=(),
    )
    participant = TickParticipant(
        session,
        ParticipantId("vehicle", name),
        clock=tick_clock,  # type: ignore[arg-type]
        stall_timeout_s=args.stall_timeout_s,
    )
    participant.join()
    return participant


def main(argv: Sequence[str] | None = None) -> int:
    """Run the vehicles until SIGINT/SIGTERM; the process exit status."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=args.log_level, format=f"{PREFIX}[%(process)d] %(levelname)s %(name)s: %(message)s"
    )
    if args.count < 1:
        return _fail(f"--count must be >= 1, got {args.count}")
    if args.instance < 0 or args.instance + args.count - 1 > 254:
        return _fail("instances must lie in 0..254 (MAVLink system ids 1..255)")
    if not args.speedup > 0:
        return _fail(f"--speedup must be > 0, got {args.speedup}")
    if not args.physics_hz > 0:
        return _fail(f"--physics-hz must be > 0, got {args.physics_hz}")
    try:
        scenario = load_scenario(args.scenario) if args.scenario is not None else None
        signing = None
        if args.signing_key_file is not None:
            signing = SigningConfig(load_signing_key(args.signing_key_file))
        elif args.signing_key is not None:
            signing = SigningConfig(parse_signing_key(args.signing_key))
        vehicles = _build_vehicles(args, scenario)
    except (ConfigError, KeyError, ValueError, OSError) as exc:
        return _fail(str(exc).strip("'\""))
    if (status := apply_rt_priority(args.rt_priority, PREFIX)) is not None:
        return status

    plan = PortPlan(offset=args.port_offset)
    endpoints: list[MavlinkEndpoint] = []
    stop = {"requested": False}
    fleet = args.fleet or (scenario.mission.fleet if scenario is not None else None)
    if args.clock == "sim" and fleet is None:
        return _fail("--clock sim needs --fleet NAME or --scenario FILE (the fleet to join)")
    tick_clock = None
    unix_clock = time.time
    if args.clock == "sim":
        from tcpf_core.transport.fleetclock.participant import TickClock

        tick_clock = TickClock()
        unix_clock = lambda: tick_clock.wall_ns() * 1e-9  # noqa: E731

    def _on_signal(signum: int, _frame: object) -> None:
        stop["requested"] = True

    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            for v in vehicles:
                endpoints.append(
                    MavlinkEndpoint(
                        v,
                        plan.vehicle(v.instance),
                        bind_host=args.bind,
                        remote_host=args.remote_host,
                        signing=signing,
                        unix_clock=unix_clock,
                        gcs_rates_hz=GCS_LINK_NORMAL_RATES_HZ
                        if args.gcs_rates == "normal"
                        else None,
                    )
                )
        except OSError as exc:
            return _fail(str(exc))
        stepper = args.stepper == "batched"
        try:
            host = VehicleHost(
                vehicles,
                endpoints,
                clock=time.monotonic,
                speedup=args.speedup,
                batched=stepper,
                steps_per_tick=args.steps_per_tick,
            )
        except ValueError as exc:
            return _fail(str(exc))
        for ep in endpoints:
            vp = ep.ports
            print(
                f"{PREFIX} ready sysid={ep.sysid} instance={ep.vehicle.instance} "
                f"offboard_listen={vp.offboard_listen} offboard_remote={vp.offboard_remote} "
                f"gcs_listen={vp.gcs_listen} gcs_remote={vp.gcs_remote} "
                f"signing={'on' if signing else 'off'}",
                flush=True,
            )
        participant = None
        if tick_clock is not None:
            try:
                participant = _join_clock(args, fleet, plan, vehicles, tick_clock)
            except Exception as exc:  # TransportError: no router
                print(f"{PREFIX}: error: {exc}", file=sys.stderr)
                return 1
        # Everything built so far lives for the whole run: move it out of the collector's
        # reach, so that full collections stay short (they caused >10 ms pauses).
        gc.freeze()
        if participant is None:
            stats = host.run(lambda: stop["requested"])
        else:
            try:
                stats = host.run_ticks(participant, lambda: stop["requested"])
            except Exception as exc:  # ClockStall: the fleet's clock stops on it
                print(f"{PREFIX}: error: {exc}", file=sys.stderr, flush=True)
                return 1
            finally:
                participant.leave()
                participant.session.close()
            doc = {**participant.stats.as_dict(), "work_s": host.tick_histogram.total_s}
            print(f"{PREFIX} clock {json.dumps(doc)}", flush=True)
    finally:
        for ep in endpoints:
            ep.close()
        for s, h in previous.items():
            signal.signal(s, h)
    for ep in endpoints:
        counters = ep.counters.as_dict()
        log.info("vehicle %d counters: %s", ep.sysid, counters)
        print(f"{PREFIX} stats {json.dumps({'sysid': ep.sysid, 'counters': counters})}")
    print(f"{PREFIX} loop {json.dumps(stats.as_dict())}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
