"""Exact decision of the paper's Assumption 3 for piecewise-constant link schedules.

Assumption 3 (integral connectivity): for every window start t ≥ 0, the digraph of
∫_t^{t+T} L(τ) dτ contains a δ-spanning tree — a root that reaches every node along δ-edges,
edges (i, j) with ∫_t^{t+T} A_ij ≥ δ, following the direction information flows (j → i).

How it is decided
-----------------
*Exactly, with integers.* Slot durations, T and δ are rationals (read from the scenario as the
decimals written there); they are scaled by the least common denominator to integer *ticks*.
For one edge e, w_e(t) = ∫_t^{t+T} A_e is continuous and piecewise linear in t with slope
A_e(t+T) − A_e(t) ∈ {−1, 0, 1}; its breakpoints are the slot boundaries s and the points s − T.
So its *good set* {t : w_e(t) ≥ δ} is a finite union of closed intervals with integer ends
(a crossing of the integer level δ by an integer-valued line of slope ±1 is an integer), computed
exactly per edge. Equality w_e = δ counts as a δ-edge (the paper's "≥ δ"); no tolerance is used.

*Every window start, not only slot boundaries.* The δ-edge set is constant on the open
intervals between consecutive ends of good sets, and at an end point it is a superset of the sets
on both sides (good sets are closed). The open intervals are therefore the worst cases: a sweep
over the good-set ends visits each of them once, in time order, and tests for a spanning tree
only after an edge has left the set (a set that only grew cannot fail). A spanning arborescence
found earlier is reused while none of its edges leaves, so most tests cost O(1).

A periodic schedule is swept over one period of window starts; a finite schedule over the
slots, after which every window lies in the tail graph, checked once.

On top of the decision: the largest δ for a given T (δ*(T) = min_t of the best bottleneck of a
spanning tree, a multiple of 1/(2·ticks) — found by exact bisection), the window where it is
attained (the *worst window*, whose tree is returned as the witness), and the smallest T for a
given δ (T_min, also a multiple of half a tick, by exact bisection: the condition is monotone in T
and in δ).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from tcpf_core.topology import Edge, Schedule

__all__ = [
    "Assumption3Result",
    "Witness",
    "check_assumption3",
    "max_delta",
    "min_window",
    "spanning_tree",
    "window_margin",
]


# ------------------------------------------------------------------------------------ results


@dataclass(frozen=True)
class Witness:
    """A δ-spanning tree of one integrated window, or the reason there is none."""

    window_start_s: Fraction
    """Start t of the window [t, t + T]."""
    root: int
    """Root vehicle (for a failure: the root reaching the most vehicles)."""
    tree: tuple[Edge, ...]
    """Tree edges (i, j), i receives from j, each with ∫A_ij ≥ δ; spans ``reached``."""
    unreachable: tuple[int, ...]
    """Vehicles the root cannot reach along δ-edges (empty for a spanning tree)."""
    edge_weights_s: tuple[tuple[Edge, Fraction], ...]
    """∫_t^{t+T} A_ij of the tree edges (exact)."""


@dataclass(frozen=True)
class Assumption3Result:
    """Outcome of :func:`check_assumption3`."""

    holds: bool
    """Whether every window [t, t+T], t ≥ 0, contains a δ-spanning tree."""
    T_s: Fraction
    """Window length T used."""
    delta_s: Fraction
    """Threshold δ used."""
    delta_star_s: Fraction
    """Largest δ for which the assumption holds with this T (0 if none)."""
    witness: Witness | None
    """If it holds: the tree at the worst window (where δ* is attained)."""
    first_failure_s: Fraction | None
    """If it fails: infimum of failing window starts (windows just after it fail)."""
    first_failing_interval_s: tuple[Fraction, Fraction] | None
    """If it fails: the first open interval (a, b) of window starts that fail (all but
    isolated instants on the tick grid, where an edge's integral may touch δ and leave it at
    once: a window that fails at every instant around it is still a failure)."""
    counterexample: Witness | None
    """If it fails: a failing window and the vehicles its best root cannot reach."""
    windows_tested: int
    """Open intervals of window starts whose edge sets were tested."""


# ------------------------------------------------------------------------------------ graph


def spanning_tree(
    nodes: Iterable[int], edges: Iterable[Edge], *, best_root: bool = True
) -> tuple[int, dict[int, int], set[int]]:
    """A directed spanning tree (information flowing j → i along edges (i, j)), if one exists.

    Returns ``(root, parent, unreachable)``: ``parent[i] = j`` for each tree edge (i, j); a
    spanning tree exists iff ``unreachable`` is empty. When none exists, the root returned is
    one that reaches the most nodes (``best_root=False`` skips that search, which costs one
    breadth-first search per node, and returns the first candidate).
    """
    nodes = list(nodes)
    out: dict[int, list[int]] = {v: [] for v in nodes}
    for i, j in edges:
        out[j].append(i)
    # Candidate root: the last node to start a DFS tree in a full DFS ("mother vertex").
    seen: set[int] = set()
    candidate = nodes[0]
    for v in nodes:
        if v in seen:
            continue
        candidate = v
        stack = [v]
        seen.add(v)
        while stack:
            u = stack.pop()
            for w in out[u]:
                if w not in seen:
                    seen.add(w)
                    stack.append(w)
    parent = _bfs_tree(candidate, out)
    if len(parent) + 1 == len(nodes):
        return candidate, parent, set()
    if not best_root:
        reached = set(parent) | {candidate}
        return candidate, parent, {v for v in nodes if v not in reached}
    # No spanning tree: report the root that reaches the most nodes.
    best_root, best_parent = candidate, parent
    for v in nodes:
        p = _bfs_tree(v, out)
        if len(p) > len(best_parent):
            best_root, best_parent = v, p
    reached = set(best_parent) | {best_root}
    return best_root, best_parent, {v for v in nodes if v not in reached}


def _bfs_tree(root: int, out: dict[int, list[int]]) -> dict[int, int]:
    parent: dict[int, int] = {}
    frontier = [root]
    visited = {root}
    while frontier:
        nxt = []
        for u in frontier:
            for w in out[u]:
                if w not in visited:
                    visited.add(w)
                    parent[w] = u
                    nxt.append(w)
        frontier = nxt
    return parent


# ------------------------------------------------------------------------------------ ticks


def _lcm_den(values: Iterable[Fraction]) -> int:
    d = 1
    for v in values:
        d = math.lcm(d, v.denominator)
    return d


@dataclass(frozen=True)
class _Grid:
    """A schedule in integer ticks of 1/scale s; each edge's activity runs as flat arrays."""

    scale: int
    horizon: int  # period (periodic) or end of the finite part, ticks
    periodic: bool
    n: int
    edges: tuple[tuple[int, int], ...]  # edge index -> (i, j) as node indices
    run_edge: np.ndarray  # per run: edge index (runs sorted by edge, then start)
    run_s: np.ndarray
    run_e: np.ndarray
    run_cum: np.ndarray  # active ticks of the edge before this run
    run_key: np.ndarray  # run_edge * (horizon + 1) + run_s, sorted
    active: np.ndarray  # per edge: active ticks in one pass of the slots
    in_tail: np.ndarray  # per edge: whether the tail graph holds it (finite schedules)


