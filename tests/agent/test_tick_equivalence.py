"""The agent tick's fast paths against the straightforward computations they replace.

Each fast path of ``Agent.tick`` is checked against its reference on generated inputs:

* the RK4 step of the law with the stage-independent terms hoisted (``Coordinator._rk4``)
  against the plain step through ``coordination_accel`` (``Coordinator._rk4_reference``):
  the same floats, bit for bit;
* γ̇_d's flat pieces (``PaceProfile.flat_until``), the neighbours used in the last advance
  (``Coordinator.last_used``), the schedule's per-slot tables (``Schedule.neighbours_at``,
  ``is_active``) and ᾱ on floats (``alpha_bar_vec3``) against their definitions;
* the log row written from a tuple with the setpoint columns formatted once per setpoint
  (``Agent._row_head`` + ``FlightLog.write_fast``) against ``FlightRow`` + ``FlightLog.write``:
  the same text;
* the direct link's state read from the vehicle's attributes against the one built from its
  telemetry view;
* the per-vehicle schedule table (``ScheduleTable``) against the schedule's own lookups, the
  integration loop (``Coordinator.advance``) against ``_advance_reference``, the link
  emulator's undelayed samples kept as tuples against the emulator that built a
  ``NeighbourSample`` per sample, and the position setpoint built straight from the trajectory
  sample (``position_setpoint_from_trajectory``) against ``position_setpoint`` of a
  ``Reference``: the same floats, counters and objects;

and, end to end, a lockstep flight with every fast path against the same flight with every
reference path swapped back in: the flight logs agree to 1e-9 in every numeric column and
exactly in the others. (``tests/trajectories/test_scalar_evaluation.py`` covers the scalar
trajectory evaluator.)
"""

from __future__ import annotations

import csv
import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tcpf_core.coordination import Gains, PaceProfile, alpha_bar, alpha_bar_vec3
from tcpf_core.scenario import load_scenario
from tcpf_core.setpoints import AttitudeTarget, PositionTarget
from tcpf_core.topology import Schedule
from tcpf_core.trajectories.trajectory import Trajectory
from tcpf_core.transport.wire import Command
from tcpf_gcs.agent import flightlog, pathfollow
from tcpf_gcs.agent.agent import Agent, Phase
from tcpf_gcs.agent.coordinator import (
    Coordinator,
    LinkEmulator,
    LinkSettings,
    NeighbourSample,
    ScheduleTable,
)
from tcpf_gcs.agent.flightlog import FlightLog
from tcpf_gcs.agent.link import VehicleState
from tcpf_gcs.lockstep import LockstepHarness, run_lockstep
from tcpf_gcs.lockstep.direct_link import DirectLink

PAPER = load_scenario("scenarios/paper_5quad.toml")

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
small = st.floats(-5.0, 5.0, allow_nan=False, allow_infinity=False)


@st.composite
def pace_profiles(draw: st.DrawFn) -> PaceProfile:
    """Steps and ramps at random times, as ``[[mission.pace]]`` and PACE commands build them."""
    changes = [(0.0, draw(st.floats(0.2, 2.0)), 0.0)]
    at = 0.0
    for _ in range(draw(st.integers(0, 4))):
        at += draw(st.floats(0.0, 5.0))
        ramp = draw(st.sampled_from([0.0, 0.0, draw(st.floats(0.0, 3.0))]))
        changes.append((at, draw(st.sampled_from([1.0, draw(st.floats(0.2, 2.0))])), ramp))
        at += ramp
    return PaceProfile.from_changes(changes)


# ------------------------------------------------------------------------------ the law


