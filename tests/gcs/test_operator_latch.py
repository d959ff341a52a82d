"""The operator always wins: an abort at any moment of a mission stops the sequencer, and no
automation takes the vehicles back (issue 11, item 1).

The one mission sequencer (:func:`~tcpf_gcs.gcs.mission.run_mission`) flies the paper fleet
from the ground in the lockstep harness (simulated time, in process: the same agents and
autopilots as SITL). A second ground station sends ABORT to every vehicle at a random moment of
one phase — arming, takeoff, flight to the start points, the start countdown, the flight, the
landing — ten times per phase (seeded). Every run: the sequencer stops with "aborted by the
operator at mission time X s" (unless it was already landing), every vehicle ends on the
ground, disarmed, and none is in OFFBOARD after the abort was accepted; further automation
commands are refused while the latch is set, and RELEASE clears it only on the ground.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from sim_vehicles.px4 import FlightMode
from tcpf_core.scenario import load_scenario
from tcpf_core.transport.wire import Command, CommandCode, LandedState, ReplyStatus
from tcpf_gcs.gcs.fleet_view import FleetView
from tcpf_gcs.gcs.mission import OperatorAbort, run_mission
from tcpf_gcs.lockstep import LockstepClock, LockstepHarness

PAPER = load_scenario(Path("scenarios/paper_5quad.toml"))
OPERATOR = 4242
RUNS_PER_PHASE = 10
PHASES: dict[str, tuple[str, float]] = {
    # phase: (the sequencer's step it falls in, the latest abort delay into that step, s)
    "arming": ("arm", 0.05),
    "takeoff": ("takeoff", 5.0),
    "prepare": ("prepare", 8.0),
    "start countdown": ("start", 1.9),
    "flight": ("fly", 20.0),
    "landing": ("land", 2.0),
}


@dataclass
class AbortRun:
    phase: str
    delay_s: float
    error: str = ""
    abort_at_s: float = math.nan
    offboard_after: list[tuple[int, float]] = field(default_factory=list)
    final: dict[int, tuple[bool, int]] = field(default_factory=dict)
    """Each vehicle's (armed, landed state) at the end."""


def fly_with_abort(phase: str, delay_s: float) -> AbortRun:
    """The paper mission from the ground, an ABORT ``delay_s`` into ``phase``."""
    step, _ = PHASES[phase]
    h = LockstepHarness(PAPER, on_ground=True)
    clock = LockstepClock(h)
    view = FleetView(h.bus, clock.monotonic)
    run = AbortRun(phase, delay_s)
    armed_at: list[float] = []  # when the step began (fleet time)
    aborted: list[bool] = []

    def progress(text: str) -> None:
        if text == step:
            armed_at.append(clock.monotonic())

    def after_round() -> None:
        t = clock.monotonic()
        if armed_at and not aborted and t >= armed_at[0] + delay_s:
            aborted.append(True)
            run.abort_at_s = t
            for vid in h.agents:  # a second ground station, as `tcpf-gcs abort` would
                h.bus.command(vid, Command.abort(), sender=OPERATOR)
        if aborted and t > run.abort_at_s + 0.1:  # the abort is accepted within a round
            for vid, v in h.vehicles.items():
                if v.autopilot.mode is FlightMode.OFFBOARD:
                    run.offboard_after.append((vid, t))

    clock.after_round = after_round
    try:
        run_mission(h.bus, PAPER, view, clock=clock, progress=progress, start_lead_s=2.0)
    except OperatorAbort as exc:
        run.error = str(exc)
    if not aborted:  # the mission ended before the moment chosen: abort now
        armed_at.append(clock.monotonic() - delay_s)
        after_round()

    def all_down() -> bool:
        return all(
            not v.autopilot.armed and v.autopilot.landed_state == LandedState.ON_GROUND
            for v in h.vehicles.values()
        )

    clock.stride = 1
    clock.wait_until(all_down, 90.0)
    run.final = {
        vid: (bool(v.autopilot.armed), int(v.autopilot.landed_state))
        for vid, v in h.vehicles.items()
    }
    h.close()
    return run


