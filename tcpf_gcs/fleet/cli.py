"""``tcpf-fleet``: launch a SITL fleet (simulated vehicles + agents + Zenoh), or take it down.

    tcpf-fleet up SCENARIO [--cohost] [--external URL ...] [--port-offset K] [--run-dir D]
        [--signing-key-file KEY] [--zenoh-credentials-file F --zenoh-user U --zenoh-password-file P]
        [--rt-priority N]
    tcpf-fleet down FLEET_OR_SCENARIO
    tcpf-fleet router --listen tcp/ADDR:PORT [...] [--zenoh-config F] [--zenoh-credentials-file F]
        [--rt-priority N]

``up`` runs in the foreground: it prints the fleet's state, reports any child that exits (by
name, with its exit status; ``--restart`` starts it again) and tears everything down on Ctrl-C,
SIGTERM or ``tcpf-fleet down``. Exit status: 0 after a clean teardown, 1 if the fleet could not
come up, 2 bad input (including a port already in use).

``router`` hosts a standalone Zenoh router, the rendezvous point of agents and ground stations
on several hosts (PyPI's Zenoh has no ``zenohd``), until Ctrl-C or SIGTERM: it listens only
where it is told, with multicast scouting off. Exit status: 0 when stopped, 1 if Zenoh cannot
open it (an address not on this host, a port in use), 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from tcpf_core.cli_help import CliParser, add_version
from tcpf_core.config import ConfigError
from tcpf_core.ports import PortInUseError
from tcpf_core.realtime import RealtimeError, add_rt_priority_argument, set_thread_fifo
from tcpf_core.scenario import load_scenario
from tcpf_gcs.fleet.launcher import ROUTER, FleetError, FleetLauncher, FleetOptions

__all__ = ["main"]

STATE_DIR = Path("out/fleet")


def build_parser() -> argparse.ArgumentParser:
    p = CliParser(prog="tcpf-fleet", description=__doc__)
    add_version(p, "tcpf-fleet")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    up = sub.add_parser("up", help="launch the fleet of a scenario and supervise it")
    up.add_argument("scenario", help="scenario TOML file (with trajectories)")
    up.add_argument("--cohost", action="store_true", help="one simulator and one agent process")
    up.add_argument(
        "--cohost-sims",
        action="store_true",
        help="one simulator process, one agent process per vehicle",
    )
    up.add_argument(
        "--external",
        nargs="+",
        metavar="URL",
        help="attach agents to running vehicles (one MAVLink URL per vehicle)",
    )
    up.add_argument(
        "--port-offset",
        type=int,
        default=0,
        help="shift every port of the fleet by K (several fleets on one host; default 0)",
    )
    up.add_argument("--run-dir", help="default out/runs/<fleet>-sitl-<time>")
    up.add_argument("--restart", action="store_true", help="restart children that exit")
    up.add_argument(
        "--signing-key-file",
        type=Path,
        help="MAVLink 2 signing key (64 hex digits) shared by the simulators and agents",
    )
    up.add_argument(
        "--zenoh-credentials-file",
        type=Path,
        help="the router admits only the user:password lines of this file",
    )
    up.add_argument("--zenoh-user", help="the agents' Zenoh user (with --zenoh-password-file)")
    up.add_argument("--zenoh-password-file", type=Path, help="file holding that user's password")
    up.add_argument(
        "--state-dir",
        type=Path,
        default=STATE_DIR,
        help=f"where the running fleet is recorded for `down` (default {STATE_DIR})",
    )
    up.add_argument(
        "--clock",
        choices=("wall", "sim"),
        default="wall",
        help="wall: real time (default; what a real deployment uses); sim: simulators and "
        "agents advance only on the fleet clock's ticks, the same flight under any load",
    )
    up.add_argument(
        "--speed",
        type=_speed,
        default=None,
        help="--clock sim: fleet seconds per wall second at most, or 'max' (default: max)",
    )
    up.add_argument(
        "--processes",
        type=_processes,
        default=None,
        metavar="K",
        help="simulators and agents each in K processes (default: one per vehicle on the "
        "wall clock, one for all on --clock sim, the fastest on a small machine)",
    )
    add_rt_priority_argument(up, "the agents and the router (the simulators at N - 10, at least 1)")
    down = sub.add_parser("down", help="stop a fleet started with `tcpf-fleet up`")
    down.add_argument("fleet", help="fleet name, or the scenario file it was started from")
    down.add_argument(
        "--state-dir",
        type=Path,
        default=STATE_DIR,
        help=f"where `up` recorded the fleet (default {STATE_DIR})",
    )
    down.add_argument(
        "--timeout-s",
        type=float,
        default=15.0,
        help="bound on the launcher taking the fleet down (default 15 s)",
    )
    router = sub.add_parser("router", help="host a Zenoh router for fleets across hosts")
    router.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="LOCATOR",
        help="Zenoh locator to listen on, e.g. tcp/10.0.0.1:7447 (repeatable)",
    )
    router.add_argument(
        "--zenoh-config", type=Path, help="Zenoh JSON5 file (TLS, ...); its keys win"
    )
    router.add_argument(
        "--zenoh-credentials-file",
        type=Path,
        help="admit only the user:password lines of this file",
    )
    add_rt_priority_argument(router, "the router's threads")
    router.add_argument(
        "--clock-fleet",
        metavar="FLEET",
        help="also be the fleet clock's authority of this fleet (tcpf-fleet up --clock sim)",
    )
    router.add_argument(
        "--clock-step-ms", type=float, default=10.0, help="tick length, ms (one agent period)"
    )
    router.add_argument(
        "--clock-speed",
        type=_speed,
        default=None,
        help="fleet seconds per wall second at most, or 'max' (default: max)",
    )
    router.add_argument(
        "--clock-expect",
        action="append",
        default=[],
        metavar="ROLE/NAME",
        help="a participant to wait for before tick 0 (repeatable), e.g. vehicle/vehicle-1",
    )
    router.add_argument(
        "--clock-ack-timeout-s",
        type=float,
        default=10.0,
        help="bound on one participant's acknowledgement of a phase (default 10 s)",
    )
    router.add_argument(
        "--clock-join-timeout-s",
        type=float,
        default=60.0,
        help="bound on the expected participants joining (default 60 s)",
    )
    return p


def _processes(text: str) -> int:
    """argparse type of ``--processes``: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of processes, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1 process, got {value}")
    return value


