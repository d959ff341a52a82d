"""Mission sequencing over Zenoh: arm → takeoff → prepare → start → arrival → land.

:func:`run_mission` is what ``tcpf-gcs mission run`` and ``make demo`` do. Every step sends a
command to every vehicle and checks every reply (a refusal names the vehicle and stops the
mission), then waits, with a bound, for the fleet's telemetry to show the step done.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from tcpf_core.clock import SystemClock, WaitClock
from tcpf_core.scenario import Scenario
from tcpf_core.transport.wire import (
    OPERATOR_CODES,
    AgentPhase,
    Command,
    CommandCode,
    EventLevel,
    LandedState,
    Reply,
    ReplyStatus,
)
from tcpf_gcs.gcs.fleet_view import FleetView, VehicleSnapshot
from tcpf_gcs.gcs.pacing import GammaSample, OnTimePacer

__all__ = [
    "MissionError",
    "MissionOutcome",
    "OperatorAbort",
    "fleet_command",
    "run_mission",
    "start_points_enu",
]

Progress = Callable[[str], None]


class MissionError(RuntimeError):
    """A mission step failed; the message names the vehicles and what they said."""


class OperatorAbort(MissionError):
    """An operator's HOLD, LAND, RTL or ABORT (from any ground station) set the fleet's latch
    while the mission was under way: the sequencer stopped and commands nothing more."""


class _LatchGuard:
    """The sequencer's clock: the fleet's, with the operator latch checked at every look at
    the fleet (each poll or tick of a wait) until the sequencer itself lands or holds."""

    def __init__(self, clock: WaitClock, view: FleetView, ids: list[int]) -> None:
        self.clock = clock
        self.view = view
        self.ids = ids
        self.active = True
        self.step = "preflight"
        self.query_slack_s = float(getattr(clock, "query_slack_s", 0.0))

    def check(self) -> None:
        if not self.active:
            return
        latched = {v: c for v, c in self.view.latched().items() if v in self.ids}
        if not latched:
            return
        latch = self.view.latch()
        snap = self.view.snapshot()
        times = [snap[v].mission_time_s for v in self.ids if v in snap]
        mt = (
            latch.mission_time_s
            if latch is not None and latch.is_set and not math.isnan(latch.mission_time_s)
            else max((t for t in times if not math.isnan(t)), default=math.nan)
        )
        when = (
            f"during {self.step}, before mission time 0"
            if math.isnan(mt)
            else f"at mission time {mt:.2f} s"
        )
        who = (
            latch.describe()
            if latch is not None and latch.is_set
            else ", ".join(
                f"vehicle {v}: {CommandCode(c).name}" for v, c in sorted(latched.items())
            )
        )
        raise OperatorAbort(f"aborted by the operator {when} ({who})")

    def monotonic(self) -> float:
        return self.clock.monotonic()

    def wall_ns(self) -> int:
        return self.clock.wall_ns()

    def sleep_until(self, t_monotonic_s: float) -> None:
        self.wait_until(lambda: False, t_monotonic_s - self.monotonic())

    def wait_until(self, done: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
        def checked() -> bool:
            self.check()
            return done()

        return self.clock.wait_until(checked, timeout_s, poll_s)

    def sleep(self, duration_s: float) -> None:
        self.wait_until(lambda: False, duration_s)


@dataclass
class MissionOutcome:
    """What :func:`run_mission` observed."""

    t0_utc_ns: int = 0
    arrival_s: dict[int, float] = field(default_factory=dict)
    """Mission time at which each vehicle's γ reached t_f, interpolated between the last
    telemetry before and the first after (the agents' own logs have the exact instants)."""
    steps_s: dict[str, float] = field(default_factory=dict)
    """Wall time of each step."""
    pace_changes: list[tuple[float, float]] = field(default_factory=list)
    """(mission time, γ̇_d) of each on-time pace change sent."""


def start_points_enu(scenario: Scenario) -> dict[int, tuple[float, float, float]]:
    """p_d(0) + initial offset of every vehicle (where PREPARE flies it)."""
    out = {}
    for v in scenario.vehicles:
        p0 = scenario.trajectory(v.id).control_points_enu_m[0]
        off = v.initial_offset_enu_m
        out[v.id] = (p0[0] + off[0], p0[1] + off[1], p0[2] + off[2])
    return out


def _check(replies: dict[int, Reply], step: str) -> None:
    bad = {v: r for v, r in replies.items() if not r.ok}
    if bad:
        detail = "; ".join(f"{r.status.name}: {r.message}" for r in bad.values())
        raise MissionError(f"{step} failed for vehicle(s) {sorted(bad)}: {detail}")


def _wait(
    clock: WaitClock,
    view: FleetView,
    ids: list[int],
    ok: Callable[[Any], bool],
    timeout_s: float,
    what: str,
    poll_s: float = 0.05,
) -> None:
    pending: list[int] = []

    def done() -> bool:
        snap = view.snapshot()
        pending[:] = [v for v in ids if v not in snap or not ok(snap[v].telemetry)]
        return not pending

    if not clock.wait_until(done, timeout_s, poll_s):
        raise MissionError(f"{what}: vehicle(s) {pending} not there after {timeout_s:.0f} s")


def fleet_command(
    session: Any, clock: WaitClock, ids: list[int], cmd: Command, timeout_s: float
) -> dict[int, Reply]:
    """Send ``cmd`` to ``ids`` and wait for the replies on ``clock`` (on the fleet clock the
    wait is ticks of the fleet: a ground station that blocked would stop the fleet's time)."""
    slack = float(getattr(clock, "query_slack_s", 0.0))
    fut = session.command_async(ids, cmd, timeout_s=timeout_s + slack)
    if clock.wait_until(fut.done, timeout_s + (1.0 if slack else 0.5), poll_s=0.01):
        replies: dict[int, Reply] = fut.result()
        return replies
    what = cmd.describe()
    return {
        v: Reply(
            ReplyStatus.TIMEOUT,
            cmd.code,
            f"vehicle {v}: no answer to {what} within {timeout_s:g} s",
        )
        for v in ids
    }


def run_mission(
    session: Any,
    scenario: Scenario,
    view: FleetView,
    *,
    progress: Progress = lambda _msg: None,
    start_lead_s: float = 2.0,
    land: bool = True,
    hold_after_s: float = 1.0,
    takeoff_alt_m: float = 5.0,
    fly_for_s: float | None = None,
    clock: WaitClock | None = None,
    pacer: OnTimePacer | None = None,
    watch_until_s: float | None = None,
    settle_m: float | None = 0.05,
    settle_m_s: float = 0.05,
    settle_timeout_s: float = 30.0,
) -> MissionOutcome:
    """Fly ``scenario`` with the agents reachable through ``session``.

    The vehicles take off to ``takeoff_alt_m`` (AUTO.TAKEOFF at PX4's slow takeoff speed),
    then PREPARE flies each in OFFBOARD to its start point; mission time 0 is announced
    ``start_lead_s`` ahead. With a ``pacer`` (on-time mode), its pace changes are sent to
    every vehicle during the flight (a refused change is reported, the mission goes on).
    ``clock`` is the fleet's (default the wall clock): every wait and mission time 0 are in
    its time. After PREPARE, mission time 0 is announced only once every vehicle has settled
    within ``settle_m`` and ``settle_m_s`` of its start point (None: as soon as all are READY),
    for at most ``settle_timeout_s`` (then with a warning). ``fly_for_s``: HOLD at that mission
    time, arrived or not; ``watch_until_s``: stop watching then, commanding nothing (the
    arrivals so far are in the outcome).

    The operator always wins: before anything, an operator latch (:class:`~tcpf_core.
    transport.wire.Latch`) is released if every vehicle is on the ground, else the mission is
    refused; from then on, an operator's HOLD, LAND, RTL or ABORT from any ground station stops
    the sequence at once (:class:`OperatorAbort`) and nothing more is commanded. A fleet that is
    already airborne (the lockstep harness) is not armed nor taken off.

    Raises
    ------
    OperatorAbort
        "aborted by the operator at mission time X s (...)": the latch was set during the
        mission.
    MissionError
        When a vehicle refuses a step or does not complete it in time (the fleet is then
        commanded to HOLD, so nothing keeps flying a half-started mission).
    """
    ids = list(scenario.vehicle_ids)
    out = MissionOutcome()
    t_f = scenario.mission.t_f_s
    guard = _LatchGuard(clock if clock is not None else SystemClock(), view, ids)
    clk: WaitClock = guard

    def command(cmd: Command, timeout_s: float) -> dict[int, Reply]:
        if cmd.code in OPERATOR_CODES:
            guard.active = False  # what follows latches the fleet by the sequencer's own hand
        return fleet_command(session, clk, ids, cmd, timeout_s)

    def preflight() -> bool:
        """Every vehicle heard; an operator latch released if every vehicle is on the
        ground (else refused); True if the fleet is already airborne (lockstep: no arm, no
        takeoff)."""
        guard.active = False
        _wait(clk, view, ids, lambda _t: True, 10.0, "telemetry")
        snap = view.snapshot()
        latched = sorted(v for v in ids if snap[v].telemetry.latch)
        if latched:
            latch = view.latch()
            what = latch.describe() if latch is not None and latch.is_set else "set"
            up = sorted(
                v
                for v in ids
                if snap[v].telemetry.armed
                or snap[v].telemetry.landed_state != LandedState.ON_GROUND
            )
            if up:
                raise MissionError(
                    f"the operator latch is set ({what}) and vehicle(s) {up} are not on the "
                    "ground: land them, then fly again"
                )
            _check(command(Command.release(), 3.0), "RELEASE")
            view.record(EventLevel.INFO, f"GCS: operator latch ({what}) released by mission run")
            progress(f"operator latch ({what}) released: every vehicle is on the ground")
            _wait(clk, view, ids, lambda t: t.latch == 0, 5.0, "operator latch released")
        guard.active = True
        return all(
            snap[v].telemetry.armed and snap[v].telemetry.landed_state == LandedState.IN_AIR
            for v in ids
        )

    def step(name: str, fn: Callable[[], None]) -> None:
        t = time.monotonic()
        guard.step = name
        progress(name)
        view.record(EventLevel.INFO, f"GCS: {name}")
        fn()
        out.steps_s[name] = time.monotonic() - t

    def arm() -> None:
        _check(command(Command.arm(), 3.0), "ARM")

    def takeoff() -> None:
        alt = takeoff_alt_m
        _check(command(Command.takeoff(alt), 3.0), "TAKEOFF")
        _wait(
            clk,
            view,
            ids,
            lambda t: (
                t.landed_state == LandedState.IN_AIR
                and abs(t.velocity_enu_m_s[2]) < 0.3
                and t.position_enu_m[2] > 0.8 * alt
            ),
            60.0,
            f"takeoff to {alt:g} m",
        )

    def prepare() -> None:
        _check(command(Command.prepare(), 6.0), "PREPARE")
        _wait(clk, view, ids, lambda t: t.phase == AgentPhase.READY, 90.0, "at the start points")
        if settle_m is None:
            return
        # READY is "within a metre and slower than 0.5 m/s": hold until the fleet has settled
        # at the start points, so that mission time 0 starts from the scenario's initial state
        # (its offsets), not from wherever the approach happens to be.
        starts = start_points_enu(scenario)

        def settled(v: int, t: Any) -> bool:
            return (
                math.dist(t.position_enu_m, starts[v]) <= settle_m
                and math.hypot(*t.velocity_enu_m_s) <= settle_m_s
            )

        pending: list[int] = []

        def done() -> bool:
            snap = view.snapshot()
            pending[:] = [v for v in ids if v not in snap or not settled(v, snap[v].telemetry)]
            return not pending

        if not clk.wait_until(done, settle_timeout_s):
            text = (
                f"vehicle(s) {pending} not settled within {settle_m:g} m and {settle_m_s:g} m/s "
                f"of their start points after {settle_timeout_s:g} s: starting anyway"
            )
            view.record(EventLevel.WARNING, f"GCS: {text}")
            progress(text)

    def start() -> None:
        out.t0_utc_ns = clk.wall_ns() + round(start_lead_s * 1e9)
        _check(command(Command.start(out.t0_utc_ns), 2.0), "START")

    def fly() -> None:
        before: dict[int, tuple[float, float]] = {}  # last (mission time, γ) with γ < t_f
        last_report = -math.inf

        def finished() -> bool:
            nonlocal last_report
            snap = view.snapshot()
            for v in ids:
                s = snap.get(v)
                if (
                    s is None
                    or v in out.arrival_s
                    or math.isnan(s.mission_time_s)
                    or math.isnan(s.telemetry.gamma)
                ):
                    continue
                t, g = s.mission_time_s, s.telemetry.gamma
                if g < t_f:
                    before[v] = (t, g)
                elif v in before:
                    t0, g0 = before[v]
                    out.arrival_s[v] = t0 + (t_f - g0) * (t - t0) / (g - g0) if g > g0 else t
                else:
                    out.arrival_s[v] = t
            if len(out.arrival_s) == len(ids):
                return True
            gone = sorted(
                v
                for v in ids
                if v not in out.arrival_s
                and (s := snap.get(v)) is not None
                and s.telemetry.phase == AgentPhase.HANDED_OVER
            )
            if gone:  # it will never arrive: do not wait for the deadline
                raise MissionError(
                    f"vehicle(s) {gone} left the mission before arriving (handed over to the "
                    "autopilot: a mode change, a failsafe or a command of another ground station)"
                )
            stop_at = fly_for_s if fly_for_s is not None else watch_until_s
            if stop_at is not None:
                now_mt = max((snap[v].mission_time_s for v in ids if v in snap), default=-1.0)
                if now_mt >= stop_at:
                    return True
            if pacer is not None:
                pace(snap)
            # γ_i − t_i removes the skew between snapshots taken at different instants.
            lag = [
                snap[v].telemetry.gamma - snap[v].mission_time_s
                for v in ids
                if v in snap and not math.isnan(snap[v].telemetry.gamma)
            ]
            mt = max((snap[v].mission_time_s for v in ids if v in snap), default=math.nan)
            if lag and not math.isnan(mt) and mt - last_report >= 2.0:
                last_report = mt
                progress(
                    f"mission time {mt:5.1f} s: coordination error "
                    f"max|γ_i − γ_j| ≈ {(max(lag) - min(lag)) * 1000:.1f} ms"
                )
            return False

        if not clk.wait_until(finished, start_lead_s + 2.5 * t_f, poll_s=0.02):
            missing = sorted(set(ids) - set(out.arrival_s))
            raise MissionError(f"vehicle(s) {missing} did not arrive in time")

    def pace(snap: dict[int, VehicleSnapshot]) -> None:
        assert pacer is not None
        now = view.now_s()
        flying = [
            s
            for v in ids
            if (s := snap.get(v)) is not None
            and s.telemetry.phase in (AgentPhase.RUNNING, AgentPhase.ARRIVED)
        ]
        samples = [
            GammaSample(s.mission_time_s, s.telemetry.gamma, s.telemetry.gamma_dot) for s in flying
        ]
        mt = max((s.mission_time_s + (now - s.received_s) for s in flying), default=math.nan)
        decision = pacer.update(samples, mt)
        if decision is None:
            return
        cmd = Command.pace(decision.rate, decision.at_mission_time_s)
        replies = command(cmd, 1.0)
        bad = sorted(v for v, r in replies.items() if not r.ok)
        text = f"on time: γ̇_d = {decision.rate:.3f} from t = {decision.at_mission_time_s:.2f} s"
        if bad:
            detail = "; ".join(replies[v].message for v in bad)
            text += f" (refused by vehicle(s) {bad}: {detail})"
            view.record(EventLevel.WARNING, f"GCS: {text}")
        out.pace_changes.append((decision.at_mission_time_s, decision.rate))
        progress(text)

    try:
        if preflight():
            progress("already airborne: no arm, no takeoff")
        else:
            step("arm", arm)
            step("takeoff", takeoff)
        step("prepare", prepare)
        step("start", start)
        step("fly", fly)
        if fly_for_s is not None:
            _check(command(Command.hold(), 3.0), "HOLD")
            return out
        clk.sleep(hold_after_s)
        if land:
            step("land", lambda: _check(command(Command.land(), 3.0), "LAND"))
    except OperatorAbort as exc:
        view.record(EventLevel.WARNING, f"GCS: {exc}")  # the operator has the fleet
        raise
    except MissionError as exc:
        view.record(EventLevel.ERROR, f"GCS: {exc}")
        command(Command.hold(), 2.0)
        raise
    return out
