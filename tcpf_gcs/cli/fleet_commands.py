"""``tcpf-gcs status`` and the fleet commands: arm, disarm, takeoff, prepare, start, pace, hold,
land, rtl, abort.

Each command is sent over Zenoh to every addressed vehicle's agent at once (``--vehicle ID``,
default every vehicle alive; see :mod:`tcpf_gcs.cli.gcs_common` for the options), and prints one
line per vehicle: ``OK`` or the reply status (REJECTED, FAILED, TIMEOUT, UNKNOWN_VEHICLE,
BAD_REQUEST) with the agent's message. Exit status: 0 if every vehicle succeeded, 1 if any did
not (they are named), 2 for bad input.

``start [--at T]`` announces mission time 0 at T seconds from now (default 2 s) to every agent;
``pace RATE [--at T]`` sets γ̇_d = RATE from mission time T (default: just ahead of the fleet's
current mission time, or from 0 before the start). ``--wait`` (takeoff, prepare, land, rtl,
abort) also waits, from the telemetry, until each vehicle has done it.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from tcpf_core.clock import SystemClock, WaitClock
from tcpf_core.transport.wire import AgentPhase, Command, LandedState, Reply, ReplyStatus, Telemetry
from tcpf_gcs.cli import EXIT_FAIL, EXIT_OK
from tcpf_gcs.cli.gcs_common import (
    add_fleet_options,
    console_for,
    fleet_clock,
    fleet_table,
    handle_errors,
    open_session,
    positive_seconds,
    print_replies,
    replies_json,
    resolve_target,
    select_vehicles,
)
from tcpf_gcs.gcs.fleet_status import build_rows, coordination_error_s
from tcpf_gcs.gcs.fleet_view import FleetView

__all__ = ["CommandSpec", "mission_time_now", "register", "wait_done"]

Done = Callable[[Telemetry], bool]


def _takeoff_done(alt_m: float) -> Done:
    return lambda t: (
        t.landed_state == LandedState.IN_AIR
        and t.position_enu_m[2] > 0.8 * alt_m
        and abs(t.velocity_enu_m_s[2]) < 0.3
    )


def _ready(t: Telemetry) -> bool:
    return t.phase == AgentPhase.READY


def _on_ground(t: Telemetry) -> bool:
    return t.landed_state == LandedState.ON_GROUND


@dataclass(frozen=True)
class CommandSpec:
    """One fleet command of the command line."""

    name: str
    help: str
    timeout_s: float
    """Default answer timeout (prepare answers once OFFBOARD is engaged)."""
    waits: str = ""
    """What ``--wait`` waits for (empty: the command has no ``--wait``)."""


_SPECS = (
    CommandSpec("arm", "arm the vehicles", 3.0),
    CommandSpec("disarm", "disarm the vehicles", 3.0),
    CommandSpec("takeoff", "take off to ALT metres above home", 3.0, "in the air at altitude"),
    CommandSpec(
        "prepare", "fly (OFFBOARD) to the mission start points and hold", 8.0, "READY there"
    ),
    CommandSpec("start", "announce mission time 0 (T seconds from now)", 2.0),
    CommandSpec("pace", "set the desired pace γ̇_d = RATE from mission time T", 2.0),
    CommandSpec("hold", "hold position (hand the vehicles to the autopilot)", 3.0),
    CommandSpec("land", "land where the vehicles are", 3.0, "on the ground"),
    CommandSpec("rtl", "return to launch", 3.0, "on the ground"),
    CommandSpec("abort", "abort the mission: land every vehicle now", 2.0, "on the ground"),
    CommandSpec(
        "release",
        "clear the fleet's operator latch (set by hold, land, rtl or abort): every vehicle "
        "must be on the ground",
        3.0,
    ),
)


def register(sub: argparse._SubParsersAction) -> None:
    """Install ``status`` and the fleet commands."""
    p = sub.add_parser(
        "status",
        help="one table of the fleet: link, mode, armed, battery, position, γ, γ̇, ‖e_PF‖",
        description="Show the latest telemetry of every vehicle alive (or of --vehicle IDs). "
        "Exit status: 0 every vehicle answered, 1 some did not (or none is alive), 2 bad input.",
    )
    add_fleet_options(p, timeout_s=2.0)
    p.set_defaults(handler=_run_status)
    for spec in _SPECS:
        p = sub.add_parser(spec.name, help=spec.help, description=_description(spec))
        if spec.name == "takeoff":
            p.add_argument("alt_m", metavar="ALT", type=_altitude, help="metres above home")
        elif spec.name == "start":
            p.add_argument(
                "--at",
                dest="at_s",
                type=_non_negative,
                default=2.0,
                metavar="T",
                help="mission time 0 is T seconds from now (default 2)",
            )
        elif spec.name == "pace":
            p.add_argument("rate", metavar="RATE", type=_rate, help="desired γ̇_d (> 0)")
            p.add_argument(
                "--at",
                dest="at_s",
                type=_finite,
                metavar="T",
                help="mission time at which it takes effect (default: 0.5 s ahead of the "
                "fleet's mission time, and not before 0)",
            )
        if spec.waits:
            p.add_argument("--wait", action="store_true", help=f"wait until {spec.waits}")
            p.add_argument(
                "--wait-timeout-s",
                type=positive_seconds,
                default=90.0,
                metavar="S",
                help="bound on --wait (default 90 s)",
            )
        add_fleet_options(p, timeout_s=spec.timeout_s)
        p.set_defaults(handler=_run_command, spec=spec)


def _description(spec: CommandSpec) -> str:
    return (
        f"{spec.help[0].upper()}{spec.help[1:]}. Sent to every vehicle alive (or --vehicle IDs); "
        "one line per vehicle says what it answered. Exit status: 0 all succeeded, 1 some "
        "did not, 2 bad input."
    )


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def _finite(text: str) -> float:
    x = _number(text)
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return x


def _non_negative(text: str) -> float:
    x = _finite(text)
    if x < 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0 s, got {text}")
    return x


def _altitude(text: str) -> float:
    x = _finite(text)
    if not x > 0.0:
        raise argparse.ArgumentTypeError(f"altitude must be > 0 m, got {text}")
    return x


def _rate(text: str) -> float:
    x = _finite(text)
    if not x > 0.0:
        raise argparse.ArgumentTypeError(f"the pace must be > 0, got {text}")
    return x


# ------------------------------------------------------------------------------ helpers


def _wait_telemetry(view: FleetView, ids: list[int], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        snap = view.snapshot()
        if all(v in snap for v in ids):
            return
        time.sleep(0.02)


def mission_time_now(view: FleetView, ids: list[int]) -> float:
    """The fleet's mission time now, from the newest telemetry (NaN before the start)."""
    now = view.now_s()
    snap = view.snapshot()
    times = [
        s.mission_time_s + (now - s.received_s)
        for v in ids
        if (s := snap.get(v)) is not None and math.isfinite(s.mission_time_s)
    ]
    return max(times) if times else math.nan


