"""``tcpf-gcs monitor``: the live fleet table, refreshed at ≥ 5 Hz.

One rich ``Live`` display: the fleet table (link, PX4 mode, armed, battery, phase, position,
γ, γ̇, ‖e_PF‖, neighbours used, per-vehicle link counters rx/dropped by schedule/by loss/stale,
telemetry age), a header line (mission time, coordination error max|γ_i − γ_j|, the GCS
session's receive counters), the warnings of :class:`~tcpf_gcs.gcs.fleet_status.FleetWatch`
(stale or lost telemetry, an agent gone, a MAVLink link lost, low battery, a coordination error
above ``--warn-coord-ms`` or growing) and the latest agent events.

It only listens (telemetry and events): start, stop and restart it at any time; a new monitor
sees the fleet as it is. Off a terminal (tests, ``| tee``) rich prints only the final display;
``--json`` prints one JSON document per refresh instead (JSON Lines). ``--duration-s`` stops
after that long; on exit a line on stderr says how many refreshes were drawn.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

from rich.console import Group, RenderableType
from rich.live import Live
from rich.text import Text

from tcpf_gcs.cli import EXIT_OK
from tcpf_gcs.cli.gcs_common import (
    add_fleet_options,
    console_for,
    fleet_clock,
    fleet_table,
    fmt,
    handle_errors,
    open_session,
    positive_seconds,
    resolve_target,
    wait_for_fleet,
)
from tcpf_gcs.gcs.fleet_status import (
    FleetWarning,
    FleetWatch,
    VehicleRow,
    WatchSettings,
    build_rows,
    coordination_error_s,
)
from tcpf_gcs.gcs.fleet_view import EventRecord, FleetView

__all__ = ["monitor_frame", "monitor_json", "register"]

MIN_RATE_HZ = 5.0
DEFAULT_RATE_HZ = 10.0


def register(sub: argparse._SubParsersAction) -> None:
    """Install ``monitor``."""
    p = sub.add_parser(
        "monitor",
        help="live fleet table (≥ 5 Hz): γ, γ̇, ‖e_PF‖, link counters, coordination error",
        description=__doc__.split("\n\n")[1],
    )
    p.add_argument(
        "--rate-hz",
        type=_rate,
        default=DEFAULT_RATE_HZ,
        metavar="HZ",
        help=f"refresh rate ({MIN_RATE_HZ:g}..50 Hz, default {DEFAULT_RATE_HZ:g})",
    )
    p.add_argument("--duration-s", type=positive_seconds, metavar="S", help="stop after S s")
    p.add_argument(
        "--warn-coord-ms",
        type=positive_seconds,
        default=100.0,
        metavar="MS",
        help="warn when the coordination error exceeds this (default 100 ms)",
    )
    p.add_argument("--events", type=int, default=6, metavar="N", help="latest events shown")
    add_fleet_options(p, timeout_s=None)
    p.set_defaults(handler=_run)


def _rate(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(x) and MIN_RATE_HZ <= x <= 50.0):
        raise argparse.ArgumentTypeError(f"refresh rate must be {MIN_RATE_HZ:g}..50 Hz, got {text}")
    return x


def _mission_time(rows: Sequence[VehicleRow]) -> float:
    times = [r.mission_time_s for r in rows if math.isfinite(r.mission_time_s)]
    return max(times) if times else math.nan


def _counters_text(counters: Any) -> str:
    if counters is None:
        return ""
    text = f"GCS rx {counters.accepted} accepted, {counters.dropped} dropped"
    if counters.dropped and counters.last_drop:
        text += f" (last: {counters.last_drop[:80]})"
    return text


def monitor_frame(
    rows: Sequence[VehicleRow],
    warnings: Sequence[FleetWarning],
    events: Sequence[EventRecord],
    *,
    fleet: str,
    counters: Any = None,
    refreshes: int = 0,
) -> RenderableType:
    """The monitor's display for one refresh (pure: no I/O)."""
    err = coordination_error_s(rows)
    mt = _mission_time(rows)
    head = Text(f"fleet {fleet!r}")
    head.append(f"   mission time {fmt(mt, '.2f')} s" if math.isfinite(mt) else "   not started")
    head.append(
        f"   coordination error max|γ_i − γ_j| {fmt(err * 1000, '.1f')} ms"
        if math.isfinite(err)
        else "   coordination error —"
    )
    head.append(f"   refresh {refreshes}")
    parts: list[RenderableType] = [head, fleet_table(list(rows), detailed=True)]
    ctext = _counters_text(counters)
    if ctext:
        parts.append(Text(ctext, style="dim"))
    if not rows:
        parts.append(Text("WARNING: no agent alive in this fleet", style="bold red"))
    for w in warnings:
        parts.append(Text(f"WARNING: {w.text}", style="bold red"))
    for e in events:
        style = "red" if e.level >= 40 else "yellow" if e.level >= 30 else ""
        when = f"t={e.mission_time_s:7.2f}" if math.isfinite(e.mission_time_s) else "t=    —  "
        parts.append(Text(f"{when}  {e.text}", style=style))
    return Group(*parts)