@settings(max_examples=400, deadline=None)
@given(
    gains=st.builds(Gains, st.floats(0.0, 10.0), st.floats(0.1, 10.0), st.floats(0.1, 20.0)),
    pace=pace_profiles(),
    gamma=finite,
    gamma_dot=small,
    alpha=small,
    t0=st.floats(0.0, 25.0),
    h=st.floats(1e-9, 0.02),
    nbrs=st.lists(st.tuples(finite, small, st.floats(0.0, 25.0)), max_size=4),
    steps=st.integers(1, 3),
)
def test_rk4_step_is_the_reference_step_bit_for_bit(
    gains, pace, gamma, gamma_dot, alpha, t0, h, nbrs, steps
) -> None:
    def coordinator() -> Coordinator:
        return Coordinator(1, _schedule_of([[(1, 2)]]), gains, pace, gamma, gamma_dot)

    fast, ref = coordinator(), coordinator()
    t = t0
    for _ in range(steps):  # consecutive steps: the flat piece of γ̇_d is remembered
        fast._rk4(t, t + h, alpha, nbrs)
        ref._rk4_reference(t, t + h, alpha, nbrs)
        t += h
        assert (fast.gamma, fast.gamma_dot, fast.gamma_ddot) == (
            ref.gamma,
            ref.gamma_dot,
            ref.gamma_ddot,
        ) or _same_nan(fast, ref)


def _same_nan(a: Coordinator, b: Coordinator) -> bool:
    va, vb = (a.gamma, a.gamma_dot, a.gamma_ddot), (b.gamma, b.gamma_dot, b.gamma_ddot)
    return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(va, vb, strict=True))


@settings(max_examples=300, deadline=None)
@given(pace=pace_profiles(), t=st.floats(-1.0, 30.0), fracs=st.lists(st.floats(0, 1), max_size=8))
def test_flat_until_is_a_piece_of_exactly_constant_rate(pace, t, fracs) -> None:
    until = pace.flat_until(t)
    assert until >= t
    end = min(until, t + 100.0)
    r = pace.rate(t)
    for f in fracs:
        tau = t + f * (end - t)
        if tau < until:
            assert pace.rate(tau) == r


def test_flat_until_on_the_paper_pace() -> None:
    pace = PAPER.mission.pace_profile
    assert pace.flat_until(3.0) == pytest.approx(15.3)
    assert pace.flat_until(16.0) == math.inf


# ------------------------------------------------------------------------------ schedule


@st.composite
def schedules(draw: st.DrawFn) -> Schedule:
    ids = [1, 2, 3, 4]
    pairs = [(i, j) for i in ids for j in ids if i != j]
    edge_sets = st.lists(st.sampled_from(pairs), unique=True, max_size=5)
    slots = [
        (draw(edge_sets), Fraction(draw(st.integers(1, 40)), 100))
        for _ in range(draw(st.integers(1, 4)))
    ]
    if draw(st.booleans()):
        return Schedule.from_edge_lists(ids, slots)
    return Schedule.from_edge_lists(ids, slots, periodic=False, tail=draw(edge_sets))


def _schedule_of(slots: list[list[tuple[int, int]]]) -> Schedule:
    return Schedule.from_edge_lists([1, 2, 3], [(edges, "0.03") for edges in slots])


@settings(max_examples=200, deadline=None)
@given(
    schedule=schedules(),
    times=st.lists(
        st.one_of(st.floats(0.0, 5.0), st.fractions(0, 5, max_denominator=1000)),
        min_size=1,
        max_size=10,
    ),
)
def test_per_slot_tables_match_the_graph_at_that_time(schedule, times) -> None:
    for t in times:
        g = schedule.graph_at(t)
        for i in schedule.vehicle_ids:
            assert schedule.neighbours_at(i, t) == g.neighbours(i)
            for j in schedule.vehicle_ids:
                assert schedule.is_active(i, j, t) == ((i, j) in g.edges)


@settings(max_examples=150, deadline=None)
@given(
    schedule=schedules(),
    samples=st.lists(
        st.tuples(st.sampled_from([1, 2, 3, 4]), st.floats(0.0, 3.0)), min_size=1, max_size=12
    ),
    ends=st.lists(st.floats(0.0, 0.05), min_size=1, max_size=12),
)
def test_last_used_is_neighbours_used_since_the_advance_started(schedule, samples, ends) -> None:
    c = Coordinator(
        2, schedule, Gains(3.75, 4.82, 12.0), PaceProfile.constant(), 0.0, 1.0, stale_timeout_s=0.2
    )
    t = 0.0
    for k, dt in enumerate(ends):
        sender, sent = samples[k % len(samples)]
        if sender != 2:
            c.receive([NeighbourSample(sender, sent, 1.0, min(sent, t), t)])
        t_before = c.t_s
        t += dt
        c.advance(t, 0.0)
        assert c.last_used == c.neighbours_used_since(t_before)