def wait_done(
    view: FleetView,
    ids: list[int],
    done: Done,
    timeout_s: float,
    poll_s: float = 0.05,
    clock: WaitClock | None = None,
) -> dict[int, str]:
    """Wait (on ``clock``, the fleet's; default the wall clock) until ``done(telemetry)`` for
    every vehicle of ``ids``; ``{vehicle: outcome}``."""
    pending = set(ids)
    out: dict[int, str] = {}
    snap: dict[int, Any] = {}

    def finished() -> bool:
        nonlocal snap
        snap = view.snapshot()
        for v in sorted(pending):
            s = snap.get(v)
            if s is not None and done(s.telemetry):
                out[v] = "done"
                pending.discard(v)
        return not pending

    (clock or SystemClock()).wait_until(finished, timeout_s, poll_s)
    for v in pending:
        s = snap.get(v)
        if s is None:
            out[v] = f"not done after {timeout_s:g} s (no telemetry)"
        else:
            t = s.telemetry
            out[v] = (
                f"not done after {timeout_s:g} s ({LandedState(t.landed_state).name}, "
                f"phase {AgentPhase(t.phase).name}, up {t.position_enu_m[2]:.1f} m)"
            )
    return out


def _build(
    spec: CommandSpec,
    args: argparse.Namespace,
    view: FleetView | None,
    ids: list[int],
    clock: WaitClock,
) -> tuple[Command, Done | None, dict[str, Any]]:
    name = spec.name
    if name == "takeoff":
        return Command.takeoff(args.alt_m), _takeoff_done(args.alt_m), {}
    if name == "start":
        t0 = clock.wall_ns() + round(args.at_s * 1e9)  # the fleet's time
        return Command.start(t0), None, {"t0_utc_ns": t0}
    if name == "pace":
        at = args.at_s
        if at is None:
            assert view is not None
            _wait_telemetry(view, ids, 1.0)
            now = mission_time_now(view, ids)
            at = 0.0 if math.isnan(now) else max(0.0, now + 0.5)
        return Command.pace(args.rate, at), None, {"at_mission_time_s": at}
    simple = {
        "arm": (Command.arm, None),
        "disarm": (Command.disarm, None),
        "prepare": (Command.prepare, _ready),
        "hold": (Command.hold, None),
        "land": (Command.land, _on_ground),
        "rtl": (Command.rtl, _on_ground),
        "abort": (Command.abort, _on_ground),
        "release": (Command.release, None),
    }
    make, done = simple[name]
    return make(), done, {}


