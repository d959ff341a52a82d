"""The paper mission over worse networks, in the lockstep harness (issue 7, item 2).

The paper schedule plus random loss (20 %, 50 %) or a 20 ms delay with 5 ms jitter
(``[network.emulation]``, applied on receive on top of the schedule), flown in the lockstep
harness. Each converges (stated bounds below), and the link counters show that the loss and the
delay happened.

Why the bounds are tight: the law does not need every sample. While edge (i, j) is active, the
agent uses j's *newest* sample, extrapolated from its send time by its γ̇_j, until it is older
than ``stale_timeout_s`` (0.5 s). The agents publish at 100 Hz, so an edge active for 30 ms is
offered ~3 samples per slot; loss removes the edge from a slot only if all of them are lost
(0.8 % of slots at 20 %, 12.5 % at 50 %), and even then the previous period's sample (90 ms
older) is used, extrapolated. A delay is likewise absorbed by the extrapolation (error
≈ ½ γ̈_j τ², ~10⁻⁵ s for τ = 25 ms). So the flight must be the lossless one up to small
numerical differences: every arrival instant within 2 ms of the lossless run's (measured:
≤ 0.11 ms at 50 % loss, 4 µs with the delay), the spread within 0.05 s (the requirement;
measured 1.11 ms in all three), the unforced decay within 10 % of the exact rate (as for the
paper, ``test_proof_paper_lockstep``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from types import ModuleType

import pytest

ARRIVAL_VS_LOSSLESS_S = 0.002
"""|arrival_i − arrival_i(lossless)| allowed (module docstring)."""

CASES = {
    "loss20": {"loss": 0.2},
    "loss50": {"loss": 0.5},
    "delay20": {"delay_s": 0.02, "jitter_s": 0.005},
}


@pytest.fixture(scope="module", params=sorted(CASES))
def degraded(request: pytest.FixtureRequest, fly: Callable, cases: ModuleType):
    name = request.param
    return name, fly(name, cases.with_emulation(cases.paper_text(), **CASES[name]))


def test_the_fleet_still_arrives_together(degraded, paper) -> None:
    name, flown = degraded
    s = flown.summary
    emu = flown.scenario.network.emulation
    assert (emu.loss, emu.delay_s, emu.jitter_s) == (
        CASES[name].get("loss", 0.0),
        CASES[name].get("delay_s", 0.0),
        CASES[name].get("jitter_s", 0.0),
    )
    assert s.arrival.not_arrived == ()
    assert s.arrival.spread_s <= 0.05
    for vid, t in paper.summary.arrivals_s.items():
        assert abs(s.vehicle(vid).arrival_mission_s - t) <= ARRIVAL_VS_LOSSLESS_S, (name, vid)
    fit = s.coordination.decay_unforced
    assert fit is not None, s.coordination.decay_unforced_note
    assert abs(fit.rate_per_s / s.expected.exact_rate_per_s - 1.0) <= 0.10


@pytest.mark.parametrize("name", ["loss20", "loss50"])
def test_the_counters_show_the_loss(name: str, fly: Callable, paper, cases: ModuleType) -> None:
    """dropped_by_loss / (received − dropped_by_schedule) ≈ the loss probability.

    Loss is drawn only for samples the schedule admits (~6,700 over the 9 links): the binomial
    standard deviation of the ratio is ≤ 0.6 % at 50 %, so ±3 % (5σ) over all links; per link
    (~740 samples, σ ≤ 1.8 %) ±10 %. The draws are seeded, so this is also deterministic.
    """
    flown = fly(name, cases.with_emulation(cases.paper_text(), **CASES[name]))
    loss = CASES[name]["loss"]
    t0 = paper.summary.links.totals
    assert t0.dropped_by_loss == 0 and t0.stale == 0
    t = flown.summary.links.totals
    assert t.received == t0.received  # loss acts after receive, on what the schedule admits
    assert t.dropped_by_schedule == t0.dropped_by_schedule
    assert abs(cases.loss_ratio(flown.summary) - loss) <= 0.03
    for link in flown.summary.links.links:
        eligible = link.received - link.dropped_by_schedule
        assert eligible > 500
        assert abs(link.dropped_by_loss / eligible - loss) <= 0.10, link
    # Samples were lost, edges were not: the law used the neighbours as often as without loss
    # (each use is one integration step on an active edge with a sample that is not stale).
    assert t.stale == 0
    assert t.used >= 0.99 * t0.used


def _age_p50_ms(run_dir, vehicle_id: int) -> list[float]:
    doc = json.loads((run_dir / "vehicles" / str(vehicle_id) / "summary.json").read_text())
    return [lk["age_at_use_p50_ms"] for lk in doc["links"].values()]


def test_the_counters_show_the_delay(fly: Callable, paper, cases: ModuleType) -> None:
    """The median age of a neighbour's sample when it enters the law grows by the delay.

    Without emulation the median age is half a tick (5 ms: samples of the previous round,
    used at the mid-point of the step). With delay d and jitter σ the added age is
    d + max(0, N(0, σ)) ≥ d: the median must grow by at least d − 1 ms and by at most
    d + 3σ + 10 ms (ages are quantised by the 10 ms tick). Measured: +20 ms on every link.
    """
    name = "delay20"
    flown = fly(name, cases.with_emulation(cases.paper_text(), **CASES[name]))
    d_ms = 1000 * CASES[name]["delay_s"]
    j_ms = 1000 * CASES[name]["jitter_s"]
    for vid in flown.scenario.vehicle_ids:
        base = _age_p50_ms(paper.result.run_dir, vid)
        ages = _age_p50_ms(flown.result.run_dir, vid)
        assert len(base) == len(ages) > 0
        for b, a in zip(base, ages, strict=True):
            assert d_ms - 1.0 <= a - b <= d_ms + 3 * j_ms + 10.0, (vid, base, ages)
    # A delayed sample is judged against the schedule when it is delivered: the same samples
    # are received, but different ones fall outside their edge's slots; none is lost or stale.
    t, t0 = flown.summary.links.totals, paper.summary.links.totals
    assert t.received == t0.received
    assert t.dropped_by_schedule != t0.dropped_by_schedule
    assert math.isclose(t.dropped_by_schedule, t0.dropped_by_schedule, rel_tol=0.02)
    assert t.dropped_by_loss == 0 and t.stale == 0