def _near_switches(schedule: Schedule, times: list[float]) -> list[float]:
    """``times`` and, for each, the switches around it ± a few ulps and ± 1e-9 s (the
    tolerance of ``next_switch_after_s``): where a table could disagree with the schedule."""
    out = list(times)
    for t in times:
        if t < 0:
            continue
        sw = schedule.next_switch_after_s(t)
        if math.isfinite(sw):
            for d in (0.0, 5e-16, -5e-16, 1e-9, -1e-9, 1.1e-9, -1.1e-9, 1e-6, -1e-6):
                out.append(max(0.0, sw + d))
    return out


@settings(max_examples=100, deadline=None)
@given(
    schedule=schedules(),
    times=st.lists(st.floats(-1.0, 5.0), min_size=1, max_size=8),
    exact=st.lists(st.fractions(0, 5, max_denominator=1000), max_size=3),
)
def test_schedule_table_is_the_schedule(schedule, times, exact) -> None:
    for me in schedule.vehicle_ids:
        table = ScheduleTable(schedule, me)
        for t in [*_near_switches(schedule, times), *exact]:
            assert table.switch_after(float(t)) == schedule.next_switch_after_s(float(t))
            if t < 0:
                with pytest.raises(ValueError):
                    table.slot(t)
                continue
            k = schedule.slot_index_at(t)
            assert table.slot(t) == (-1 if k is None else k)
            assert table.rows[table.slot(t)] == schedule.neighbours_at(me, t)
            for j in schedule.vehicle_ids:
                assert (j in table.active[table.slot(t)]) == schedule.is_active(me, j, t)


def _coordinator_state(c: Coordinator, stats) -> tuple:
    return (
        c.gamma,
        c.gamma_dot,
        c.gamma_ddot,
        c.t_s,
        c.last_used,
        dict(c.used_at),
        {j: (s.stale, s.used, list(s.age_at_use_s)) for j, s in stats.items()},
    )


@settings(max_examples=120, deadline=None)
@given(
    schedule=schedules(),
    samples=st.lists(
        st.tuples(st.sampled_from([1, 2, 3, 4]), st.floats(0.0, 3.0), small),
        min_size=1,
        max_size=12,
    ),
    ends=st.lists(
        st.one_of(st.floats(0.0, 0.05), st.sampled_from([0.0, 1e-13, 1e-9, 0.01])),
        min_size=1,
        max_size=12,
    ),
    on_switch=st.booleans(),
    extrapolate=st.booleans(),
)
def test_advance_is_the_reference_loop(schedule, samples, ends, on_switch, extrapolate) -> None:
    def make() -> tuple[Coordinator, LinkEmulator]:
        em = LinkEmulator(2, schedule)
        c = Coordinator(
            2,
            schedule,
            Gains(3.75, 4.82, 12.0),
            PaceProfile.from_changes([(0.0, 1.0, 0.0), (0.2, 0.9, 0.0)]),
            0.0,
            1.0,
            stale_timeout_s=0.2,
            extrapolate=extrapolate,
            max_step_s=0.01,
        )
        return c, em

    (fast, em_f), (ref, em_r) = make(), make()
    t = 0.0
    for k, dt in enumerate(ends):
        sender, sent, rate = samples[k % len(samples)]
        if sender != 2:
            s = NeighbourSample(sender, sent, rate, min(sent, t), t)
            fast.receive([s])
            ref.receive([s])
        t += dt
        if on_switch and t > 0:  # end exactly at (or a rounding away from) a switch
            t = schedule.next_switch_after_s(t)
            if not math.isfinite(t):
                break
        fast.advance(t, 0.1 * k, em_f.stats)
        ref._advance_reference(t, 0.1 * k, em_r.stats)
        assert _coordinator_state(fast, em_f.stats) == _coordinator_state(ref, em_r.stats)