def _speed(text: str) -> float | None:
    """argparse type of ``--speed``: a factor > 0, or ``max`` (None)."""
    if text.strip().lower() == "max":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a factor > 0 or 'max', got {text!r}") from None
    if not value > 0 or value != value or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a factor > 0 or 'max', got {text!r}")
    return value


def _state_path(state_dir: Path, fleet: str) -> Path:
    return state_dir / f"{fleet}.json"


def _up(args: argparse.Namespace) -> int:
    try:
        opts = FleetOptions(
            port_offset=args.port_offset,
            cohost=args.cohost,
            cohost_sims=args.cohost_sims,
            external=tuple(args.external or ()),
            signing_key_file=args.signing_key_file,
            zenoh_credentials_file=args.zenoh_credentials_file,
            zenoh_user=args.zenoh_user,
            zenoh_password_file=args.zenoh_password_file,
            restart=args.restart,
            rt_priority=args.rt_priority,
            clock=args.clock,
            speed=args.speed,
            processes=args.processes
            if args.processes is not None or args.clock == "wall" or args.cohost_sims
            else 1,
        )
        fleet = load_scenario(args.scenario).mission.fleet
        stamp = time.strftime("%Y%m%d-%H%M%S")
        run_dir = Path(args.run_dir) if args.run_dir else Path("out/runs") / f"{fleet}-sitl-{stamp}"
        launcher = FleetLauncher(Path(args.scenario), run_dir, opts)
    except (ConfigError, FleetError) as exc:
        print(f"tcpf-fleet: error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    state = _state_path(args.state_dir, launcher.fleet)
    try:
        launcher.up()
    except PortInUseError as exc:
        print(f"tcpf-fleet: error: {exc}", file=sys.stderr)
        return 2
    except FleetError as exc:
        print(f"tcpf-fleet: error: {exc}", file=sys.stderr)
        return 1
    args.state_dir.mkdir(parents=True, exist_ok=True)
    state.write_text(json.dumps({"pid": os.getpid(), "run_dir": str(run_dir)}), encoding="utf-8")
    print(
        f"tcpf-fleet: fleet {launcher.fleet!r} up in {launcher.bring_up_s:.1f} s: "
        f"{launcher.scenario.n} vehicles, Zenoh router {launcher.plan.zenoh_endpoint()}, "
        f"run directory {run_dir}",
        flush=True,
    )
    status = 0
    try:
        while not stop.wait(0.2):
            for e in launcher.poll():
                if e.name == ROUTER and opts.clock == "sim":  # its clock stopped (it says why)
                    print(f"tcpf-fleet: {e.describe()}: the fleet stops", flush=True)
                    status = 1
                    stop.set()
                    continue
                what = "restarted" if opts.restart else "not restarted"
                print(f"tcpf-fleet: {e.describe()} ({what})", flush=True)
    finally:
        print("tcpf-fleet: taking the fleet down", flush=True)
        launcher.down()
        state.unlink(missing_ok=True)
    print("tcpf-fleet: down", flush=True)
    return status


def _running(pid: int) -> bool:
    """Whether ``pid`` runs (an exited process its parent has not reaped yet does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:  # no /proc: trust kill()
        return True


def _down(args: argparse.Namespace) -> int:
    fleet = args.fleet
    if fleet.endswith(".toml"):
        try:
            fleet = load_scenario(fleet).mission.fleet
        except ConfigError as exc:
            print(f"tcpf-fleet: error: {exc}", file=sys.stderr)
            return 2
    state = _state_path(args.state_dir, fleet)
    try:
        pid = int(json.loads(state.read_text())["pid"])
    except (OSError, ValueError, KeyError):
        print(f"tcpf-fleet: no running fleet {fleet!r} ({state} not found)", file=sys.stderr)
        return 1
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        state.unlink(missing_ok=True)
        print(f"tcpf-fleet: fleet {fleet!r} was not running (stale {state} removed)")
        return 0
    deadline = time.monotonic() + args.timeout_s
    while time.monotonic() < deadline:
        if not _running(pid):
            print(f"tcpf-fleet: fleet {fleet!r} is down")
            return 0
        time.sleep(0.1)
    print(f"tcpf-fleet: launcher {pid} did not stop within {args.timeout_s} s", file=sys.stderr)
    return 1


def _router(args: argparse.Namespace) -> int:
    from tcpf_core.transport.zenoh_transport import TransportError, ZenohRouter, ZenohSettings

    try:
        if args.zenoh_credentials_file is not None and not args.zenoh_credentials_file.is_file():
            raise ValueError(f"{args.zenoh_credentials_file}: credentials file does not exist")
        settings = ZenohSettings(
            mode="router",
            listen=tuple(args.listen),
            credentials_file=args.zenoh_credentials_file,
        )
        if args.zenoh_config is not None:
            settings = ZenohSettings.from_file(args.zenoh_config, base=settings)
        clock = _clock_settings(args) if args.clock_fleet is not None else None
        if args.rt_priority is not None:  # the router's threads, created next, inherit it
            set_thread_fifo(args.rt_priority)
        router = ZenohRouter(settings) if clock is None else None
    except (ConfigError, ValueError) as exc:
        print(f"tcpf-fleet: error: {exc}", file=sys.stderr)
        return 2
    except (TransportError, RealtimeError) as exc:
        print(f"tcpf-fleet: error: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    auth = ", user/password required" if settings.credentials_file is not None else ""
    if clock is not None:
        return _router_with_clock(args, settings, clock, stop, auth)
    assert router is not None
    with router:
        endpoints = ", ".join(router.listen_endpoints())
        print(f"tcpf-fleet: Zenoh router listening on {endpoints}{auth}", flush=True)
        while not stop.wait(0.5):
            pass
    print("tcpf-fleet: router stopped", flush=True)
    return 0


def _clock_settings(args: argparse.Namespace) -> tuple[int, list[object]]:
    """(step ns, expected participants) of ``--clock-*`` (ValueError naming the option)."""
    from tcpf_core.transport.fleetclock.protocol import ParticipantId

    expect: list[object] = []
    for text in args.clock_expect:
        role, sep, name = text.partition("/")
        if not sep:
            raise ValueError(f"--clock-expect {text!r}: give ROLE/NAME, e.g. vehicle/vehicle-1")
        expect.append(ParticipantId(role, name))
    step_ns = round(args.clock_step_ms * 1e6)
    if step_ns <= 0:
        raise ValueError(f"--clock-step-ms must be > 0, got {args.clock_step_ms}")
    return step_ns, expect


def _router_with_clock(
    args: argparse.Namespace,
    settings: object,
    clock: tuple[int, list[object]],
    stop: threading.Event,
    auth: str,
) -> int:
    """The router whose own session is the fleet clock's authority: a phase and its
    acknowledgements cross one router hop, not two (half the clock's latency)."""
    from tcpf_core.transport.fleetclock.authority import ClockAuthority, ClockStopped
    from tcpf_core.transport.zenoh_transport import FleetSession, TransportError

    step_ns, expect = clock
    try:
        session = FleetSession(args.clock_fleet, settings, receive=())  # type: ignore[arg-type]
    except TransportError as exc:
        print(f"tcpf-fleet: error: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        print(f"tcpf-fleet: error: {exc}", file=sys.stderr)
        return 2
    authority = ClockAuthority(
        session,
        step_ns=step_ns,
        speed=args.clock_speed,
        expect=expect,  # type: ignore[arg-type]
        ack_timeout_s=args.clock_ack_timeout_s,
        join_timeout_s=args.clock_join_timeout_s,
        log=lambda text: print(f"tcpf-fleet: {text}", flush=True),
    )
    endpoints = ", ".join(args.listen)
    print(f"tcpf-fleet: Zenoh router listening on {endpoints}{auth}", flush=True)
    speed = "max" if args.clock_speed is None else f"{args.clock_speed:g}x"
    print(
        f"tcpf-fleet: fleet clock of {args.clock_fleet!r} ready (tick "
        f"{args.clock_step_ms:g} ms, speed {speed}, waiting for {len(expect)} participants)",
        flush=True,
    )
    status = 0
    try:
        authority.run(stop.is_set)
    except ClockStopped as exc:
        print(f"tcpf-fleet: error: {exc}", file=sys.stderr, flush=True)
        status = 1
    finally:
        st = authority.stats
        print(
            f"tcpf-fleet: fleet clock stopped at tick {st.ticks}: {st.fleet_s:.2f} s of fleet "
            f"time in {st.wall_s:.2f} s ({st.real_time_factor:.2f}x real time)",
            flush=True,
        )
        print(f"tcpf-fleet: clock {json.dumps(st.as_dict())}", flush=True)
        authority.close()
    if status == 0:  # keep routing until told to stop: the participants leave first
        while not stop.wait(0.2):
            pass
    session.close()
    print("tcpf-fleet: router stopped", flush=True)
    return status


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``tcpf-fleet``."""
    args = build_parser().parse_args(argv)
    commands = {"up": _up, "down": _down, "router": _router}
    return commands[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