def monitor_json(
    rows: Sequence[VehicleRow], warnings: Sequence[FleetWarning], *, fleet: str, now_s: float
) -> dict[str, Any]:
    """One refresh as a JSON-ready dictionary (``--json``)."""
    err = coordination_error_s(rows)
    mt = _mission_time(rows)
    return {
        "fleet": fleet,
        "t_s": now_s,
        "mission_time_s": mt if math.isfinite(mt) else None,
        "coordination_error_s": err if math.isfinite(err) else None,
        "vehicles": [r.as_dict() for r in rows],
        "warnings": [w.text for w in warnings],
    }


def _run(args: argparse.Namespace) -> int:
    try:
        target = resolve_target(args)
        session = open_session(target, receive=("*/telemetry", "*/event", "mission/event"))
    except Exception as exc:
        return handle_errors(exc)
    console = console_for()
    view = FleetView(session, fleet_clock(session).monotonic)  # ages in the fleet's time
    watch = FleetWatch(WatchSettings(coord_error_s=args.warn_coord_ms / 1000.0))
    named = sorted(set(args.vehicle)) if args.vehicle else None
    period = 1.0 / args.rate_hz
    refreshes = 0
    loop_s = [math.nan, math.nan]
    try:
        wait_for_fleet(session, named)

        def frame() -> tuple[list[VehicleRow], list[FleetWarning]]:
            snap = view.snapshot()
            alive = session.alive()
            ids = named
            if ids is None:
                ids = sorted(
                    set(alive)
                    | set(snap)
                    | set(target.scenario.vehicle_ids if target.scenario else ())
                )
            rows = build_rows(snap, alive, view.now_s(), ids)
            return rows, watch.update(rows, view.now_s())

        def draw(live: Live | None) -> None:
            nonlocal refreshes
            rows, warnings = frame()
            refreshes += 1
            if live is None:
                print(
                    json.dumps(monitor_json(rows, warnings, fleet=target.fleet, now_s=view.now_s()))
                )
                sys.stdout.flush()
                return
            events = view.events[-args.events :] if args.events > 0 else []
            live.update(
                monitor_frame(
                    rows,
                    warnings,
                    events,
                    fleet=target.fleet,
                    counters=session.counters(),
                    refreshes=refreshes,
                ),
                refresh=True,
            )

        def loop(live: Live | None) -> None:
            next_t = loop_s[0] = time.monotonic()
            while args.duration_s is None or time.monotonic() - loop_s[0] < args.duration_s:
                draw(live)
                loop_s[1] = time.monotonic()
                next_t += period
                delay = next_t - time.monotonic()
                if delay > 0.0:
                    time.sleep(delay)
                else:  # late: do not burst to catch up
                    next_t = time.monotonic()

        try:
            if args.json:
                loop(None)
            else:
                with Live(console=console, auto_refresh=False, transient=False) as live:
                    loop(live)
        except KeyboardInterrupt:
            pass
    finally:
        session.close()
        view.close()
    # Rate over the drawing loop: refreshes after the first / time from the first to the last.
    span = loop_s[1] - loop_s[0]
    rate = (refreshes - 1) / span if refreshes > 1 and span > 0 else math.nan
    print(
        f"tcpf-gcs monitor: {refreshes} refreshes in {fmt(span, '.2f')} s ({fmt(rate, '.1f')} Hz)",
        file=sys.stderr,
    )
    return EXIT_OK