@pytest.mark.slow
@pytest.mark.parametrize("phase", list(PHASES))
def test_an_abort_at_any_moment_lands_every_vehicle_and_nothing_takes_it_back(phase: str) -> None:
    rng = random.Random(f"abort {phase}")
    for k in range(RUNS_PER_PHASE):
        delay = rng.uniform(0.0, PHASES[phase][1])
        run = fly_with_abort(phase, delay)
        where = f"{phase} run {k} (abort {delay:.2f} s into it)"
        if phase != "landing":
            assert run.error.startswith("aborted by the operator "), (where, run)
            if phase in ("flight",):
                assert run.error.startswith("aborted by the operator at mission time"), run.error
            assert f"ABORT by ground station {OPERATOR}" in run.error, (where, run.error)
        assert run.offboard_after == [], (where, run.offboard_after[:3])
        assert all(
            not armed and landed == LandedState.ON_GROUND for armed, landed in run.final.values()
        ), (where, run.final)


def _hovering_fleet() -> tuple[LockstepHarness, LockstepClock]:
    h = LockstepHarness(PAPER)
    return h, LockstepClock(h)


def _command_all(
    h: LockstepHarness, clock: LockstepClock, cmd: Callable[[], Command], sender: int = OPERATOR
) -> dict[int, object]:
    futures = {v: h.bus.command(v, cmd(), sender=sender) for v in h.agents}
    assert clock.wait_until(lambda: all(f.done() for f in futures.values()), 5.0)
    return {v: f.result() for v, f in futures.items()}


def test_the_latch_refuses_automation_and_spreads_to_every_agent() -> None:
    h, clock = _hovering_fleet()
    clock.sleep(1.0)
    # HOLD to vehicle 3 only: every agent learns the latch from its peers.
    f = h.bus.command(3, Command.hold(), sender=OPERATOR)
    assert clock.wait_until(f.done, 5.0) and f.result().ok
    clock.sleep(1.5)
    assert all(a.latched for a in h.agents.values())
    assert all(
        a.latch.code is CommandCode.HOLD and a.latch.vehicle_id == 3 for a in h.agents.values()
    )
    for make in (Command.arm, Command.prepare, lambda: Command.takeoff(5.0)):
        replies = _command_all(h, clock, make, sender=300)
        for vid, r in replies.items():
            assert r.status is ReplyStatus.REJECTED, (vid, r)
            assert "operator latch is set (HOLD by ground station 4242 to vehicle 3" in r.message
    # RELEASE only on the ground: refused in the air.
    replies = _command_all(h, clock, Command.release, sender=300)
    assert all(
        r.status is ReplyStatus.REJECTED and "not on the ground" in r.message
        for r in replies.values()
    )
    assert all(a.latched for a in h.agents.values())
    h.close()


def test_mission_run_releases_the_latch_on_the_ground_and_flies() -> None:
    h = LockstepHarness(PAPER, on_ground=True)
    clock = LockstepClock(h)
    view = FleetView(h.bus, clock.monotonic)
    clock.sleep(2.0)
    f = h.bus.command(2, Command.land(), sender=OPERATOR)  # an operator's LAND on the ground
    assert clock.wait_until(f.done, 5.0)
    clock.sleep(2.0)
    assert all(a.latched for a in h.agents.values())
    said: list[str] = []
    out = run_mission(
        h.bus, PAPER, view, clock=clock, progress=said.append, start_lead_s=2.0, land=False
    )
    assert any("operator latch (LAND by ground station 4242" in s and "released" in s for s in said)
    assert len(out.arrival_s) == 5
    assert max(out.arrival_s.values()) - min(out.arrival_s.values()) <= 0.05
    h.close()
