"""``tcpf-gcs mission run SCENARIO``: arm → takeoff → prepare → start → arrival → land.

Before anything flies, the scenario's link schedule is checked against Assumption 3 for the
(T, δ) its ``[network]`` claims (:func:`~tcpf_core.theory.assumption3.check_assumption3`,
exact): a schedule that violates it is refused with the counterexample (a window with no
δ-spanning tree, and the vehicles its best root cannot reach), exit status 1, unless
``--force``; a forced mission is flown with a standing warning.

Then :func:`~tcpf_gcs.gcs.mission.run_mission` flies it with every agent of the fleet
(progress on the terminal); a watcher prints in-flight warnings (stale or lost telemetry, an
agent gone, a coordination error above ``--warn-coord-ms`` or growing). ``--on-time`` chooses
γ̇_d during the flight so that γ reaches t_f at mission time t_f
(:class:`~tcpf_gcs.gcs.pacing.OnTimePacer`); ``--no-land`` leaves the fleet holding at the end
points. Ctrl-C commands HOLD to every vehicle. Exit status: 0 every vehicle arrived, 1 the
mission was refused or a step failed (named), 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
from collections.abc import Callable
from typing import Any

from tcpf_core.scenario import Scenario, load_scenario
from tcpf_core.transport.wire import Command, EventLevel
from tcpf_gcs.cli import EXIT_FAIL, EXIT_OK
from tcpf_gcs.cli.gcs_common import (
    BadInput,
    add_fleet_options,
    assumption3_verdict,
    fleet_clock,
    handle_errors,
    open_session,
    positive_seconds,
    resolve_target,
    wait_for_fleet,
)
from tcpf_gcs.gcs.fleet_status import FleetWatch, WatchSettings, build_rows
from tcpf_gcs.gcs.fleet_view import FleetView
from tcpf_gcs.gcs.mission import (
    MissionError,
    MissionOutcome,
    OperatorAbort,
    fleet_command,
    run_mission,
)
from tcpf_gcs.gcs.pacing import OnTimePacer

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Install ``mission run``."""
    p = sub.add_parser("mission", help="fly a scenario's mission with the fleet")
    msub = p.add_subparsers(dest="mission_command", metavar="ACTION", required=True)
    r = msub.add_parser(
        "run",
        help="arm → takeoff → prepare → start → wait for arrival → land",
        description=__doc__.split("\n\n", 1)[1],
    )
    r.add_argument("scenario_file", metavar="SCENARIO", help="scenario TOML file")
    r.add_argument("--force", action="store_true", help="fly even if Assumption 3 fails for (T, δ)")
    r.add_argument("--no-land", action="store_true", help="hold at the end points, do not land")
    r.add_argument("--on-time", action="store_true", help="choose γ̇_d so that γ reaches t_f at t_f")
    r.add_argument(
        "--start-lead-s",
        type=positive_seconds,
        default=2.0,
        metavar="S",
        help="mission time 0 is announced this far ahead (default 2 s)",
    )
    r.add_argument(
        "--takeoff-alt-m",
        type=positive_seconds,
        default=5.0,
        metavar="M",
        help="takeoff height above home before PREPARE (default 5 m)",
    )
    r.add_argument(
        "--warn-coord-ms",
        type=positive_seconds,
        default=100.0,
        metavar="MS",
        help="warn in flight when the coordination error exceeds this (default 100 ms)",
    )
    add_fleet_options(r, vehicles=False, timeout_s=10.0, scenario=False)
    r.set_defaults(handler=_run)


class _Watcher:
    """Prints in-flight warnings from a thread (each again every ``repeat_s`` while it holds)."""

    def __init__(
        self,
        view: FleetView,
        session: Any,
        ids: list[int],
        watch: FleetWatch,
        repeat_s: float,
        say: Callable[..., None],
    ) -> None:
        self._say = say
        self._events_seen = len(view.events)
        self._view = view
        self._session = session
        self._ids = ids
        self._watch = watch
        self._repeat_s = repeat_s
        self._stop = threading.Event()
        self._shown: dict[tuple[str, int], float] = {}
        self.warnings_printed = 0
        self._thread = threading.Thread(target=self._loop, name="mission-watch", daemon=True)

    def start(self) -> None:
        if not self._thread.is_alive():
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def _loop(self) -> None:
        while not self._stop.wait(0.5):
            now = self._view.now_s()
            rows = build_rows(self._view.snapshot(), self._session.alive(), now, self._ids)
            for w in self._watch.update(rows, now):
                last = self._shown.get(w.key)
                if last is None or now - last >= self._repeat_s:
                    self._shown[w.key] = now
                    self.warnings_printed += 1
                    self._say(f"mission: WARNING: {w.text}", flush=True)
            events = self._view.events[self._events_seen :]
            self._events_seen += len(events)
            for e in events:
                if e.level >= EventLevel.WARNING:
                    self._say(f"mission: {EventLevel(e.level).name}: {e.text}", flush=True)