def _grid(schedule: Schedule, scale: int) -> _Grid:
    index = schedule.index
    starts, ends, t = [], [], 0
    for slot in schedule.slots:
        ticks = slot.duration_s * scale
        if ticks.denominator != 1:
            raise AssertionError("scale does not make every duration an integer")
        starts.append(t)
        t += int(ticks)
        ends.append(t)
    tail = schedule.tail.edges if schedule.tail is not None else frozenset()
    edge_list = sorted(schedule.union_edges)
    eidx = {e: k for k, e in enumerate(edge_list)}
    runs: list[list[list[int]]] = [[] for _ in edge_list]
    for k, slot in enumerate(schedule.slots):
        for e in slot.graph.edges:
            r = runs[eidx[e]]
            if r and r[-1][1] == starts[k]:
                r[-1][1] = ends[k]  # merge with the previous run
            else:
                r.append([starts[k], ends[k]])
    if (len(edge_list) + 1) * (4 * t + 4) ** 2 >= 2**62:
        raise ValueError(
            "the schedule's durations need more than 64-bit integer ticks; "
            "use durations with fewer decimal places"
        )
    r_edge, r_s, r_e, r_cum = [], [], [], []
    active = np.zeros(len(edge_list), dtype=np.int64)
    for k, r in enumerate(runs):
        acc = 0
        for a, b in r:
            r_edge.append(k)
            r_s.append(a)
            r_e.append(b)
            r_cum.append(acc)
            acc += b - a
        active[k] = acc
    run_edge = np.array(r_edge, dtype=np.int64)
    run_s = np.array(r_s, dtype=np.int64)
    return _Grid(
        scale=scale,
        horizon=t,
        periodic=schedule.periodic,
        n=schedule.n,
        edges=tuple((index[i], index[j]) for i, j in edge_list),
        run_edge=run_edge,
        run_s=run_s,
        run_e=np.array(r_e, dtype=np.int64),
        run_cum=np.array(r_cum, dtype=np.int64),
        run_key=run_edge * (t + 1) + run_s,
        active=active,
        in_tail=np.array([e in tail for e in edge_list], dtype=bool),
    )


