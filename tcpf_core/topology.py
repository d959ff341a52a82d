"""Link schedules: time-varying digraphs, their Laplacians and exact window integrals.

A schedule is a sequence of slots, each a digraph held for a duration: either repeated forever
(``periodic``) or played once and followed by a tail digraph held forever (``finite``).
Edge ``(i, j)`` means *i receives from j*: information flows j → i (the paper's
convention). Public functions take and return *vehicle ids*; matrices are indexed by the
position of a vehicle id in :attr:`Schedule.vehicle_ids`.

Slot ``k`` is active on the half-open interval ``[s_k, s_k + d_k)`` of mission time. Durations
are exact rationals (:class:`fractions.Fraction`), so window integrals and switch instants are
exact; float accessors are provided for the hot paths of agents and integrators.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from tcpf_core.config import FieldError

__all__ = [
    "Digraph",
    "Edge",
    "Schedule",
    "Slot",
    "circulant_schedule",
    "digraph_from_edges",
    "laplacian",
]

Edge = tuple[int, int]
"""A directed edge ``(i, j)`` between vehicle ids: i receives from j."""

Number = Fraction | int | float


def _exact(x: Number) -> Fraction:
    if isinstance(x, float):
        if not math.isfinite(x):
            raise ValueError(f"time must be finite, got {x}")
        return Fraction(x)
    return Fraction(x)


@dataclass(frozen=True)
class Digraph:
    """A digraph on vehicle ids, by its edges ``(i, j)`` (i receives from j)."""

    edges: frozenset[Edge]
    name: str = ""

    def neighbours(self, i: int) -> tuple[int, ...]:
        """Vehicles j that i receives from (``N_i``), sorted."""
        return tuple(sorted(j for (k, j) in self.edges if k == i))


@dataclass(frozen=True)
class Slot:
    """One digraph held for ``duration_s`` seconds."""

    graph: Digraph
    duration_s: Fraction


def laplacian(edges: Iterable[Edge], index: dict[int, int], weight: float = 1.0) -> NDArray:
    """Laplacian L = Δ − A of a digraph; ``index`` maps vehicle id to row/column."""
    n = len(index)
    L = np.zeros((n, n))
    for i, j in edges:
        a, b = index[i], index[j]
        L[a, b] -= weight
        L[a, a] += weight
    return L


@dataclass(frozen=True)
class Schedule:
    """A link schedule over a fixed set of vehicles.

    Parameters
    ----------
    vehicle_ids
        The vehicles (graph nodes), in matrix order.
    slots
        Digraphs with durations, played in order.
    periodic
        ``True``: the slots repeat forever. ``False``: they play once, then ``tail`` holds.
    tail
        Digraph held forever after the last slot of a finite schedule.
    """

    vehicle_ids: tuple[int, ...]
    slots: tuple[Slot, ...]
    periodic: bool = True
    tail: Digraph | None = None

    def __post_init__(self) -> None:
        if not self.slots:
            raise FieldError("slots", "a schedule needs at least one slot")
        if len(set(self.vehicle_ids)) != len(self.vehicle_ids):
            raise FieldError("vehicle_ids", "vehicle ids must be unique")
        if not self.periodic and self.tail is None:
            raise FieldError("tail", "a finite schedule needs a tail graph")
        if self.periodic and self.tail is not None:
            raise FieldError("tail", "a periodic schedule has no tail graph")
        known = set(self.vehicle_ids)
        graphs = [(f"slots[{k}]", s.graph) for k, s in enumerate(self.slots)]
        if self.tail is not None:
            graphs.append(("tail", self.tail))
        for where, g in graphs:
            for i, j in sorted(g.edges):
                for v in (i, j):
                    if v not in known:
                        raise FieldError(
                            f"{where}.edges", f"edge [{i}, {j}] names unknown vehicle {v}"
                        )
                if i == j:
                    raise FieldError(f"{where}.edges", f"edge [{i}, {j}] is a self-loop")
        for k, s in enumerate(self.slots):
            if not s.duration_s > 0:
                raise FieldError(f"slots[{k}].duration_s", f"must be > 0 s (got {s.duration_s})")

    # ----------------------------------------------------------------------------- building

    @classmethod
    def from_edge_lists(
        cls,
        vehicle_ids: Sequence[int],
        slots: Sequence[tuple[Sequence[Sequence[int]], Number]],
        *,
        periodic: bool = True,
        tail: Sequence[Sequence[int]] | None = None,
        names: Sequence[str] | None = None,
    ) -> Schedule:
        """Build a schedule from ``[(edges, duration_s), ...]``, rejecting duplicate edges."""
        built = []
        for k, (edges, duration) in enumerate(slots):
            name = names[k] if names else ""
            built.append(
                Slot(digraph_from_edges(edges, f"slots[{k}].edges", name), _exact(duration))
            )
        tail_g = digraph_from_edges(tail, "tail", "tail") if tail is not None else None
        return cls(tuple(vehicle_ids), tuple(built), periodic, tail_g)

    # ----------------------------------------------------------------------------- structure

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return len(self.vehicle_ids)

    @cached_property
    def index(self) -> dict[int, int]:
        """Vehicle id → matrix row/column."""
        return {v: k for k, v in enumerate(self.vehicle_ids)}

    @cached_property
    def starts_s(self) -> tuple[Fraction, ...]:
        """Start instant of each slot within one pass of the slot sequence."""
        out, t = [], Fraction(0)
        for s in self.slots:
            out.append(t)
            t += s.duration_s
        return tuple(out)

    @cached_property
    def period_s(self) -> Fraction:
        """Length of one pass of the slot sequence (the period of a periodic schedule)."""
        return sum((s.duration_s for s in self.slots), Fraction(0))

    @cached_property
    def _starts_f(self) -> list[float]:
        return [float(s) for s in self.starts_s]

    @cached_property
    def _edge_sets(self) -> list[frozenset[Edge]]:
        return [s.graph.edges for s in self.slots]

    @cached_property
    def union_edges(self) -> frozenset[Edge]:
        """Every edge that is ever active."""
        out: set[Edge] = set()
        for s in self.slots:
            out |= s.graph.edges
        if self.tail is not None:
            out |= self.tail.edges
        return frozenset(out)

    # ----------------------------------------------------------------------------- at a time

    def slot_index_at(self, t_s: Number) -> int | None:
        """Index of the slot active at mission time ``t_s`` (``None``: the tail is active)."""
        if t_s < 0:
            raise ValueError(f"the schedule starts at mission time 0, got t = {t_s}")
        if isinstance(t_s, float):
            p = self._period_f
            if self.periodic:
                t_s = math.fmod(t_s, p)
            elif t_s >= p:
                return None
            return bisect.bisect_right(self._starts_f, t_s) - 1
        t = Fraction(t_s)
        if self.periodic:
            t = t % self.period_s
        elif t >= self.period_s:
            return None
        return bisect.bisect_right(self.starts_s, t) - 1

    def graph_at(self, t_s: Number) -> Digraph:
        """The digraph active at mission time ``t_s``."""
        k = self.slot_index_at(t_s)
        if k is None:
            assert self.tail is not None
            return self.tail
        return self.slots[k].graph

    def is_active(self, i: int, j: int, t_s: Number) -> bool:
        """Whether i receives from j at mission time ``t_s``."""
        k = self.slot_index_at(t_s)
        return (i, j) in (self._edge_sets[k] if k is not None else self._tail_edges)

    def neighbours_at(self, i: int, t_s: Number) -> tuple[int, ...]:
        """``graph_at(t_s).neighbours(i)``: the j that i receives from at ``t_s``, sorted.

        The agent's hot path: one slot lookup and a table built once per schedule, instead of
        a scan of the slot's edges (``tests/agent/test_tick_equivalence.py`` compares them).
        """
        k = self.slot_index_at(t_s)
        row = self._neighbour_table[i]
        return row[k] if k is not None else row[-1]

    @cached_property
    def _neighbour_table(self) -> dict[int, tuple[tuple[int, ...], ...]]:
        """For each vehicle i: its sorted in-neighbours in each slot, then in the tail."""
        tail = self.tail if self.tail is not None else Digraph(frozenset())
        graphs = [s.graph for s in self.slots] + [tail]
        return {i: tuple(g.neighbours(i) for g in graphs) for i in self.vehicle_ids}

    @cached_property
    def _tail_edges(self) -> frozenset[Edge]:
        return self.tail.edges if self.tail is not None else frozenset()

    def laplacian_at(self, t_s: Number) -> NDArray:
        """L(t) = Δ(t) − A(t) at mission time ``t_s``."""
        return laplacian(self.graph_at(t_s).edges, self.index)

    def next_switch_after(self, t_s: Number) -> Fraction | None:
        """First slot boundary strictly after ``t_s`` (``None`` once the tail holds forever)."""
        t = _exact(t_s)
        if t < 0:
            return Fraction(0)
        if self.periodic:
            base = (t // self.period_s) * self.period_s
            local = t - base
            k = bisect.bisect_right(self.starts_s, local)
            nxt = self.starts_s[k] if k < len(self.starts_s) else self.period_s
            return base + nxt
        if t >= self.period_s:
            return None
        k = bisect.bisect_right(self.starts_s, t)
        return self.starts_s[k] if k < len(self.starts_s) else self.period_s

    def next_switch_after_s(self, t_s: float) -> float:
        """Float version of :meth:`next_switch_after` for hot loops (``inf`` after the last).

        A ``t_s`` within 1e-9 s of a switch counts as at the switch, so that a loop stepping to
        the returned instants never stalls on rounding.
        """
        P = self._period_f
        starts = self._starts_f
        eps = 1e-9
        if self.periodic:
            q = math.floor((t_s + eps) / P)
            local = t_s - q * P
            k = bisect.bisect_right(starts, local + eps)
            return q * P + (starts[k] if k < len(starts) else P)
        if t_s >= P - eps:
            return math.inf
        if t_s < 0.0:
            return 0.0
        k = bisect.bisect_right(starts, t_s + eps)
        return starts[k] if k < len(starts) else P

    @cached_property
    def _period_f(self) -> float:
        return float(self.period_s)

    @cached_property
    def in_neighbours(self) -> dict[int, frozenset[int]]:
        """For each vehicle i, every j with edge (i, j) in some slot or the tail."""
        out: dict[int, set[int]] = {v: set() for v in self.vehicle_ids}
        for i, j in self.union_edges:
            out[i].add(j)
        return {v: frozenset(s) for v, s in out.items()}

    # ----------------------------------------------------------------------------- integrals

    def edge_integrals(self, t0_s: Number, window_s: Number) -> dict[Edge, Fraction]:
        """Exact ∫_{t0}^{t0+T} A_ij(τ) dτ for every edge active somewhere in the window.

        This is the weight of edge (i, j) in the integrated digraph (= −(∫L)_ij).
        """
        t0, T = _exact(t0_s), _exact(window_s)
        if t0 < 0 or T < 0:
            raise ValueError("window start and length must be >= 0")
        out: dict[Edge, Fraction] = {}
        for edges, dt in self._pieces(t0, t0 + T):
            for e in edges:
                out[e] = out.get(e, Fraction(0)) + dt
        return out

    def integrated_laplacian(
        self, t0_s: Number, window_s: Number, *, exact: bool = False
    ) -> NDArray:
        """∫_{t0}^{t0+T} L(τ) dτ; with ``exact=True`` an object array of Fractions."""
        w = self.edge_integrals(t0_s, window_s)
        n = self.n
        L = np.full((n, n), Fraction(0), dtype=object) if exact else np.zeros((n, n))
        for (i, j), v in w.items():
            a, b = self.index[i], self.index[j]
            val = v if exact else float(v)
            L[a, b] -= val
            L[a, a] += val
        return L

    def _pieces(self, t0: Fraction, t1: Fraction) -> Iterable[tuple[frozenset[Edge], Fraction]]:
        """Split [t0, t1) into (edges, length) pieces of constant graph."""
        P = self.period_s
        t = t0
        while t < t1:
            if not self.periodic and t >= P:
                assert self.tail is not None
                yield self.tail.edges, t1 - t
                return
            base = (t // P) * P if self.periodic else Fraction(0)
            local = t - base
            k = bisect.bisect_right(self.starts_s, local) - 1
            end = base + self.starts_s[k] + self.slots[k].duration_s
            stop = min(end, t1)
            yield self.slots[k].graph.edges, stop - t
            t = stop


def digraph_from_edges(
    edges: Sequence[Sequence[int]] | None, where: str = "edges", name: str = ""
) -> Digraph:
    """A :class:`Digraph` from ``[[i, j], ...]``; FieldError at ``where`` on duplicates."""
    seen: set[Edge] = set()
    for e in edges or ():
        if len(e) != 2:
            raise FieldError(where, f"an edge is a pair [i, j], got {list(e)}")
        pair = (int(e[0]), int(e[1]))
        if pair in seen:
            raise FieldError(where, f"duplicate edge [{pair[0]}, {pair[1]}]")
        seen.add(pair)
    return Digraph(frozenset(seen), name)


def circulant_schedule(n: int, offsets: Sequence[int], duration_s: Number | str) -> Schedule:
    """A periodic schedule in which every vehicle hears exactly one neighbour in each slot.

    Vehicles ``1..n`` sit on a logical ring; in slot k every vehicle i receives from the vehicle
    ``offsets[k]`` places before it, ``((i - 1 - offsets[k]) mod n) + 1``. Each slot is thus a
    permutation digraph: n edges, every vehicle hears one vehicle and is heard by one. Slot k's
    graph is gcd(n, offsets[k]) disjoint directed cycles, so it contains a spanning tree on its
    own only if gcd(n, offsets[k]) = 1; choose offsets sharing a factor with n for a network
    that is never connected at an instant (as the paper's).

    Parameters
    ----------
    n
        Number of vehicles (ids 1..n), at least 2.
    offsets
        One ring offset per slot, each in 1..n − 1, played in order (repeats are allowed).
    duration_s
        Length of every slot, s (exact; a float is taken exactly, prefer a Fraction or ``str``
        decimal such as ``"0.03"``).

    Returns
    -------
    Schedule
        The periodic schedule, slots named ``C<offset>``.

    Raises
    ------
    ValueError
        If ``n < 2``, ``offsets`` is empty or an offset is outside 1..n − 1.

    Notes
    -----
    **Assumption 3.** With m = ``len(offsets)`` slots of length d, the schedule satisfies
    Assumption 3 with T = m·d (one period) and δ = d if and only if gcd(n, offsets) = 1. A window
    of one period covers exactly d of every slot whatever its start (the part of a slot cut off
    at the window's start comes back at its end), so each edge integrates to d times the
    number of slots that hold it, at least d; the δ-edges are the union graph, the circulant
    digraph with connection set ``offsets``, which is strongly connected exactly when the
    offsets generate the integers mod n, i.e. when gcd(n, offsets) = 1 (otherwise the cosets of
    the subgroup they generate are never linked, and no T works).

    **Consensus is the mean.** Every slot Laplacian is I − P with P a permutation matrix, so
    1ᵀL(t) = 0 at all times: the fleet's mean virtual time is invariant under the coupling and
    the consensus weights (:func:`tcpf_core.theory.rates.consensus_weights`) are uniform.

    Examples
    --------
    >>> s = circulant_schedule(10, (2, 5, 6), "0.03")
    >>> sorted(s.slots[0].graph.edges)[:2], s.period_s
    ([(1, 9), (2, 10)], Fraction(9, 100))
    """
    if n < 2:
        raise ValueError(f"a circulant schedule needs at least 2 vehicles, got n = {n}")
    if not offsets:
        raise ValueError("a circulant schedule needs at least one offset (one slot)")
    for s in offsets:
        if not 1 <= s <= n - 1:
            raise ValueError(f"offset {s} is outside 1..{n - 1} (n = {n})")
    d = Fraction(duration_s) if isinstance(duration_s, str) else _exact(duration_s)
    slots = [([(i, (i - 1 - s) % n + 1) for i in range(1, n + 1)], d) for s in offsets]
    return Schedule.from_edge_lists(range(1, n + 1), slots, names=[f"C{s}" for s in offsets])
