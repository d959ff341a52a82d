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

from tcpf_gcs.config import ConfigError
from tcpf_gcs.fleet.launcher import FleetError, FleetLauncher, FleetOptions
from tcpf_gcs.ports import PortInUseError
from tcpf_gcs.realtime import RealtimeError, add_rt_priority_argument, set_thread_fifo
from tcpf_gcs.scenario import load_scenario

__all__ = ["main"]

STATE_DIR = Path("out/fleet")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tcpf-fleet", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    up = sub.add_parser("up", help="launch the fleet of a scenario and supervise it")
    up.add_argument("scenario")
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
    up.add_argument("--port-offset", type=int, default=0)
    up.add_argument("--run-dir", help="default out/runs/<fleet>-sitl-<time>")
    up.add_argument("--restart", action="store_true", help="restart children that exit")
    up.add_argument("--signing-key-file", type=Path)
    up.add_argument(
        "--zenoh-credentials-file",
        type=Path,
        help="the router admits only the user:password lines of this file",
    )
    up.add_argument("--zenoh-user", help="the agents' Zenoh user (with --zenoh-password-file)")
    up.add_argument("--zenoh-password-file", type=Path, help="file holding that user's password")
    up.add_argument("--state-dir", type=Path, default=STATE_DIR)
    add_rt_priority_argument(up, "the agents and the router (the simulators at N - 10, at least 1)")
    down = sub.add_parser("down", help="stop a fleet started with `tcpf-fleet up`")
    down.add_argument("fleet", help="fleet name, or the scenario file it was started from")
    down.add_argument("--state-dir", type=Path, default=STATE_DIR)
    down.add_argument("--timeout-s", type=float, default=15.0)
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
    return p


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
    try:
        while not stop.wait(0.2):
            for e in launcher.poll():
                what = "restarted" if opts.restart else "not restarted"
                print(f"tcpf-fleet: {e.describe()} ({what})", flush=True)
    finally:
        print("tcpf-fleet: taking the fleet down", flush=True)
        launcher.down()
        state.unlink(missing_ok=True)
    print("tcpf-fleet: down", flush=True)
    return 0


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
    from tcpf_gcs.zenoh_transport import TransportError, ZenohRouter, ZenohSettings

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
        if args.rt_priority is not None:  # the router's threads, created next, inherit it
            set_thread_fifo(args.rt_priority)
        router = ZenohRouter(settings)
    except (ConfigError, ValueError) as exc:
        print(f"tcpf-fleet: error: {exc}", file=sys.stderr)
        return 2
    except (TransportError, RealtimeError) as exc:
        print(f"tcpf-fleet: error: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with router:
        auth = ", user/password required" if settings.credentials_file is not None else ""
        endpoints = ", ".join(router.listen_endpoints())
        print(f"tcpf-fleet: Zenoh router listening on {endpoints}{auth}", flush=True)
        while not stop.wait(0.5):
            pass
    print("tcpf-fleet: router stopped", flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``tcpf-fleet``."""
    args = build_parser().parse_args(argv)
    commands = {"up": _up, "down": _down, "router": _router}
    return commands[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
