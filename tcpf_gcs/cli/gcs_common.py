"""What the fleet commands of ``tcpf-gcs`` share: options, the Zenoh session, targets, output.

Not a command itself. Every fleet command (``status``, ``arm`` ... ``abort``, ``monitor``,
``mission run``, ``bridge``) takes the same options to find the fleet:

* ``--fleet NAME`` or ``--scenario FILE`` (the fleet name is the scenario's ``[mission] fleet``);
* ``--port-offset K``: the fleet's embedded router is on ``tcp/127.0.0.1:7447+K``
  (``PortPlan(K).zenoh(0)``, where ``tcpf-fleet up --port-offset K`` put it); the command joins
  it as a Zenoh *client*; or ``--zenoh-config FILE``, a Zenoh JSON5 file (routers on other
  hosts, TLS), plus ``--zenoh-user``/``--zenoh-password-file`` for authentication;
* ``--vehicle ID`` (repeatable): the vehicles to address; default every vehicle alive (with
  ``--scenario``: also the scenario's vehicles, so that one that is not alive is reported);
* ``--timeout-s`` and ``--json``.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import time
from dataclasses import dataclass
from typing import Any

from rich.console import Console
from rich.table import Table

from tcpf_core.config import ConfigError
from tcpf_core.ports import PortPlan
from tcpf_core.scenario import Scenario, load_scenario
from tcpf_core.theory.assumption3 import Assumption3Result, check_assumption3
from tcpf_core.transport.wire import Reply, ReplyStatus, check_fleet_name
from tcpf_gcs.cli import EXIT_BAD_INPUT, EXIT_FAIL
from tcpf_gcs.gcs.fleet_status import VehicleRow

__all__ = [
    "BadInput",
    "FleetTarget",
    "FleetUnreachable",
    "add_fleet_options",
    "assumption3_verdict",
    "console_for",
    "fleet_clock",
    "fleet_table",
    "fmt",
    "handle_errors",
    "open_session",
    "positive_seconds",
    "print_replies",
    "replies_json",
    "resolve_target",
    "select_vehicles",
    "unknown_vehicle",
    "vehicle_id",
    "wait_for_fleet",
]


class BadInput(ValueError):
    """The command line does not say what to do (exit status 2)."""


class FleetUnreachable(RuntimeError):
    """The fleet's Zenoh router cannot be reached, or no agent is alive (exit status 1)."""


def vehicle_id(text: str) -> int:
    """argparse type of a vehicle id (1..255)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"vehicle id must be an integer, got {text!r}") from None
    if not 1 <= value <= 255:
        raise argparse.ArgumentTypeError(f"vehicle id must be in 1..255, got {value}")
    return value


def positive_seconds(text: str) -> float:
    """argparse type of a duration > 0 (s)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


def add_fleet_options(
    p: argparse.ArgumentParser,
    *,
    vehicles: bool = True,
    timeout_s: float | None = 3.0,
    scenario: bool = True,
) -> None:
    """Add the common options (see the module docstring)."""
    g = p.add_argument_group("fleet")
    if scenario:
        which = g.add_mutually_exclusive_group()
        which.add_argument("--fleet", metavar="NAME", help="fleet name")
        which.add_argument(
            "--scenario", metavar="FILE", help="scenario TOML file (its fleet and vehicles)"
        )
    else:
        g.add_argument("--fleet", metavar="NAME", help="fleet name (default: the scenario's)")
    g.add_argument(
        "--port-offset",
        type=int,
        default=0,
        metavar="K",
        help="the fleet's Zenoh router is on tcp/127.0.0.1:7447+K (default 0)",
    )
    g.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 configuration file")
    g.add_argument("--zenoh-user", metavar="USER", help="Zenoh user (user/password auth)")
    g.add_argument("--zenoh-password-file", metavar="FILE", help="file holding the password")
    if vehicles:
        g.add_argument(
            "--vehicle",
            type=vehicle_id,
            action="append",
            metavar="ID",
            help="address this vehicle (repeatable; default every vehicle alive)",
        )
    if timeout_s is not None:
        g.add_argument(
            "--timeout-s",
            type=positive_seconds,
            default=timeout_s,
            metavar="S",
            help=f"wait this long for answers (default {timeout_s:g} s)",
        )
    p.add_argument("--json", action="store_true", help="print a JSON document")