class _ReferenceEmulator(LinkEmulator):
    """The emulator as it was: a NeighbourSample per offered sample, undelayed ones kept as
    samples, every delivery decided through ``Schedule.is_active``."""

    def offer(self, sender, gamma, gamma_dot, sent_mission_s, arrived_mission_s) -> None:
        stats = self.stats.get(sender)
        if stats is None:
            return
        stats.received += 1
        stats.latency_s.append(arrived_mission_s - sent_mission_s)
        cfg = self.settings_for(sender)
        delay = cfg.delay_s
        if cfg.jitter_s > 0.0:
            delay += max(0.0, self._rng_for(sender).gauss(0.0, cfg.jitter_s))
        sample = NeighbourSample(
            sender, gamma, gamma_dot, sent_mission_s, arrived_mission_s + delay
        )
        if delay == 0.0:
            self._ready.append(sample)
            return
        self._order += 1
        import heapq

        heapq.heappush(self._pending, (sample.delivered_mission_s, self._order, sample))

    def deliver(self, now_mission_s: float) -> list[NeighbourSample]:
        import heapq

        due = self._ready
        self._ready = []
        while self._pending and self._pending[0][0] <= now_mission_s:
            due.append(heapq.heappop(self._pending)[2])
        out = []
        for s in due:
            stats = self.stats[s.sender]
            t = s.delivered_mission_s
            if t < 0.0 or not self.schedule.is_active(self.me, s.sender, t):
                stats.dropped_by_schedule += 1
                continue
            loss = self.settings_for(s.sender).loss
            if loss > 0.0 and self._rng_for(s.sender).random() < loss:
                stats.dropped_by_loss += 1
                continue
            out.append(s)
        return out


link_settings = st.builds(
    LinkSettings,
    st.sampled_from([0.0, 0.0, 0.3]),
    st.sampled_from([0.0, 0.0, 0.004, 0.03]),
    st.sampled_from([0.0, 0.0, 0.002]),
)


@settings(max_examples=150, deadline=None)
@given(
    default=link_settings,
    per_link=st.dictionaries(st.sampled_from([1, 3, 4]), link_settings, max_size=2),
    arrivals=st.lists(
        st.tuples(st.sampled_from([1, 2, 3, 4]), st.floats(0.0, 0.02)), min_size=1, max_size=40
    ),
    deliver_every=st.integers(1, 4),
)
def test_emulator_decides_as_the_reference(default, per_link, arrivals, deliver_every) -> None:
    schedule = PAPER.schedule
    kw = {"default": default, "settings": per_link, "seed": 7}
    fast, ref = LinkEmulator(3, schedule, **kw), _ReferenceEmulator(3, schedule, **kw)
    t = 0.0
    for k, (sender, dt) in enumerate(arrivals):
        t += dt
        for em in (fast, ref):
            em.offer(sender, 0.5 * k, 1.0, max(0.0, t - 0.004), t)
        if k % deliver_every == 0:
            assert fast.deliver(t) == ref.deliver(t)
    assert fast.deliver(t + 1.0) == ref.deliver(t + 1.0)
    for j in fast.stats:
        a, b = fast.stats[j], ref.stats[j]
        assert (a.received, a.dropped_by_schedule, a.dropped_by_loss) == (
            b.received,
            b.dropped_by_schedule,
            b.dropped_by_loss,
        )
        assert list(a.latency_s) == list(b.latency_s)


# ------------------------------------------------------------------------------ setpoints


@settings(max_examples=150, deadline=None)
@given(
    p=st.tuples(finite, finite, finite),
    v=st.tuples(small, small, small),
    a=st.tuples(small, small, small),
    gd=small,
    gdd=small,
    yaw=small,
    limit=st.sampled_from([math.inf, 8.0, 0.5]),
)
def test_position_setpoint_from_trajectory_is_position_setpoint(
    p, v, a, gd, gdd, yaw, limit
) -> None:
    fast = pathfollow.position_setpoint_from_trajectory(p, v, a, gd, gdd, yaw, limit)
    ref = pathfollow.position_setpoint(
        pathfollow.reference_from_trajectory(p, v, a, gd, gdd, yaw, max_accel_m_s2=limit)
    )
    assert fast == ref