# ------------------------------------------------------------------------------ handlers


def _run_command(args: argparse.Namespace) -> int:
    spec: CommandSpec = args.spec
    try:
        target = resolve_target(args)
        wait = getattr(args, "wait", False)
        needs_view = wait or (spec.name == "pace" and args.at_s is None)
        session = open_session(target, receive=("*/telemetry",) if needs_view else ())
    except Exception as exc:
        return handle_errors(exc)
    console = console_for()
    try:
        clock = fleet_clock(session)
        view = FleetView(session, clock.monotonic) if needs_view else None
        try:
            ids = select_vehicles(session, args, target)
        except Exception as exc:
            return handle_errors(exc)
        cmd, done, extra = _build(spec, args, view, ids, clock)
        replies = session.command(ids, cmd, timeout_s=args.timeout_s)
        if spec.name == "abort":  # safety: once more to whoever did not answer
            again = [v for v, r in replies.items() if r.status is ReplyStatus.TIMEOUT]
            if again:
                replies.update(session.command(again, cmd, timeout_s=args.timeout_s))
        outcome: dict[int, str] | None = None
        if wait and done is not None:
            assert view is not None
            ok_ids = [v for v, r in replies.items() if r.ok]
            outcome = wait_done(view, ok_ids, done, args.wait_timeout_s, clock=clock)
        return _report(console, args, target.fleet, cmd, replies, outcome, extra)
    finally:
        session.close()


def _report(
    console: Any,
    args: argparse.Namespace,
    fleet: str,
    cmd: Command,
    replies: dict[int, Reply],
    outcome: dict[int, str] | None,
    extra: dict[str, Any],
) -> int:
    not_done = sorted(v for v, o in (outcome or {}).items() if o != "done")
    failed = sorted({v for v, r in replies.items() if not r.ok} | set(not_done))
    if args.json:
        results = replies_json(replies)
        for r in results:
            if outcome is not None and r["vehicle"] in outcome:
                r["done"] = outcome[r["vehicle"]] == "done"
                r["outcome"] = outcome[r["vehicle"]]
        doc = {"fleet": fleet, "command": cmd.describe(), **extra, "results": results}
        doc["failed"] = failed
        print(json.dumps(doc, indent=2))
    else:
        print_replies(console, cmd.describe(), replies, done=outcome)
        if "t0_utc_ns" in extra:
            t0 = datetime.fromtimestamp(extra["t0_utc_ns"] / 1e9, UTC)
            console.print(f"mission time 0 = {t0.isoformat(timespec='milliseconds')}")
        if failed:
            console.print(
                f"{cmd.code.name} failed for vehicle(s) {', '.join(map(str, failed))}",
                markup=False,
            )
    return EXIT_FAIL if failed else EXIT_OK


def _run_status(args: argparse.Namespace) -> int:
    try:
        target = resolve_target(args)
        session = open_session(target, receive=("*/telemetry",))
    except Exception as exc:
        return handle_errors(exc)
    try:
        view = FleetView(session, fleet_clock(session).monotonic)
        try:
            ids = select_vehicles(session, args, target)
        except Exception as exc:
            return handle_errors(exc)
        alive = session.alive()
        _wait_telemetry(view, [v for v in ids if v in alive], args.timeout_s)
        rows = build_rows(view.snapshot(), session.alive(), view.now_s(), ids)
    finally:
        session.close()
    missing = [r.vehicle_id for r in rows if not (r.alive and r.has_telemetry)]
    err = coordination_error_s(rows)
    if args.json:
        doc = {
            "fleet": target.fleet,
            "vehicles": [r.as_dict() for r in rows],
            "coordination_error_s": err if math.isfinite(err) else None,
            "failed": missing,
        }
        print(json.dumps(doc, indent=2))
    else:
        console = console_for()
        console.print(fleet_table(rows, title=f"fleet {target.fleet!r}"))
        if math.isfinite(err):
            console.print(f"coordination error max|γ_i − γ_j| ≈ {err * 1000:.1f} ms")
        for r in rows:
            if not r.alive:
                console.print(
                    f"vehicle {r.vehicle_id}: UNKNOWN_VEHICLE: no agent of that vehicle is alive "
                    f"in fleet {target.fleet!r}",
                    markup=False,
                )
            elif not r.has_telemetry:
                console.print(
                    f"vehicle {r.vehicle_id}: TIMEOUT: no telemetry within {args.timeout_s:g} s",
                    markup=False,
                )
    return EXIT_FAIL if missing else EXIT_OK