@dataclass(frozen=True)
class FleetTarget:
    """The fleet a command addresses and how to reach it."""

    fleet: str
    scenario: Scenario | None
    settings: Any
    """A :class:`~tcpf_core.transport.zenoh_transport.ZenohSettings`."""
    where: str
    """Human-readable description of the endpoint, for errors."""


def resolve_target(args: argparse.Namespace, scenario: Scenario | None = None) -> FleetTarget:
    """The fleet of ``args`` (``--fleet`` or ``--scenario``) and its Zenoh settings.

    Raises
    ------
    BadInput
        Neither fleet nor scenario, a bad fleet name, an unreadable password file.
    ConfigError
        An invalid scenario or Zenoh file (exit status 2 by ``tcpf-gcs``).
    """
    from tcpf_core.transport.zenoh_transport import ZenohSettings

    path = getattr(args, "scenario", None)
    if scenario is None and path:
        scenario = load_scenario(path)
    fleet = getattr(args, "fleet", None) or (scenario.mission.fleet if scenario else None)
    if fleet is None:
        raise BadInput("say which fleet: --fleet NAME or --scenario FILE")
    try:
        check_fleet_name(fleet)
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    port = PortPlan(offset=args.port_offset).zenoh(0)
    try:
        base = ZenohSettings.loopback_client(port)
    except ValueError as exc:
        raise BadInput(f"--port-offset {args.port_offset}: {exc}") from None
    if args.zenoh_config:
        settings = ZenohSettings.from_file(args.zenoh_config, base=base)
        where = f"the endpoints of {args.zenoh_config}"
    else:
        settings = base
        where = f"tcp/127.0.0.1:{port} (--port-offset {args.port_offset})"
    if args.zenoh_user:
        if not args.zenoh_password_file:
            raise BadInput("--zenoh-user needs --zenoh-password-file")
        try:
            settings = settings.with_password_file(args.zenoh_user, args.zenoh_password_file)
        except OSError as exc:
            raise BadInput(f"--zenoh-password-file: {exc}") from None
    return FleetTarget(fleet, scenario, settings, where)


def open_session(target: FleetTarget, receive: tuple[str, ...] = ()) -> Any:
    """A client :class:`~tcpf_core.transport.zenoh_transport.FleetSession` of the fleet's router.

    Raises
    ------
    FleetUnreachable
        If the router cannot be reached (the message says where it was looked for).
    """
    from tcpf_core.transport.zenoh_transport import FleetSession, TransportError

    try:
        return FleetSession(target.fleet, target.settings, receive=receive)
    except TransportError as exc:
        raise FleetUnreachable(
            f"cannot reach fleet {target.fleet!r} at {target.where}: {exc}. Is the fleet up "
            "(`tcpf-fleet up SCENARIO`), and is --port-offset the one it was started with?"
        ) from None