# ------------------------------------------------------------------------------ ᾱ


@settings(max_examples=300, deadline=None)
@given(v=st.tuples(finite, finite, finite), e=st.tuples(finite, finite, finite))
def test_alpha_bar_on_floats_is_alpha_bar(v, e) -> None:
    fast = alpha_bar_vec3(v, e, 12.0)
    assert fast == alpha_bar(np.array(v), np.array(e), 12.0)
    batch = alpha_bar(np.array([v, v]), np.array([e, e]), 12.0)
    assert np.allclose(batch, fast, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------------ log rows


@pytest.fixture(scope="module")
def harness(tmp_path_factory: pytest.TempPathFactory) -> LockstepHarness:
    return LockstepHarness(PAPER, tmp_path_factory.mktemp("rows"))


opt3 = st.one_of(st.none(), st.tuples(finite, finite, finite))
maybe_nan = st.one_of(finite, st.just(math.nan), st.sampled_from([0.0, -0.0, math.inf]))
setpoints = st.one_of(
    st.none(),
    st.builds(PositionTarget, opt3, opt3, opt3, st.one_of(st.none(), small)),
    st.builds(
        AttitudeTarget,
        st.floats(0.0, 1.0),
        st.none(),
        opt3,
    ),
)


@settings(max_examples=300, deadline=None)
@given(
    phase=st.sampled_from(list(Phase)),
    running=st.booleans(),
    with_state=st.booleans(),
    mode=st.sampled_from(["OFFBOARD", "AUTO.LOITER", "GUIDED", "A,B", ""]),
    armed=st.booleans(),
    link_ok=st.booleans(),
    now=st.floats(0.0, 1e4),
    mission_t=st.one_of(st.just(math.nan), st.floats(0.0, 40.0)),
    values=st.lists(maybe_nan, min_size=18, max_size=18),
    used=st.lists(st.integers(1, 20), unique=True, max_size=3).map(lambda x: tuple(sorted(x))),
    sps=st.lists(setpoints, min_size=1, max_size=3),
)
def test_row_head_writes_the_row_text(
    harness, phase, running, with_state, mode, armed, link_ok, now, mission_t, values, used, sps
) -> None:
    a: Agent = harness.agents[3]
    a.phase = phase
    if running:
        a.coordinator = Coordinator(
            3, PAPER.schedule, PAPER.mission.gains, a.pace, values[0], values[1]
        )
        a.coordinator.gamma_ddot = values[2]
    else:
        a.coordinator = None
    st_ = None
    if with_state:
        st_ = VehicleState(
            0.0,
            0.0,
            (0.0,) * 3,
            (0.0,) * 3,
            (1.0, 0, 0, 0),
            armed,
            0,
            mode,
            True,
            2,
            1.0,
            None,
            None,
        )
    a._alpha = values[3]
    a._e_pf = tuple(values[4:7])
    a._p_enu = tuple(values[7:10])
    a._v_enu = tuple(values[10:13])
    a._pd_enu = tuple(values[13:16])
    a._used_now = used
    for sp in sps:  # successive setpoints: the cached setpoint text follows them
        a._last_setpoint = sp
        fast = flightlog.format_fast_row(a._row_head(now, mission_t, st_, link_ok))
        ref = flightlog.format_row(a._row(now, mission_t, st_, link_ok))
        assert fast == ref


def test_write_fast_and_write_make_the_same_file(tmp_path: Path, harness) -> None:
    a: Agent = harness.agents[1]
    logs = FlightLog(tmp_path / "fast", flush_every=7), FlightLog(tmp_path / "ref", flush_every=7)
    for k in range(30):
        a._last_setpoint = PositionTarget((k, 2.0, 3.0), None, None, 0.5) if k % 3 else None
        logs[0].write_fast(a._row_head(k * 0.01, math.nan, None, k % 2 == 0))
        logs[1].write(a._row(k * 0.01, math.nan, None, k % 2 == 0))
    for log in logs:
        log.close()
    fast, ref = ((tmp_path / d / "flight.csv").read_text() for d in ("fast", "ref"))
    assert fast == ref and fast.count("\n") == 31


# ------------------------------------------------------------------------------ direct link


def test_direct_link_state_is_the_telemetry_view_state() -> None:
    h = LockstepHarness(PAPER)
    states = []

    def check() -> None:
        for link in h.links.values():
            fast, ref = link._read_state(1.5), link._state_from_view(1.5)
            assert fast == ref
            states.append(fast)

    check()
    h.command_all(Command.prepare, 10.0)
    for _ in range(150):  # through PREPARING into OFFBOARD
        h.step_round()
        check()
    modes = {s.mode for s in states}
    assert {"AUTO.LOITER", "OFFBOARD"} <= modes, modes


# ------------------------------------------------------------------------------ end to end


def _reference_paths(monkeypatch: pytest.MonkeyPatch) -> None:
    """Swap every fast path of the tick for the computation it replaces."""

    def desired(self: Agent, gamma: float):
        ds = self.trajectory.state(gamma)
        return ds.position_enu_m, ds.velocity_enu_m_s, ds.acceleration_enu_m_s2

    def alpha_via_numpy(v, e, eps):
        return alpha_bar(np.asarray(v), np.asarray(e), eps)

    def neighbours_at(self: Schedule, i: int, t: float):
        return self.graph_at(t).neighbours(i)

    def is_active(self: Schedule, i: int, j: int, t: float) -> bool:
        return (i, j) in self.graph_at(t).edges

    monkeypatch.setattr(Agent, "_desired", desired)
    monkeypatch.setattr("tcpf_gcs.agent.agent.alpha_bar_vec3", alpha_via_numpy)
    monkeypatch.setattr(Agent, "_row_head", Agent._row)
    monkeypatch.setattr(FlightLog, "write_fast", FlightLog.write)
    monkeypatch.setattr(Coordinator, "_rk4", Coordinator._rk4_reference)
    monkeypatch.setattr(Schedule, "neighbours_at", neighbours_at)
    monkeypatch.setattr(Schedule, "is_active", is_active)
    monkeypatch.setattr(DirectLink, "_read_state", DirectLink._state_from_view)
    monkeypatch.setattr(Coordinator, "advance", Coordinator._advance_reference)
    monkeypatch.setattr("tcpf_gcs.agent.agent.LinkEmulator", _ReferenceEmulator)

    def fused_as_reference(p, v, a, gd, gdd, yaw, limit):
        ref = pathfollow.reference_from_trajectory(p, v, a, gd, gdd, yaw, max_accel_m_s2=limit)
        return pathfollow.position_setpoint(ref)

    monkeypatch.setattr(
        "tcpf_gcs.agent.agent.position_setpoint_from_trajectory", fused_as_reference
    )
    assert Trajectory.state_floats is not None  # (used only through Agent._desired)


def _rows(run: Path, vid: int) -> list[dict[str, str]]:
    with (run / "vehicles" / str(vid) / "flight.csv").open() as f:
        return list(csv.DictReader(f))


def test_fast_and_reference_ticks_fly_the_same_mission(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    fast = run_lockstep(PAPER, tmp_path / "fast", max_mission_s=4.0)
    with monkeypatch.context() as m:
        _reference_paths(m)
        ref = run_lockstep(PAPER, tmp_path / "ref", max_mission_s=4.0)
    assert fast.sim_s == ref.sim_s
    text = {"phase", "mode", "neighbours", "armed", "link_ok"}
    worst = 0.0
    for vid in PAPER.vehicle_ids:
        rf, rr = _rows(tmp_path / "fast", vid), _rows(tmp_path / "ref", vid)
        assert len(rf) == len(rr) > 400
        assert any(r["phase"] == "RUNNING" and r["neighbours"] != "{}" for r in rf)
        for a, b in zip(rf, rr, strict=True):
            for col, x in a.items():
                if col in text:
                    assert x == b[col], (vid, col)
                elif x != b[col]:
                    u, v = float(x), float(b[col])
                    assert not (math.isnan(u) or math.isnan(v)), (vid, col, x, b[col])
                    worst = max(worst, abs(u - v))
    assert worst <= 1e-9
