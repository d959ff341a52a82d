"""The receive-side link emulation and the per-vehicle coordination integrator."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from tcpf_core.coordination import PaceProfile, integrate_fleet
from tcpf_core.scenario import load_scenario
from tcpf_gcs.agent.coordinator import Coordinator, LinkEmulator, LinkSettings

PAPER = load_scenario("scenarios/paper_5quad.toml")


def _offer_all(em: LinkEmulator, t: float, senders=(1, 2, 3, 4, 5)) -> None:
    for j in senders:
        em.offer(j, 1.0, 1.0, t, t)


def test_schedule_decides_on_receive() -> None:
    """Vehicle 3 hears 5 only in D1, 2 only in D2 (the paper's schedule); everything else is
    dropped."""
    em = LinkEmulator(3, PAPER.schedule)
    assert set(em.stats) == {2, 5}  # in-neighbours over the whole schedule
    heard: dict[int, int] = {2: 0, 5: 0}
    for k in range(900):  # 9 s at 100 Hz
        t = k / 100.0
        _offer_all(em, t)
        for s in em.deliver(t):
            heard[s.sender] += 1
            assert PAPER.schedule.is_active(3, s.sender, s.delivered_mission_s)
    for j in (2, 5):
        st = em.stats[j]
        assert st.received == 900
        assert st.received == heard[j] + st.dropped_by_schedule
        assert abs(heard[j] - 300) <= 3  # active one slot in three (boundary samples either way)
        assert st.dropped_by_loss == 0


def test_loss_and_delay_are_seeded_and_counted() -> None:
    def run(seed: int) -> tuple[int, int, list[float]]:
        em = LinkEmulator(
            3,
            PAPER.schedule,
            default=LinkSettings(loss=0.5, delay_s=0.02, jitter_s=0.005),
            seed=seed,
        )
        delays = []
        for k in range(3000):
            t = k / 100.0
            _offer_all(em, t, senders=(2, 5))
            for s in em.deliver(t):
                delays.append(s.delivered_mission_s - s.sent_mission_s)
        st = em.stats[2]
        return st.dropped_by_loss, st.dropped_by_schedule, delays

    loss_a, sched_a, delays_a = run(7)
    loss_b, _, delays_b = run(7)
    assert loss_a == loss_b and delays_a == delays_b  # reproducible
    assert run(8)[0] != loss_a
    kept_by_schedule = 3000 - sched_a
    assert loss_a / kept_by_schedule == pytest.approx(0.5, abs=0.05)
    assert min(delays_a) >= 0.02 - 1e-12 and np.mean(delays_a) == pytest.approx(0.022, abs=0.002)


def test_coordinators_match_the_fleet_integrator() -> None:
    """Five Coordinators exchanging γ every 10 ms (extrapolated by γ̇) track the exact
    fleet-level integration of the same law."""
    sc = PAPER
    pace = sc.mission.pace_profile
    g0 = np.array([0.0, 0.3, -0.2, 0.1, 0.0])
    coords = {
        v: Coordinator(v, sc.schedule, sc.mission.gains, pace, float(g0[k]), 1.0, max_step_s=0.01)
        for k, v in enumerate(sc.vehicle_ids)
    }
    ems = {v: LinkEmulator(v, sc.schedule) for v in sc.vehicle_ids}
    dt = 0.01
    for k in range(1, 1601):
        t = k * dt
        for v, c in coords.items():  # share the state at the start of the period
            for w in sc.vehicle_ids:
                if w != v:
                    ems[w].offer(v, c.gamma, c.gamma_dot, c.t_s, c.t_s)
        for v, c in coords.items():
            c.receive(ems[v].deliver(t))
            c.advance(t, 0.0, ems[v].stats)
    ref = integrate_fleet(sc.schedule, sc.mission.gains, pace, g0, np.ones(5), 16, Fraction(1, 100))
    got = np.array([coords[v].gamma for v in sc.vehicle_ids])
    assert np.allclose(got, ref.gamma[-1], atol=2e-3)
    assert np.ptp(got) < 1e-3  # coordinated
    # Counters: every used γ came over an active edge.
    for v in sc.vehicle_ids:
        for st in ems[v].stats.values():
            assert st.used > 0 and st.stale == 0


def test_stale_neighbours_are_not_anchors() -> None:
    """A neighbour that stops publishing stops entering the law after stale_timeout_s."""
    sc = PAPER
    c = Coordinator(
        3, sc.schedule, sc.mission.gains, PaceProfile.constant(1.0), 0.0, 1.0, stale_timeout_s=0.5
    )
    em = LinkEmulator(3, sc.schedule)
    for k in range(1, 301):
        t = k / 100.0
        if t < 1.0:  # vehicles 2 and 5 die at t = 1 s with γ frozen at 10
            em.offer(2, 10.0, 0.0, t, t)
            em.offer(5, 10.0, 0.0, t, t)
        c.receive(em.deliver(t))
        c.advance(t, 0.0, em.stats)
    assert em.stats[2].stale > 0 and em.stats[5].stale > 0
    # After 1.5 s nobody pulls γ towards 10 any more: γ̇ relaxes back to γ̇_d = 1.
    assert c.gamma_dot == pytest.approx(1.0, abs=0.05)
    assert c.neighbours_used_since(1.6) == ()