def assumption3_verdict(scenario: Scenario) -> tuple[Assumption3Result | None, str]:
    """Check Assumption 3 for the scenario's claimed (T, δ): ``(result, explanation)``.

    ``result`` is None when the scenario claims no (T, δ) (nothing to check).
    """
    net = scenario.network
    if net.T_s is None or net.delta_s is None:
        return None, "the scenario claims no (T, δ) in [network]: Assumption 3 not checked"
    res = check_assumption3(scenario.schedule, net.T_s, net.delta_s)
    claim = f"T = {float(net.T_s):g} s, δ = {float(net.delta_s):g} s"
    if res.holds:
        return res, (
            f"Assumption 3 holds for {claim} (largest δ for this T: {float(res.delta_star_s):g} s)"
        )
    text = f"Assumption 3 does NOT hold for {claim}"
    w = res.counterexample
    if res.first_failing_interval_s is not None:
        a, b = res.first_failing_interval_s
        text += f": every window [t, t + T] with t in ({float(a):g}, {float(b):g}) s"
    if w is not None:
        text += (
            f" has no δ-spanning tree (the best root, vehicle {w.root}, cannot reach vehicle(s) "
            f"{', '.join(map(str, w.unreachable))} along edges with ∫A ≥ δ; e.g. t = "
            f"{float(w.window_start_s):g} s)"
        )
    text += f"; the largest δ for this T is {float(res.delta_star_s):g} s"
    return res, text


def fleet_clock(session: Any, *, participate: bool = False) -> Any:
    """The clock the fleet runs on, as a :class:`~tcpf_core.clock.WaitClock`: the wall clock
    (no fleet clock answers), or on a ``--clock sim`` fleet its fleet time — a participant of
    the clock with ``participate`` (``mission run``: the fleet advances only as fast as this
    command follows it), else an observer (``status``, ``monitor``, ``start``, ``pace``).
    A participant must be closed (``close()``) when done; the other clocks have no ``close``.
    """
    from tcpf_core.clock import SystemClock
    from tcpf_core.transport.fleetclock.participant import (
        FleetTime,
        ParticipantClock,
        TickClock,
        TickParticipant,
        query_clock,
    )
    from tcpf_core.transport.fleetclock.protocol import ParticipantId

    info = query_clock(session, 1.0)
    if info is None:
        return SystemClock()
    if not participate:
        return FleetTime(session, info)
    who = ParticipantId("gcs", f"gcs-{session.ground_station_id}")
    return ParticipantClock(TickParticipant(session, who, clock=TickClock(info.epoch_ns)))


def wait_for_fleet(
    session: Any, named: list[int] | None = None, settle_s: float = 1.5
) -> frozenset[int]:
    """The vehicles alive, once the new session's view of the tokens has settled.

    A client session that has just opened may not have heard the tokens yet (its first
    liveliness query can come back empty): this waits, up to ``settle_s``, for the first
    token (for every ``named`` vehicle, if given), then asks once more.
    """
    alive = session.refresh_alive(1.0)
    if named:
        if not set(named) <= alive:
            session.wait_alive(named, settle_s)
    elif not alive:
        deadline = time.monotonic() + settle_s
        while not session.alive() and time.monotonic() < deadline:
            time.sleep(0.05)
    return session.refresh_alive(1.0) | session.alive()


def select_vehicles(session: Any, args: argparse.Namespace, target: FleetTarget) -> list[int]:
    """The vehicles to address: ``--vehicle`` ids, else every vehicle alive (and, with a
    scenario, its vehicles).

    Raises
    ------
    FleetUnreachable
        If no vehicle is named and no agent is alive.
    """
    named = getattr(args, "vehicle", None)
    alive = wait_for_fleet(session, named)
    if named:
        return sorted(set(named))
    ids = set(alive)
    if target.scenario is not None:
        ids |= set(target.scenario.vehicle_ids)
    if not alive:
        raise FleetUnreachable(
            f"no agent is alive in fleet {target.fleet!r} (router {target.where}); "
            "is the fleet up, and is the fleet name right?"
        )
    return sorted(ids)


def console_for(stream: Any = None) -> Console:
    """A rich console on ``stream`` (stdout), wide enough for the fleet table off a terminal."""
    stream = stream if stream is not None else sys.stdout
    c = Console(file=stream, highlight=False)
    if not c.is_terminal:
        c = Console(file=stream, highlight=False, width=200, no_color=True)
    return c


_PREFIX = re.compile(r"^(vehicle \d+: )+")


