"""Link schedules: activity at a time, switch instants, exact window integrals, Laplacians."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tcpf_core.config import FieldError
from tcpf_core.topology import Schedule, laplacian


def _paper() -> Schedule:
    return Schedule.from_edge_lists(
        [1, 2, 3, 4, 5],
        [
            ([(2, 1), (5, 4), (3, 5)], "0.03"),
            ([(3, 2), (1, 5), (4, 2)], "0.03"),
            ([(4, 3), (5, 2), (1, 3)], "0.03"),
        ],
        names=["D1", "D2", "D3"],
    )


def test_graph_at_uses_half_open_slots() -> None:
    s = _paper()
    assert s.graph_at(0).name == "D1"
    assert s.graph_at(Fraction(3, 100)).name == "D2"  # boundary belongs to the next slot
    assert s.graph_at(0.0899).name == "D3"
    assert s.graph_at(Fraction(9, 100)).name == "D1"  # periodic
    assert s.graph_at(19.86).name == s.graph_at(Fraction(1986, 100)).name
    assert s.is_active(2, 1, 0.01) and not s.is_active(1, 2, 0.01)
    with pytest.raises(ValueError):
        s.graph_at(-0.1)


def test_next_switch_after() -> None:
    s = _paper()
    assert s.next_switch_after(0) == Fraction(3, 100)
    assert s.next_switch_after(Fraction(3, 100)) == Fraction(6, 100)
    assert s.next_switch_after(Fraction(91, 100)) == Fraction(93, 100)
    fin = Schedule.from_edge_lists([1, 2], [([(1, 2)], 1)], periodic=False, tail=[])
    assert fin.next_switch_after(0) == 1 and fin.next_switch_after(1) is None


@settings(max_examples=100, deadline=None)
@given(t0=st.fractions(0, 3, max_denominator=1000), T=st.fractions(0, 2, max_denominator=1000))
def test_edge_integrals_match_riemann_sum(t0: Fraction, T: Fraction) -> None:
    s = _paper()
    w = s.edge_integrals(t0, T)
    # Exact reference: count active time on a grid finer than every breakpoint.
    den = 100 * t0.denominator * T.denominator
    step = Fraction(1, den)
    k0, k1 = int(t0 / step), int((t0 + T) / step)
    for e in s.union_edges:
        ref = (
            sum(step for k in range(k0, k1) if e in s.graph_at(k * step).edges)
            if k1 - k0 < 3000
            else None
        )
        if ref is not None:
            assert w.get(e, Fraction(0)) == ref
    assert sum(w.values()) == 3 * T  # three edges active at every instant


def test_integrated_laplacian() -> None:
    s = _paper()
    L = s.integrated_laplacian(0, Fraction(9, 100))
    assert np.allclose(L.sum(axis=1), 0)
    assert np.allclose(np.diag(L), [0.06, 0.03, 0.06, 0.06, 0.06])  # in-degree × 0.03 s
    Lx = s.integrated_laplacian(0, Fraction(9, 100), exact=True)
    assert Lx[0, 4] == Fraction(-3, 100)


def test_laplacian_convention() -> None:
    L = laplacian([(2, 1)], {1: 0, 2: 1})  # 2 receives from 1
    assert L.tolist() == [[0, 0], [-1, 1]]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"slots": []}, "at least one slot"),
        ({"slots": [([(1, 3)], 1)]}, "unknown vehicle 3"),
        ({"slots": [([(1, 1)], 1)]}, "self-loop"),
        ({"slots": [([(1, 2), (1, 2)], 1)]}, "duplicate edge"),
        ({"slots": [([(1, 2)], 0)]}, "must be > 0"),
        ({"slots": [([(1, 2)], 1)], "periodic": False}, "needs a tail"),
    ],
)
def test_schedule_validation(kwargs, message) -> None:
    slots = kwargs.pop("slots")
    with pytest.raises(FieldError, match=message):
        Schedule.from_edge_lists([1, 2], slots, **kwargs)
