"""On-time pacing: the pure law, the pacer's decisions, and its effect on a flown mission."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from tcpf_core.scenario import load_scenario
from tcpf_core.transport.wire import Command
from tcpf_gcs.agent.agent import Phase
from tcpf_gcs.gcs.pacing import (
    GammaSample,
    OnTimePacer,
    OnTimeSettings,
    fleet_gamma_at,
    on_time_rate,
)
from tcpf_gcs.lockstep import LockstepHarness


def test_rate_takes_gamma_to_t_f_at_t_f() -> None:
    assert on_time_rate(20.0, 10.0, 10.0, min_rate=0.5, max_rate=1.5) == pytest.approx(1.0)
    assert on_time_rate(20.0, 9.0, 10.0, min_rate=0.5, max_rate=1.5) == pytest.approx(1.1)
    assert on_time_rate(20.0, 11.0, 10.0, min_rate=0.5, max_rate=1.5) == pytest.approx(0.9)
    assert on_time_rate(20.0, 0.0, 19.0, min_rate=0.5, max_rate=1.5) == 1.5  # clipped
    assert on_time_rate(20.0, 25.0, 10.0, min_rate=0.5, max_rate=1.5) == 0.5
    with pytest.raises(ValueError, match="not before"):
        on_time_rate(20.0, 10.0, 20.0, min_rate=0.5, max_rate=1.5)
    with pytest.raises(ValueError, match="finite"):
        on_time_rate(20.0, math.nan, 10.0, min_rate=0.5, max_rate=1.5)


def test_fleet_gamma_carries_each_sample_to_the_same_instant() -> None:
    samples = [GammaSample(10.0, 10.0, 1.0), GammaSample(10.1, 10.3, 2.0)]
    assert fleet_gamma_at(samples, 10.5) == pytest.approx((10.5 + 11.1) / 2)
    assert math.isnan(fleet_gamma_at([GammaSample(1.0, math.nan, 1.0)], 2.0))


def test_pacer_decides_once_per_period_and_stops_near_t_f() -> None:
    p = OnTimePacer(20.0, OnTimeSettings(period_s=1.0, lead_s=0.5, min_horizon_s=1.0))
    late = [GammaSample(4.0, 3.5, 1.0), GammaSample(4.0, 3.5, 1.0)]  # 0.5 s behind
    d = p.update(late, 4.0)
    assert d is not None and d.at_mission_time_s == 4.5
    assert d.rate == pytest.approx((20.0 - 4.0) / (20.0 - 4.5))
    assert p.update(late, 4.5) is None  # within the period
    assert p.update([GammaSample(5.0, 4.0 + d.rate * 0.5, d.rate)], 5.0) is None  # no change
    assert p.update([GammaSample(18.6, 18.6, 1.0)], 18.6) is None  # 19.1 > t_f − 1
    assert p.finished
    q = OnTimePacer(20.0)
    assert q.update([GammaSample(5.0, 20.0, 1.0)], 5.0) is None and q.finished  # arrived
    assert OnTimePacer(20.0).update([], 5.0) is None


def _fly_lockstep(on_time: bool) -> dict[int, float | None]:
    """The paper mission in the lockstep harness, with or without on-time pacing."""
    sc = load_scenario(Path("scenarios/paper_5quad.toml"))
    h = LockstepHarness(sc, None, physics_hz=200.0)
    try:
        assert all(r.ok for r in h.command_all(Command.prepare, 10.0).values())
        h.run_until(lambda: all(a.phase == Phase.READY for a in h.agents.values()), 30.0, "ready")
        t0 = h.clock.wall_ns() + 500_000_000
        assert all(r.ok for r in h.command_all(lambda: Command.start(t0), 2.0).values())
        pacer = OnTimePacer(sc.mission.t_f_s) if on_time else None
        agents = list(h.agents.values())

        def arrived() -> bool:
            if pacer is not None:
                samples = [GammaSample(a.mission_time(), a.gamma, a.gamma_dot) for a in agents]
                d = pacer.update(samples, agents[0].mission_time())
                if d is not None:
                    for v in h.agents:  # answered by the next ticks
                        h.bus.command(v, Command.pace(d.rate, d.at_mission_time_s))
            return all(a.arrival_mission_s is not None for a in agents)

        h.run_until(arrived, 2.0 * sc.mission.t_f_s, "every arrival")
        if pacer is not None:
            assert pacer.decisions, "the pacer never changed the pace"
        return {v: a.arrival_mission_s for v, a in h.agents.items()}
    finally:
        h.close()


@pytest.mark.slow
def test_on_time_pacing_lands_the_arrival_at_t_f() -> None:
    t_f = load_scenario(Path("scenarios/paper_5quad.toml")).mission.t_f_s
    plain = _fly_lockstep(on_time=False)
    paced = _fly_lockstep(on_time=True)
    err_plain = abs(sum(plain.values()) / len(plain) - t_f)  # type: ignore[arg-type]
    err_paced = abs(sum(paced.values()) / len(paced) - t_f)  # type: ignore[arg-type]
    # The paper's pace (0.9 from 15.3 s) arrives ~0.4 s late; on time: within 50 ms.
    assert err_plain > 0.2
    assert err_paced < 0.05
    assert max(paced.values()) - min(paced.values()) < 0.01  # still simultaneous