def print_replies(
    console: Console, what: str, replies: dict[int, Reply], *, done: dict[int, str] | None = None
) -> list[int]:
    """Print one line per vehicle (status and message); return the vehicles that failed."""
    failed = []
    console.print(f"{what}: {len(replies)} vehicle(s)")
    for v, r in sorted(replies.items()):
        mark = "OK" if r.ok else r.status.name
        line = f"  vehicle {v:3d}  {mark:<15} {_PREFIX.sub('', r.message)}"
        if done is not None and v in done:
            line += f" — {done[v]}"
        console.print(line, markup=False)
        if not r.ok:
            failed.append(v)
    return failed


def replies_json(replies: dict[int, Reply]) -> list[dict[str, Any]]:
    """Per-vehicle results as JSON-ready dictionaries."""
    return [
        {"vehicle": v, "status": r.status.name, "ok": r.ok, "message": r.message}
        for v, r in sorted(replies.items())
    ]


def unknown_vehicle(v: int, fleet: str) -> Reply:
    """The UNKNOWN_VEHICLE result of a vehicle that is not alive."""
    return Reply(
        ReplyStatus.UNKNOWN_VEHICLE,
        None,
        f"vehicle {v}: no agent of that vehicle is alive in fleet {fleet!r}",
    )


def fmt(x: float | None, spec: str = ".2f") -> str:
    """A number for a table cell (``—`` when unknown)."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return format(x, spec)


def fleet_table(rows: list[VehicleRow], *, detailed: bool = False, title: str = "") -> Table:
    """The fleet table (``status``; ``monitor`` with ``detailed`` link counters and age)."""
    t = Table(title=title or None, title_justify="left", expand=False)
    for name, justify in (
        ("vehicle", "right"),
        ("link", "left"),
        ("mode", "left"),
        ("armed", "left"),
        ("battery", "right"),
        ("phase", "left"),
        ("latch", "left"),
        ("position E,N,U (m)", "right"),
        ("γ (s)", "right"),
        ("γ̇", "right"),
        ("‖e_PF‖ (m)", "right"),
        ("neighbours", "left"),
    ):
        t.add_column(name, justify=justify, no_wrap=True)  # type: ignore[arg-type]
    if detailed:
        t.add_column("rx / sched / loss / stale", justify="right", no_wrap=True)
        t.add_column("age (s)", justify="right", no_wrap=True)
    for r in rows:
        if not r.alive and not r.has_telemetry:
            link = "NOT ALIVE"
        elif not r.has_telemetry:
            link = "no telemetry"
        elif not r.alive:
            link = f"{r.link} (gone)"
        else:
            link = r.link
        armed = "" if r.armed is None else ("ARMED" if r.armed else "disarmed")
        pos = r.position_enu_m
        position = "—" if not math.isfinite(pos[0]) else f"{pos[0]:.1f}, {pos[1]:.1f}, {pos[2]:.1f}"
        battery = fmt(r.battery_pct, ".0f") + (" %" if math.isfinite(r.battery_pct) else "")
        cells = [
            str(r.vehicle_id),
            link,
            r.mode or "—",
            armed or "—",
            battery,
            r.phase or "—",
            r.latch or "—",
            position,
            fmt(r.gamma, ".3f"),
            fmt(r.gamma_dot, ".3f"),
            fmt(r.e_pf_m, ".2f"),
            ",".join(str(n) for n in r.neighbours_used) or "—",
        ]
        if detailed:
            cells.append(f"{r.rx} / {r.dropped_by_schedule} / {r.dropped_by_loss} / {r.stale}")
            cells.append(fmt(r.telemetry_age_s, ".1f"))
        t.add_row(*cells)
    return t


def handle_errors(exc: BaseException, prog: str = "tcpf-gcs") -> int:
    """Print a known error; return its exit status (re-raise anything else)."""
    if isinstance(exc, BadInput | ConfigError):
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if isinstance(exc, FleetUnreachable):
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_FAIL
    raise exc