def _cumulative(g: _Grid, e: np.ndarray, x: np.ndarray) -> np.ndarray:
    """∫_0^x A_e in ticks, vectorised over (edge index, x ≥ 0) pairs."""
    H = g.horizon
    if g.periodic:
        q, r = np.divmod(x, H)
        base = q * g.active[e]
    else:
        r = np.minimum(x, H)
        base = np.where(g.in_tail[e], np.maximum(x - H, 0), 0)
    pos = np.searchsorted(g.run_key, e * (H + 1) + r, side="right") - 1
    safe = np.maximum(pos, 0)
    valid = (pos >= 0) & (g.run_edge[safe] == e) if len(g.run_edge) else np.zeros_like(e, bool)
    if not len(g.run_edge):
        return base
    local = g.run_cum[safe] + np.minimum(r, g.run_e[safe]) - g.run_s[safe]
    return base + np.where(valid, local, 0)


@dataclass(frozen=True)
class _Profiles:
    """Every edge's w_e(t) = ∫_t^{t+T} A_e on t ∈ [0, horizon], as linear segments."""

    T: int
    edge: np.ndarray
    x0: np.ndarray
    x1: np.ndarray
    w0: np.ndarray
    w1: np.ndarray


def _profiles(g: _Grid, T: int) -> _Profiles:
    H = g.horizon
    m = len(g.edges)
    all_edges = np.arange(m, dtype=np.int64)
    cand_e = [np.repeat(all_edges, 2)]
    cand_x = [np.tile(np.array([0, H], dtype=np.int64), m)]
    for pts in (g.run_s, g.run_e):
        for shift in (0, T):
            x = pts - shift
            x = np.mod(x, H) if g.periodic else x
            cand_e.append(g.run_edge)
            cand_x.append(x)
    if not g.periodic:  # the tail starts at H for every edge
        cand_e.append(all_edges)
        cand_x.append(np.full(m, H - T, dtype=np.int64))
    e = np.concatenate(cand_e)
    x = np.concatenate(cand_x)
    keep = (x >= 0) & (x <= H)
    key = np.unique(e[keep] * (H + 1) + x[keep])
    e, x = np.divmod(key, H + 1)
    w = _cumulative(g, e, x + T) - _cumulative(g, e, x)
    same = e[1:] == e[:-1]
    return _Profiles(T, e[:-1][same], x[:-1][same], x[1:][same], w[:-1][same], w[1:][same])