def _outcome_json(
    scenario: Scenario, out: MissionOutcome | None, verdict: str, error: str
) -> dict[str, Any]:
    t_f = scenario.mission.t_f_s
    arrivals = out.arrival_s if out is not None else {}
    doc: dict[str, Any] = {
        "fleet": scenario.mission.fleet,
        "scenario": scenario.source,
        "assumption3": verdict,
        "t_f_s": t_f,
        "t0_utc_ns": out.t0_utc_ns if out is not None else None,
        "arrival_s": {str(v): t for v, t in sorted(arrivals.items())},
        "pace_changes": out.pace_changes if out is not None else [],
        "error": error or None,
    }
    if arrivals:
        ts = list(arrivals.values())
        doc["arrival_spread_s"] = max(ts) - min(ts)
        doc["mean_arrival_minus_t_f_s"] = math.fsum(ts) / len(ts) - t_f
    return doc


def _run(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario_file)
        if not scenario.has_trajectories:
            raise BadInput(f"{args.scenario_file}: every vehicle needs a trajectory to fly")
    except Exception as exc:
        return handle_errors(exc)
    say = print if not args.json else (lambda *a, **k: print(*a, file=sys.stderr, **k))
    result, verdict = assumption3_verdict(scenario)
    refused = result is not None and not result.holds
    say(f"mission: {verdict}", flush=True)
    if refused and not args.force:
        say("mission: refused (the schedule does not meet its claim); --force flies it anyway")
        if args.json:
            print(
                json.dumps({**_outcome_json(scenario, None, verdict, "refused"), "refused": True})
            )
        return EXIT_FAIL
    standing = [f"flying a schedule that violates its claim: {verdict}"] if refused else []
    try:
        target = resolve_target(args, scenario)
        session = open_session(
            target, receive=("*/telemetry", "*/event", "*/latch", "mission/event")
        )
    except Exception as exc:
        return handle_errors(exc)
    ids = list(scenario.vehicle_ids)
    try:
        clock = fleet_clock(session, participate=True)
    except Exception as exc:
        session.close()
        return handle_errors(exc)
    view = FleetView(session, clock.monotonic)
    watcher: _Watcher | None = None
    out: MissionOutcome | None = None
    error = ""
    try:
        alive = wait_for_fleet(session, ids, settle_s=args.timeout_s)
        missing = sorted(set(ids) - alive)
        if missing:
            error = (
                f"vehicle(s) {', '.join(map(str, missing))} of the scenario are not alive in "
                f"fleet {target.fleet!r} (router {target.where})"
            )
            say(f"mission: error: {error}")
            return EXIT_FAIL
        for text in standing:
            say(f"mission: WARNING: {text}", flush=True)
        watch = FleetWatch(WatchSettings(coord_error_s=args.warn_coord_ms / 1000.0), standing)
        watcher = _Watcher(view, session, ids, watch, repeat_s=5.0, say=say)
        pacer = OnTimePacer(scenario.mission.t_f_s) if args.on_time else None

        def progress(text: str) -> None:
            say(f"mission: {text}", flush=True)
            if text == "fly" and watcher is not None:
                watcher.start()

        out = run_mission(
            session,
            scenario,
            view,
            progress=progress,
            start_lead_s=args.start_lead_s,
            land=not args.no_land,
            takeoff_alt_m=args.takeoff_alt_m,
            pacer=pacer,
            clock=clock,
        )
    except OperatorAbort as exc:
        error = str(exc)
        say(f"mission: {exc}; the vehicles are the operator's: nothing more is commanded")
    except MissionError as exc:
        error = str(exc)
        say(f"mission: failed: {exc}")
    except KeyboardInterrupt:
        say("mission: interrupted: commanding HOLD to every vehicle")
        replies = fleet_command(session, clock, ids, Command.hold(), 2.0)
        for v, r in sorted(replies.items()):
            say(f"  vehicle {v}: {'OK' if r.ok else r.status.name} {r.message}")
        return 130
    finally:
        if watcher is not None:
            watcher.stop()
        closing = getattr(clock, "close", None)
        if closing is not None:
            closing()
        session.close()
        view.close()
    if args.json:
        print(json.dumps(_outcome_json(scenario, out, verdict, error), indent=2))
    elif out is not None:
        t_f = scenario.mission.t_f_s
        for v, t in sorted(out.arrival_s.items()):
            print(f"  vehicle {v}: arrived at mission time {t:.3f} s ({t - t_f:+.3f} s vs t_f)")
        ts = list(out.arrival_s.values())
        print(
            f"mission: arrival spread {(max(ts) - min(ts)) * 1000:.1f} ms, mean arrival "
            f"{math.fsum(ts) / len(ts) - t_f:+.3f} s vs t_f = {t_f:g} s"
        )
    return EXIT_OK if out is not None and not error else EXIT_FAIL
