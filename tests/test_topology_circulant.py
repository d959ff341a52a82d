"""circulant_schedule: every vehicle hears one neighbour per slot; Assumption 3 with T = one
period and δ = one slot holds exactly when the offsets and n are coprime."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tcpf_core.theory.assumption3 import check_assumption3, spanning_tree
from tcpf_core.theory.rates import consensus_weights, exact_rate
from tcpf_core.topology import circulant_schedule


def test_slots_hold_the_offset_edges() -> None:
    s = circulant_schedule(10, (2, 5, 6), "0.03")
    assert s.vehicle_ids == tuple(range(1, 11)) and s.periodic
    assert [slot.graph.name for slot in s.slots] == ["C2", "C5", "C6"]
    assert all(slot.duration_s == Fraction(3, 100) for slot in s.slots)
    assert s.period_s == Fraction(9, 100)
    c2 = s.slots[0].graph.edges
    assert (3, 1) in c2 and (1, 9) in c2 and (2, 10) in c2 and len(c2) == 10
    assert s.slots[1].graph.edges == frozenset((i, (i + 4) % 10 + 1) for i in range(1, 11))


@pytest.mark.parametrize("n, offsets", [(10, (2, 5, 6)), (20, (2, 5, 6)), (7, (1, 3)), (2, (1,))])
def test_every_slot_is_a_permutation_digraph(n: int, offsets: tuple[int, ...]) -> None:
    s = circulant_schedule(n, offsets, "0.03")
    for slot in s.slots:
        heard = [j for (_, j) in slot.graph.edges]
        hearing = [i for (i, _) in slot.graph.edges]
        assert sorted(heard) == sorted(hearing) == list(range(1, n + 1))
        assert all(i != j for i, j in slot.graph.edges)


def test_scale_offsets_are_never_connected_at_an_instant() -> None:
    for n in (10, 20):
        s = circulant_schedule(n, (2, 5, 6), "0.03")
        for slot in s.slots:  # gcd(n, offset) disjoint cycles: no spanning tree
            _, _, unreachable = spanning_tree(s.vehicle_ids, slot.graph.edges)
            assert unreachable
        _, _, unreachable = spanning_tree(s.vehicle_ids, s.union_edges)
        assert not unreachable


def test_consensus_is_the_mean() -> None:
    s = circulant_schedule(10, (2, 5, 6), "0.03")
    w = consensus_weights(s, 3.75, 4.82)
    np.testing.assert_allclose(w.gamma, np.full(10, 0.1), atol=1e-9)
    np.testing.assert_allclose(w.averaged_laplacian, np.full(10, 0.1), atol=1e-9)


def test_scale_schedules_rates() -> None:
    """The exact rates quoted in the scale scenarios and docs/theory.md (paper gains)."""
    r10 = exact_rate(circulant_schedule(10, (2, 5, 6), "0.03"), 3.75, 4.82).rate_per_s
    r20 = exact_rate(circulant_schedule(20, (2, 5, 6), "0.03"), 3.75, 4.82).rate_per_s
    assert r10 == pytest.approx(0.5917, abs=5e-4)
    assert r20 == pytest.approx(0.5609, abs=5e-4)


def test_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="at least 2 vehicles"):
        circulant_schedule(1, (1,), "0.03")
    with pytest.raises(ValueError, match="at least one offset"):
        circulant_schedule(5, (), "0.03")
    for bad in (0, 5, -1):
        with pytest.raises(ValueError, match=r"outside 1\.\.4"):
            circulant_schedule(5, (1, bad), "0.03")


def test_duration_is_exact() -> None:
    assert circulant_schedule(3, (1,), "0.1").slots[0].duration_s == Fraction(1, 10)
    assert circulant_schedule(3, (1,), Fraction(1, 3)).slots[0].duration_s == Fraction(1, 3)
    assert circulant_schedule(3, (1,), 0.5).slots[0].duration_s == Fraction(1, 2)


@st.composite
def _circulants(draw: st.DrawFn) -> tuple[int, list[int], Fraction]:
    n = draw(st.integers(2, 12))
    offsets = draw(st.lists(st.integers(1, n - 1), min_size=1, max_size=4))
    d = draw(st.fractions(Fraction(1, 100), Fraction(2), max_denominator=100))
    return n, offsets, d


@settings(max_examples=150, deadline=None)
@given(_circulants())
def test_assumption3_holds_with_one_period_iff_coprime(
    case: tuple[int, list[int], Fraction],
) -> None:
    """The claim of the docstring, decided by the exact checker (every window start)."""
    n, offsets, d = case
    s = circulant_schedule(n, offsets, d)
    verdict = check_assumption3(s, len(offsets) * d, d)
    assert verdict.holds == (math.gcd(n, *offsets) == 1)
    if verdict.holds:
        assert verdict.delta_star_s >= d