def _good_intervals(p: _Profiles, delta: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maximal non-degenerate intervals [a, b] of window starts where w_e ≥ δ, all edges.

    Returns ``(edge, a, b)`` arrays. A crossing of the integer level δ by a segment of slope
    ±1 with integer ends is an integer: the divisions below are exact.
    """
    x0, x1, w0, w1 = p.x0, p.x1, p.w0, p.w1
    g0, g1 = w0 >= delta, w1 >= delta
    keep = g0 | g1
    dx = x1 - x0
    dw = np.where(w1 != w0, w1 - w0, 1)
    a = np.where(g0, x0, x1 - (w1 - delta) * dx // dw)
    b = np.where(g1, x1, x0 + (delta - w0) * dx // dw)
    e, a, b = p.edge[keep], a[keep], b[keep]
    if not len(e):
        return e, a, b
    # Merge pieces of the same edge that touch (segments are ordered by edge, then x).
    start = np.ones(len(e), dtype=bool)
    start[1:] = (e[1:] != e[:-1]) | (a[1:] != b[:-1])
    first = np.flatnonzero(start)
    last = np.append(first[1:] - 1, len(e) - 1)
    e, a, b = e[first], a[first], b[last]
    nondeg = b > a
    return e[nondeg], a[nondeg], b[nondeg]


# ------------------------------------------------------------------------------------ sweep


class _Arborescence:
    """A spanning arborescence of a changing edge set, repaired locally when an edge leaves.

    Nodes are indices 0..n-1; edge (i, j) means i hears j (the tree edge j → i).
    """

    def __init__(self, n: int) -> None:
        self.n = n
        self.hears: list[set[int]] = [set() for _ in range(n)]
        self.parent: list[int] = [-1] * n
        self.children: list[set[int]] = [set() for _ in range(n)]
        self.valid = False
        self.orphans: list[int] = []
        self.rebuilds = 0

    def add(self, i: int, j: int) -> None:
        self.hears[i].add(j)

    def remove(self, i: int, j: int) -> None:
        self.hears[i].discard(j)
        if self.valid and self.parent[i] == j:
            self.orphans.append(i)

    def spans(self) -> bool:
        """Whether the current edge set contains a spanning arborescence (kept in the tree)."""
        if self.valid and not self.orphans:
            return True
        if self.valid and self._repair():
            return True
        return self._rebuild()

    def _subtree(self, v: int) -> set[int]:
        out, stack = {v}, [v]
        while stack:
            for c in self.children[stack.pop()]:
                if c not in out:
                    out.add(c)
                    stack.append(c)
        return out

    def _repair(self) -> bool:
        orphans = list(dict.fromkeys(self.orphans))
        self.orphans = []
        for o in orphans:
            self.children[self.parent[o]].discard(o)
            self.parent[o] = -1
        detached: set[int] = set()
        for o in orphans:
            detached |= self._subtree(o)
        pending = orphans
        while pending:
            still = []
            for o in pending:
                k = next((k for k in self.hears[o] if k not in detached), None)
                if k is None:
                    still.append(o)
                    continue
                self.parent[o] = k
                self.children[k].add(o)
                detached -= self._subtree(o)
            if len(still) == len(pending):
                self.valid = False
                return False
            pending = still
        return True

    def _rebuild(self) -> bool:
        self.rebuilds += 1
        self.orphans = []
        edges = [(i, j) for i in range(self.n) for j in self.hears[i]]
        _root, parent, unreached = spanning_tree(range(self.n), edges, best_root=False)
        self.parent = [-1] * self.n
        self.children = [set() for _ in range(self.n)]
        for i, j in parent.items():
            self.parent[i] = j
            self.children[j].add(i)
        self.valid = not unreached
        return self.valid


@dataclass(frozen=True)
class _Sweep:
    holds: bool
    failing: tuple[int, int] | None  # open interval (a, b) of window starts, ticks
    tested: int
    scale: int


def _sweep_profiles(g: _Grid, p: _Profiles, delta: int) -> _Sweep:
    H = g.horizon
    if g.n == 1:
        return _Sweep(True, None, 0, g.scale)
    e, a, b = _good_intervals(p, delta)
    k = len(e)
    times = np.concatenate([b, a])
    edges = np.concatenate([e, e])
    adds = np.concatenate([np.zeros(k, dtype=bool), np.ones(k, dtype=bool)])
    order = np.argsort(times, kind="stable")
    t_list = times[order].tolist()
    e_list = edges[order].tolist()
    add_list = adds[order].tolist()
    if not t_list or t_list[0] > 0:
        # No edge is good right after t = 0: the empty graph fails (n > 1).
        return _Sweep(False, (0, t_list[0] if t_list else H), 1, g.scale)
    tree = _Arborescence(g.n)
    pairs = g.edges
    removed = True
    tested = 0
    m = len(t_list)
    q = 0
    while q < m:
        x = t_list[q]
        while q < m and t_list[q] == x:
            i, j = pairs[e_list[q]]
            if add_list[q]:
                tree.add(i, j)
            else:
                tree.remove(i, j)
                removed = True
            q += 1
        nxt = t_list[q] if q < m else H
        if x >= H or nxt <= x or not removed:
            continue
        tested += 1
        if not tree.spans():
            return _Sweep(False, (x, nxt), tested, g.scale)
        removed = False
    if not g.periodic:
        # Every window starting at or after the end of the finite part lies in the tail.
        tested += 1
        tail = [pairs[k] for k in np.flatnonzero(g.in_tail)] if delta <= p.T else []
        if spanning_tree(range(g.n), tail, best_root=False)[2]:
            return _Sweep(False, (H, H + 1), tested, g.scale)
    return _Sweep(True, None, tested, g.scale)


def _sweep(schedule: Schedule, T: Fraction, delta: Fraction) -> _Sweep:
    scale = _lcm_den([*(s.duration_s for s in schedule.slots), T, delta])
    g = _grid(schedule, scale)
    return _sweep_profiles(g, _profiles(g, int(T * scale)), int(delta * scale))


def _holds(schedule: Schedule, T: Fraction, delta: Fraction) -> bool:
    return _sweep(schedule, T, delta).holds


def _witness(schedule: Schedule, t: Fraction, T: Fraction, delta: Fraction) -> Witness:
    w = schedule.edge_integrals(t, T)
    good = [e for e, v in w.items() if v >= delta]
    root, parent, unreached = spanning_tree(schedule.vehicle_ids, good)
    tree = tuple(sorted((i, j) for i, j in parent.items()))
    return Witness(
        window_start_s=t,
        root=root,
        tree=tree,
        unreachable=tuple(sorted(unreached)),
        edge_weights_s=tuple((e, w[e]) for e in tree),
    )


# ------------------------------------------------------------------------------------ public


def _exact(x: Fraction | int | float | str) -> Fraction:
    if isinstance(x, float):
        # A float given by a caller: take the decimal it prints as (0.03 -> 3/100).
        return Fraction(repr(x))
    return Fraction(x)


def _analysis(schedule: Schedule, T: Fraction, *dens: int) -> tuple[_Grid, _Profiles, int]:
    """Grid and edge profiles for window T, fine enough for δ* (and the given denominators).

    Returns ``(grid, profiles, h_ticks)`` where h = 1/(2·lcm(durations, T)) is the grid on which
    δ* and the margin's vertices lie, and h_ticks (a multiple of 4) is h in grid ticks.
    """
    base = 2 * _lcm_den([*(s.duration_s for s in schedule.slots), T])
    scale = math.lcm(4 * base, *dens)
    g = _grid(schedule, scale)
    return g, _profiles(g, int(T * scale)), scale // base


def _delta_star(schedule: Schedule, g: _Grid, p: _Profiles, h_ticks: int) -> tuple[int, Fraction]:
    """δ* in units of h, and a window start where the margin equals it."""
    kmax = p.T // h_ticks
    if _sweep_profiles(g, p, kmax * h_ticks).holds:
        lo = kmax
    elif not _sweep_profiles(g, p, h_ticks).holds:
        lo = 0
    else:
        lo, hi = 1, kmax
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if _sweep_profiles(g, p, mid * h_ticks).holds:
                lo = mid
            else:
                hi = mid
    return lo, _worst_window(schedule, g, p, lo, h_ticks)


def max_delta(schedule: Schedule, T_s: Fraction | float | str) -> tuple[Fraction, Fraction]:
    """Largest δ for which Assumption 3 holds with window T, and a window where it is attained.

    δ* is a multiple of h = 1/(2·lcm of the denominators of the durations and T), found by exact
    bisection over those multiples. Returns ``(delta_star, worst_window_start)``, where the
    margin (:func:`window_margin`) of the window equals δ*; δ* = 0 when some window has no
    spanning tree at all.
    """
    T = _exact(T_s)
    if T <= 0:
        raise ValueError(f"T must be > 0, got {T}")
    g, p, h_ticks = _analysis(schedule, T)
    k, worst = _delta_star(schedule, g, p, h_ticks)
    return Fraction(k * h_ticks, g.scale), worst


def window_margin(
    schedule: Schedule, t_s: Fraction | float | str, T_s: Fraction | float | str
) -> Fraction:
    """β(t): the largest δ for which the window [t, t+T] contains a δ-spanning tree (exact).

    The bottleneck (smallest edge integral) of the best spanning tree of the integrated digraph;
    0 if it has no spanning tree at all.
    """
    w = schedule.edge_integrals(_exact(t_s), _exact(T_s))
    values = sorted(set(w.values()))
    nodes = schedule.vehicle_ids
    lo, hi = -1, len(values) - 1  # largest k with a tree among edges >= values[k]
    while lo < hi:
        mid = (lo + hi + 1) // 2
        good = [e for e, v in w.items() if v >= values[mid]]
        if spanning_tree(nodes, good, best_root=False)[2]:
            hi = mid - 1
        else:
            lo = mid
    return values[lo] if lo >= 0 else Fraction(0)


def _worst_window(
    schedule: Schedule, g: _Grid, p: _Profiles, k_star: int, h_ticks: int
) -> Fraction:
    """A window start t with window_margin(t) = δ* = k_star·h exactly.

    The margin β(t) is continuous and piecewise linear with slopes in {−1, 0, 1}, vertices on
    the grid h and vertex values on that grid. The set {β < δ* + h/4} therefore lies within
    h/4 of points where β = δ*, one of which is a grid point; the first failing interval of the
    sweep at δ* + h/4 brackets it, and the grid points around it are evaluated exactly.
    """
    sw = _sweep_profiles(g, p, k_star * h_ticks + h_ticks // 4)
    if sw.failing is None:  # pragma: no cover - δ* + h/4 must fail by maximality of δ*
        raise AssertionError("δ* is not maximal")
    T = Fraction(p.T, g.scale)
    h = Fraction(h_ticks, g.scale)
    a = Fraction(sw.failing[0], g.scale)
    b = Fraction(sw.failing[1], g.scale)
    candidates = {(a + b) / 2}
    k = math.floor((a - h) / h)
    while k * h <= b + h:
        candidates.add(k * h)
        k += 1
    if schedule.periodic:
        candidates = {c % schedule.period_s for c in candidates}
    candidates = {c for c in candidates if c >= 0}
    return min(sorted(candidates), key=lambda c: window_margin(schedule, c, T))


def min_window(schedule: Schedule, delta_s: Fraction | float | str) -> Fraction | None:
    """Smallest T for which Assumption 3 holds with threshold δ (``None``: no T works).

    T_min is a multiple of half a tick; it is found by exact bisection (the condition is
    monotone in T) between δ and a T at which every edge of the period's union graph is a δ-edge
    in every window.
    """
    delta = _exact(delta_s)
    if delta <= 0:
        raise ValueError(f"delta must be > 0, got {delta}")
    nodes = schedule.vehicle_ids
    if len(nodes) == 1:
        return delta
    if schedule.periodic:
        union = schedule.union_edges
        if spanning_tree(nodes, union)[2]:
            return None
        P = schedule.period_s
        per_edge: dict[Edge, Fraction] = {}
        for s in schedule.slots:
            for e in s.graph.edges:
                per_edge[e] = per_edge.get(e, Fraction(0)) + s.duration_s
        a_min = min(per_edge.values())
        upper = P * (math.ceil(delta / a_min) + 1)
    else:
        assert schedule.tail is not None
        if spanning_tree(nodes, schedule.tail.edges)[2]:
            return None
        upper = schedule.period_s + delta
    base = _lcm_den([*(s.duration_s for s in schedule.slots), delta, upper]) * 2
    g = _grid(schedule, base)
    d = int(delta * base)

    def holds(T_ticks: int) -> bool:
        return _sweep_profiles(g, _profiles(g, T_ticks), d).holds

    lo, hi = d, int(upper * base)  # T ∈ [δ, upper], in ticks of 1/base
    if not holds(hi):  # pragma: no cover - by construction
        raise AssertionError("upper bound for T_min does not hold")
    if holds(lo):
        return Fraction(lo, base)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if holds(mid):
            hi = mid
        else:
            lo = mid
    return Fraction(hi, base)


def check_assumption3(
    schedule: Schedule,
    T_s: Fraction | float | str,
    delta_s: Fraction | float | str,
) -> Assumption3Result:
    """Decide Assumption 3 for ``schedule`` with window ``T_s`` and threshold ``delta_s``.

    Parameters
    ----------
    schedule
        The link schedule.
    T_s, delta_s
        Window length and threshold, seconds (exact rationals; a float is taken as the decimal
        it prints as).

    Returns
    -------
    Assumption3Result
        The verdict; on success the tree of the worst window (where the largest admissible δ,
        δ*, is attained); on failure the first failing window start and the vehicles the best
        root cannot reach there.
    """
    T, delta = _exact(T_s), _exact(delta_s)
    if T <= 0:
        raise ValueError(f"T must be > 0, got {T}")
    if delta <= 0:
        raise ValueError(f"delta must be > 0, got {delta}")
    g, p, h_ticks = _analysis(schedule, T, delta.denominator)
    sw = _sweep_profiles(g, p, int(delta * g.scale))
    k_star, worst = _delta_star(schedule, g, p, h_ticks)
    delta_star = Fraction(k_star * h_ticks, g.scale)
    if sw.holds:
        witness = _witness(schedule, worst, T, delta)
        return Assumption3Result(True, T, delta, delta_star, witness, None, None, None, sw.tested)
    assert sw.failing is not None
    a, b = sw.failing
    counter = _witness(schedule, Fraction(a + b, 2 * g.scale), T, delta)
    if not counter.unreachable:
        # The midpoint is one of the isolated instants where an edge's integral touches δ
        # (they lie on the tick grid): half a tick after it fails (b - a >= 2 ticks then).
        counter = _witness(schedule, Fraction(a + b + 1, 2 * g.scale), T, delta)
    interval = (Fraction(a, g.scale), Fraction(b, g.scale))
    return Assumption3Result(
        False, T, delta, delta_star, None, interval[0], interval, counter, sw.tested
    )
