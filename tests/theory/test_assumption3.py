"""Assumption-3 checker against an independent brute-force reference (exact rationals)."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tcpf_core.scenario import load_scenario
from tcpf_core.theory.assumption3 import (
    check_assumption3,
    max_delta,
    min_window,
    spanning_tree,
    window_margin,
)
from tcpf_core.topology import Schedule

PAPER = "scenarios/paper_5quad.toml"


# ----------------------------------------------------------------------------- reference


def _reaches_all(nodes: list[int], edges: set[tuple[int, int]]) -> bool:
    """Transitive closure by boolean matrix squaring: is there a root reaching every node?"""
    idx = {v: k for k, v in enumerate(nodes)}
    n = len(nodes)
    R = np.eye(n, dtype=bool)
    for i, j in edges:  # information flows j -> i
        R[idx[j], idx[i]] = True
    for _ in range(max(1, math.ceil(math.log2(n)) + 1)):
        R = R | ((R.astype(np.int64) @ R.astype(np.int64)) > 0)
    return bool(R.all(axis=1).any())


def _window_ok(schedule: Schedule, t: Fraction, T: Fraction, delta: Fraction) -> bool:
    w = schedule.edge_integrals(t, T)  # exact piecewise integration
    return _reaches_all(list(schedule.vehicle_ids), {e for e, v in w.items() if v >= delta})


def brute_force(schedule: Schedule, T: Fraction, delta: Fraction) -> tuple[bool, Fraction | None]:
    """Sample every window start on a grid 4x finer than every duration, T and δ.

    Edge integrals are piecewise linear in t with breakpoints on the grid of the common
    denominator, so every interval of window starts with a constant δ-edge set contains
    samples; windows wholly in the tail of a finite schedule are sampled once.
    """
    den = 1
    for x in [*(s.duration_s for s in schedule.slots), T, delta]:
        den = math.lcm(den, x.denominator)
    step = Fraction(1, 4 * den)
    horizon = schedule.period_s
    k = 0
    while k * step < horizon:
        t = k * step
        if not _window_ok(schedule, t, T, delta):
            return False, t
        k += 1
    if not schedule.periodic and not _window_ok(schedule, horizon + 1, T, delta):
        return False, horizon + 1
    return True, None


# ----------------------------------------------------------------------------- strategies


@st.composite
def schedules(draw, max_n: int = 6, max_slots: int = 5) -> Schedule:
    n = draw(st.integers(2, max_n))
    ids = list(range(1, n + 1))
    pairs = [(i, j) for i in ids for j in ids if i != j]
    m = draw(st.integers(1, max_slots))
    slots = []
    for _ in range(m):
        edges = draw(st.lists(st.sampled_from(pairs), max_size=min(n + 2, len(pairs)), unique=True))
        dur = Fraction(draw(st.integers(1, 3)), draw(st.sampled_from([10, 20])))
        slots.append((edges, dur))
    periodic = draw(st.booleans())
    tail = None if periodic else draw(st.lists(st.sampled_from(pairs), max_size=6, unique=True))
    return Schedule.from_edge_lists(ids, slots, periodic=periodic, tail=tail)


def _window_params(draw, sched: Schedule) -> tuple[Fraction, Fraction]:
    T = Fraction(draw(st.integers(1, 40)), 20)
    delta = Fraction(draw(st.integers(1, 3 * T.numerator)), 60)
    return T, delta


# ----------------------------------------------------------------------------- tests


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_checker_matches_brute_force(data: st.DataObject) -> None:
    sched = data.draw(schedules())
    T, delta = _window_params(data.draw, sched)
    result = check_assumption3(sched, T, delta)
    ref, ref_t = brute_force(sched, T, delta)
    assert result.holds == ref, (sched, T, delta, ref_t)
    if result.holds:
        w = result.witness
        assert w is not None and not w.unreachable
        assert all(v >= delta for _, v in w.edge_weights_s)
        assert len(w.tree) == sched.n - 1
        # The witness is the worst window: its margin is exactly δ*.
        assert result.delta_star_s >= delta
        assert window_margin(sched, w.window_start_s, T) == result.delta_star_s
    else:
        c = result.counterexample
        assert c is not None and c.unreachable
        a, b = result.first_failing_interval_s
        assert a < c.window_start_s < b
        assert not _window_ok(sched, c.window_start_s, T, delta)
        # Nothing before the first failing interval fails (brute force on that range).
        assert ref_t is not None and ref_t >= a


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_max_delta_is_exact(data: st.DataObject) -> None:
    sched = data.draw(schedules(max_n=5, max_slots=4))
    T, _ = _window_params(data.draw, sched)
    d_star, worst = max_delta(sched, T)
    den = 1
    for x in [*(s.duration_s for s in sched.slots), T]:
        den = math.lcm(den, x.denominator)
    finer = Fraction(1, 8 * den)
    assert worst is not None and window_margin(sched, worst, T) == d_star
    if d_star > 0:
        assert brute_force(sched, T, d_star)[0]
        assert not _window_ok(sched, worst, T, d_star + finer)
    if d_star < T:
        assert not brute_force(sched, T, d_star + finer)[0]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_min_window_is_exact(data: st.DataObject) -> None:
    sched = data.draw(schedules(max_n=5, max_slots=4))
    delta = Fraction(data.draw(st.integers(1, 6)), 20)
    t_min = min_window(sched, delta)
    if t_min is None:
        # No window works: the union graph (periodic) or the tail (finite) has no spanning tree.
        edges = sched.union_edges if sched.periodic else sched.tail.edges
        assert not _reaches_all(list(sched.vehicle_ids), set(edges))
        return
    den = 1
    for x in [*(s.duration_s for s in sched.slots), delta, t_min]:
        den = math.lcm(den, x.denominator)
    assert brute_force(sched, t_min, delta)[0]
    if t_min > delta:
        assert not brute_force(sched, t_min - Fraction(1, 4 * den), delta)[0]


def test_paper_schedule_holds_with_equality() -> None:
    sched = load_scenario(PAPER).schedule
    r = check_assumption3(sched, Fraction(9, 100), Fraction(3, 100))
    assert r.holds
    assert r.delta_star_s == Fraction(3, 100)  # edges integrate to exactly δ: equality decides
    assert min_window(sched, Fraction(3, 100)) == Fraction(9, 100)
    # No slot graph alone has a spanning tree (the network is never connected at an instant).
    for slot in sched.slots:
        assert spanning_tree(sched.vehicle_ids, slot.graph.edges)[2]
    # A window shorter than the period loses the tree, first for windows just after t = 0.
    short = check_assumption3(sched, Fraction(6, 100), Fraction(3, 100))
    assert not short.holds
    assert short.first_failing_interval_s == (Fraction(0), Fraction(3, 100))


def test_failure_inside_a_slot_is_found() -> None:
    """A schedule that passes at every slot-aligned window start but fails inside a slot.

    Vehicle 3 hears either 2 or 1; windows starting inside the third slot collect less than δ
    of both links (found by a random search, kept as a regression case).
    """
    a, b, c = (2, 1), (3, 2), (3, 1)
    sched = Schedule.from_edge_lists(
        [1, 2, 3], [([a, c], 1), ([a, b, c], 3), ([a, b], 2), ([a, c], 1)]
    )
    T, delta = Fraction(9, 4), Fraction(3, 2)
    assert all(_window_ok(sched, t0, T, delta) for t0 in sched.starts_s)
    r = check_assumption3(sched, T, delta)
    assert not r.holds
    assert r.first_failing_interval_s == (Fraction(9, 2), Fraction(21, 4))
    assert r.counterexample.unreachable == (3,)
    assert brute_force(sched, T, delta)[0] is False


def test_counterexample_avoids_an_instant_where_an_edge_touches_delta() -> None:
    """Found by the property test: with T = δ the only edge is a δ-edge at one instant (its
    window exactly covers the slot), which the midpoint of the failing interval hit."""
    sched = Schedule.from_edge_lists(
        [1, 2],
        [
            ([], Fraction(1, 10)),
            ([], Fraction(1, 20)),
            ([(1, 2)], Fraction(1, 20)),
            ([], Fraction(1, 10)),
        ],
        periodic=True,
    )
    T = delta = Fraction(1, 20)
    assert _window_ok(sched, Fraction(3, 20), T, delta)  # the one instant where it holds
    result = check_assumption3(sched, T, delta)
    assert not result.holds and not brute_force(sched, T, delta)[0]
    c = result.counterexample
    assert c is not None and c.unreachable == (1,)
    a, b = result.first_failing_interval_s
    assert a < c.window_start_s < b
    assert not _window_ok(sched, c.window_start_s, T, delta)


def test_finite_schedule_tail_decides() -> None:
    slot = [([(2, 1), (3, 2)], Fraction(1, 2))]
    T = delta = Fraction(1, 4)
    same = Schedule.from_edge_lists([1, 2, 3], slot, periodic=False, tail=[(2, 1), (3, 2)])
    assert check_assumption3(same, T, delta).holds
    # A different but connected tail: windows straddling the switch lose vehicle 3.
    other = Schedule.from_edge_lists([1, 2, 3], slot, periodic=False, tail=[(2, 1), (3, 1)])
    r = check_assumption3(other, T, delta)
    assert not r.holds
    assert r.first_failing_interval_s == (Fraction(1, 4), Fraction(1, 2))
    assert r.counterexample.unreachable == (3,)
    assert check_assumption3(other, Fraction(1, 2), delta).holds
    assert min_window(other, delta) == Fraction(1, 2)
    # A tail without a spanning tree: late windows fail and no T helps.
    bad = Schedule.from_edge_lists([1, 2, 3], slot, periodic=False, tail=[(2, 1)])
    r = check_assumption3(bad, T, delta)
    assert not r.holds and r.first_failure_s >= Fraction(1, 4)
    assert min_window(bad, delta) is None


def test_spanning_tree_reports_best_root() -> None:
    root, parent, unreached = spanning_tree([1, 2, 3, 4], [(2, 1), (3, 2)])
    assert root == 1 and unreached == {4} and parent == {2: 1, 3: 2}
    root, parent, unreached = spanning_tree([1, 2, 3], [(2, 1), (3, 1)])
    assert root == 1 and not unreached


def test_bad_arguments() -> None:
    sched = load_scenario(PAPER).schedule
    with pytest.raises(ValueError):
        check_assumption3(sched, 0, Fraction(1, 100))
    with pytest.raises(ValueError):
        min_window(sched, -1)


@pytest.mark.parametrize("seed", range(6))
def test_local_tree_repair_agrees_with_full_search(seed: int, monkeypatch) -> None:
    """Large random schedules: the sweep's local repair gives the same verdicts and failing
    intervals as a full spanning-tree search at every tested interval."""
    import random

    from tcpf_core.theory import assumption3 as a3

    rng = random.Random(seed)
    n = rng.randint(20, 60)
    ids = list(range(1, n + 1))
    slots = []
    for k in range(rng.randint(50, 200)):
        edges = {((k + 1) % n + 1, k % n + 1)}
        for _ in range(rng.randint(0, 6)):
            i, j = rng.sample(ids, 2)
            edges.add((i, j))
        slots.append((sorted(edges), Fraction(rng.randint(1, 5), 100)))
    sched = Schedule.from_edge_lists(ids, slots)
    delta = Fraction(rng.randint(1, 4), 100)
    t_min = min_window(sched, delta)
    assert t_min is not None
    cases = [(t_min, delta), (t_min - Fraction(1, 200), delta), (t_min * 2, delta * 3)]
    fast = [a3._sweep(sched, T, d) for T, d in cases]
    monkeypatch.setattr(a3._Arborescence, "_repair", lambda self: False)
    slow = [a3._sweep(sched, T, d) for T, d in cases]
    for f, s in zip(fast, slow, strict=True):
        assert (f.holds, f.failing) == (s.holds, s.failing)
    assert fast[0].holds and not fast[1].holds
