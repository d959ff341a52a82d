"""A restarted agent takes up the fleet's pace profile (GCS PACE changes it missed) when it
rejoins; without a peer's profile it keeps the scenario's; a running agent never adopts one.

The lockstep harness runs the real agents; "restarting" one is killing it (it ticks no more,
its vehicle's offboard-loss failsafe holds the vehicle) and starting a fresh one in its place.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tcpf_core.scenario import load_scenario
from tcpf_core.transport.wire import Command, Pace
from tcpf_gcs.agent.agent import Agent, Phase
from tcpf_gcs.lockstep import LockstepHarness

PAPER = load_scenario(Path("scenarios/paper_5quad.toml"))
VICTIM = 2
RATE, AT_S = 0.95, 4.0


def _running(drop_pace: bool = False) -> tuple[LockstepHarness, int]:
    """The paper fleet flying, mission time ≥ 3 s; ``drop_pace``: the bus carries no Pace
    (peers of a version without pace profiles)."""
    h = LockstepHarness(PAPER, None, physics_hz=200.0)
    if drop_pace:
        publish = h.bus.publish

        def no_pace(sender_id: int, body: object, **kw: float) -> None:
            if not isinstance(body, Pace):
                publish(sender_id, body, **kw)

        h.bus.publish = no_pace  # type: ignore[method-assign]
    assert all(r.ok for r in h.command_all(Command.prepare, 10.0).values())
    h.run_until(lambda: all(a.phase == Phase.READY for a in h.agents.values()), 30.0, "ready")
    t0 = h.clock.wall_ns() + 500_000_000
    assert all(r.ok for r in h.command_all(lambda: Command.start(t0), 2.0).values())
    h.run_until(lambda: _mission_s(h, t0) >= 3.0, 10.0, "mission time 3 s")
    return h, t0


def _mission_s(h: LockstepHarness, t0: int) -> float:
    return (h.clock.wall_ns() - t0) / 1e9


def _restart(h: LockstepHarness, t0: int, vid: int) -> Agent:
    """Kill ``vid``'s agent at mission time 6 s, start a fresh one 1.5 s later, and fly until
    it has rejoined."""
    h.run_until(lambda: _mission_s(h, t0) >= 6.0, 10.0, "mission time 6 s")
    h.kill_agent(vid)
    h.run_until(lambda: _mission_s(h, t0) >= 7.5, 10.0, "mission time 7.5 s")
    assert h.vehicles[vid].telemetry_view().flight_mode.name == "AUTO_LOITER"  # failsafe
    fresh = h.start_agent(vid)
    h.run_until(lambda: fresh.phase == Phase.RUNNING, 10.0, "the rejoin")
    return fresh


def _rejoin_text(h: LockstepHarness, vid: int) -> str:
    [text] = [e[4] for e in h.bus.events if e[1] == vid and "rejoined the mission" in e[4]]
    return text


def test_a_restarted_agent_takes_up_the_pace_change_it_missed() -> None:
    h, t0 = _running()
    try:
        replies = h.command_all(lambda: Command.pace(RATE, AT_S), 1.0)
        assert all(r.ok for r in replies.values()), replies
        fleet = h.agents[1].pace
        assert fleet != PAPER.mission.pace_profile  # the change replaced the scenario's 15.3 s
        fresh = _restart(h, t0, VICTIM)
        t_rejoin = _mission_s(h, t0)
        # It took up the fleet's profile as it rejoined, not later: its first rows fly RATE.
        assert fresh.pace == fleet
        assert fresh.pace_changes == 1 and fresh.pace_adopted_from is not None
        assert fresh.pace.rate(t_rejoin) == RATE
        assert "γ̇_d: the profile of vehicle" in _rejoin_text(h, VICTIM)
        # Without the PACE the scenario's γ̇_d would be 1.0 until 15.3 s, 0.9 after.
        h.run_until(lambda: _mission_s(h, t0) >= 16.0, 20.0, "mission time 16 s")
        for vid, a in h.agents.items():
            assert a.pace == fleet, vid
            assert a.pace.rate(_mission_s(h, t0)) == RATE
            assert a.pace_behind == 0, vid
        # On the one γ̇_d the law brings the fleet together: it arrives together.
        arrived = lambda: all(a.arrival_mission_s is not None for a in h.agents.values())  # noqa: E731
        h.run_until(arrived, 2 * PAPER.mission.t_f_s, "every arrival")
        times = [a.arrival_mission_s for a in h.agents.values()]
        assert max(times) - min(times) < 0.1, times  # type: ignore[operator]
        # The summary says where the profile came from.
        summary = fresh.summary()["pace"]
        assert summary["knots_rate"] == list(fleet.knots_rate)
        assert summary["adopted_from"] == fresh.pace_adopted_from
    finally:
        h.close()


def test_without_a_peer_profile_a_restarted_agent_keeps_the_scenarios() -> None:
    h, t0 = _running(drop_pace=True)
    try:
        assert all(r.ok for r in h.command_all(lambda: Command.pace(RATE, AT_S), 1.0).values())
        fresh = _restart(h, t0, VICTIM)
        assert fresh.pace == PAPER.mission.pace_profile
        assert fresh.pace_changes == 0 and fresh.pace_adopted_from is None
        assert fresh.pace.rate(_mission_s(h, t0)) == 1.0
        text = _rejoin_text(h, VICTIM)
        assert "the scenario's profile (no peer's pace profile heard in 2.5 s)" in text, text
        # It waited that long for one after it could have rejoined (samples, vehicle state).
        [t_rejoin] = [e[2] for e in h.bus.events if e[1] == VICTIM and "rejoined" in e[4]]
        assert 7.5 + 2.5 <= t_rejoin < 7.5 + 3.0
        assert all(a.pace.rate(_mission_s(h, t0)) == RATE for v, a in h.agents.items() if v != 2)
    finally:
        h.close()


def test_a_running_agent_reports_but_never_adopts_a_newer_profile() -> None:
    h, t0 = _running()
    try:
        others = [v for v in h.agents if v != 3]
        futures = {v: h.bus.command(v, Command.pace(RATE, AT_S)) for v in others}
        h.run_until(lambda: all(f.done() for f in futures.values()), 1.0, "the replies")
        assert all(f.result().ok for f in futures.values())
        h.run_until(lambda: _mission_s(h, t0) >= 8.0, 10.0, "mission time 8 s")
        lagging = h.agents[3]
        assert lagging.pace == PAPER.mission.pace_profile  # the GCS decides, not the peers
        assert lagging.pace_changes == 0
        assert lagging.pace_behind >= len(others)  # 1 Hz from each, once 2 s old
        warnings = [e[4] for e in h.bus.events if e[1] == 3 and "newer pace profile" in e[4]]
        assert len(warnings) == 1, warnings  # once per profile, not per peer or per second
        assert all(h.agents[v].pace_behind == 0 for v in others)
    finally:
        h.close()


def test_a_pace_before_mission_time_zero_applies_from_zero() -> None:
    h = LockstepHarness(PAPER, None, physics_hz=200.0)
    try:
        replies = h.command_all(lambda: Command.pace(RATE, -3.0), 1.0)
        assert all(r.ok for r in replies.values()), replies
        for a in h.agents.values():
            assert a.pace.knots_t_s[0] == 0.0 and a.pace.rate(0.0) == RATE
            # ... and makes a valid Pace message (the first knot at 0 s)
            Pace(a.pace.knots_t_s, a.pace.knots_rate, a.pace_changes, a.pace_changed_utc_ns)
            assert a.pace_changes == 1 and a.pace_changed_utc_ns == h.clock.wall_ns()
    finally:
        h.close()


@pytest.mark.parametrize("n", [1, 3])
def test_a_long_profile_goes_out_as_its_recent_knots(n: int) -> None:
    prof = PAPER.mission.pace_profile
    for k in range(n * 100):
        prof = prof.with_change(0.1 * k, 1.0 + 0.001 * (k % 7))
    tail = prof.tail(255)
    assert len(tail.knots_t_s) <= 255 and tail.knots_t_s[0] == 0.0
    first_kept = tail.knots_t_s[1] if tail is not prof else 0.0
    for t in [first_kept + 0.013 * i for i in range(2000)]:
        assert tail.rate(t) == prof.rate(t)
    Pace(tail.knots_t_s, tail.knots_rate)  # a valid message
