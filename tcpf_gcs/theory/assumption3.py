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

import bisect
import math
from collections.abc import Iterable
from dataclasses import dataclass
from fractions import Fraction

from tcpf_gcs.topology import Edge, Schedule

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
    """If it fails: the first open interval (a, b) of window starts that all fail."""
    counterexample: Witness | None
    """If it fails: a failing window and the vehicles its best root cannot reach."""
    windows_tested: int
    """Open intervals of window starts whose edge sets were tested."""


# ------------------------------------------------------------------------------------ graph


def spanning_tree(
    nodes: Iterable[int], edges: Iterable[Edge]
) -> tuple[int, dict[int, int], set[int]]:
    """A directed spanning tree (information flowing j → i along edges (i, j)), if one exists.

    Returns ``(root, parent, unreachable)``: ``parent[i] = j`` for each tree edge (i, j); a
    spanning tree exists iff ``unreachable`` is empty. When none exists, the root returned is
    one that reaches the most nodes.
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


@dataclass(frozen=True)
class _Ticks:
    """A schedule in integer ticks of 1/scale seconds."""

    scale: int
    starts: tuple[int, ...]
    ends: tuple[int, ...]
    horizon: int  # period (periodic) or end of the finite part
    runs: dict[Edge, tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]]
    # per edge: run starts, run ends, active ticks before each run
    active: dict[Edge, int]  # active ticks per period / in the finite part
    tail: frozenset[Edge]
    periodic: bool


def _lcm_den(values: Iterable[Fraction]) -> int:
    d = 1
    for v in values:
        d = math.lcm(d, v.denominator)
    return d


def _to_ticks(schedule: Schedule, extra: Iterable[Fraction]) -> _Ticks:
    durations = [s.duration_s for s in schedule.slots]
    scale = _lcm_den([*durations, *extra])
    starts, ends, t = [], [], 0
    for d in durations:
        starts.append(t)
        t += int(d * scale)
        ends.append(t)
    runs_s: dict[Edge, list[int]] = {}
    runs_e: dict[Edge, list[int]] = {}
    for k, slot in enumerate(schedule.slots):
        for e in slot.graph.edges:
            rs, re_ = runs_s.setdefault(e, []), runs_e.setdefault(e, [])
            if re_ and re_[-1] == starts[k]:
                re_[-1] = ends[k]  # merge with the previous run
            else:
                rs.append(starts[k])
                re_.append(ends[k])
    runs: dict[Edge, tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]] = {}
    active: dict[Edge, int] = {}
    for e, rs in runs_s.items():
        re_ = runs_e[e]
        cum, acc = [], 0
        for a, b in zip(rs, re_, strict=True):
            cum.append(acc)
            acc += b - a
        runs[e] = (tuple(rs), tuple(re_), tuple(cum))
        active[e] = acc
    tail = schedule.tail.edges if schedule.tail is not None else frozenset()
    return _Ticks(scale, tuple(starts), tuple(ends), t, runs, active, tail, schedule.periodic)


def _cumulative(tk: _Ticks, e: Edge, x: int) -> int:
    """∫_0^x A_e in ticks (x ≥ 0)."""
    horizon = tk.horizon
    base = 0
    if tk.periodic:
        q, x = divmod(x, horizon)
        base = q * tk.active.get(e, 0)
    elif x > horizon:
        extra = x - horizon
        return tk.active.get(e, 0) + (extra if e in tk.tail else 0)
    r = tk.runs.get(e)
    if r is None:
        return base
    rs, re_, cum = r
    k = bisect.bisect_right(rs, x) - 1
    if k < 0:
        return base
    return base + cum[k] + min(x, re_[k]) - rs[k]


def _good_intervals(
    tk: _Ticks, e: Edge, T: int, delta: int, lo: int, hi: int
) -> list[tuple[int, int]]:
    """Maximal non-degenerate intervals of t ∈ [lo, hi] with w_e(t) ≥ δ (integer ends)."""
    bounds: set[int] = {lo, hi}
    horizon = tk.horizon
    r = tk.runs.get(e)
    pts: list[int] = []
    if r is not None:
        pts.extend(r[0])
        pts.extend(r[1])
    if not tk.periodic:
        pts.append(horizon)
    for p in pts:
        for c in (p, p - T):
            if tk.periodic:
                c %= horizon
                for cc in (c, c + horizon):
                    if lo <= cc <= hi:
                        bounds.add(cc)
            elif lo <= c <= hi:
                bounds.add(c)
    xs = sorted(bounds)
    ws = [_cumulative(tk, e, x + T) - _cumulative(tk, e, x) for x in xs]
    out: list[tuple[int, int]] = []
    cur: list[int] | None = None
    for k in range(len(xs) - 1):
        x0, x1, w0, w1 = xs[k], xs[k + 1], ws[k], ws[k + 1]
        if w0 >= delta and w1 >= delta:
            a, b = x0, x1
        elif w0 >= delta:  # falling through δ
            a, b = x0, x0 + _cross(x0, x1, w0, w1, delta)
        elif w1 >= delta:  # rising through δ
            a, b = x0 + _cross(x0, x1, w0, w1, delta), x1
        else:
            if cur is not None:
                out.append((cur[0], cur[1]))
                cur = None
            continue
        if cur is not None and cur[1] == a:
            cur[1] = b
        else:
            if cur is not None:
                out.append((cur[0], cur[1]))
            cur = [a, b]
        if b < x1:  # the good piece ends inside this segment
            out.append((cur[0], cur[1]))
            cur = None
    if cur is not None:
        out.append((cur[0], cur[1]))
    return [(a, b) for a, b in out if b > a]


def _cross(x0: int, x1: int, w0: int, w1: int, delta: int) -> int:
    """Offset from x0 where the line through (x0, w0), (x1, w1) reaches δ (exact integer)."""
    num = (delta - w0) * (x1 - x0)
    den = w1 - w0
    q, rem = divmod(num, den)
    if rem:
        raise AssertionError("edge integral crossing off the tick grid")  # cannot happen
    return q


# ------------------------------------------------------------------------------------ sweep


@dataclass(frozen=True)
class _Sweep:
    holds: bool
    failing: tuple[int, int] | None  # open interval (a, b) of window starts, ticks
    tested: int


def _sweep(schedule: Schedule, T: Fraction, delta: Fraction) -> tuple[_Sweep, _Ticks]:
    tk = _to_ticks(schedule, (T, delta))
    Ti, di = int(T * tk.scale), int(delta * tk.scale)
    nodes = list(schedule.vehicle_ids)
    if len(nodes) == 1:
        return _Sweep(True, None, 0), tk
    hi = tk.horizon
    events: dict[int, tuple[list[Edge], list[Edge]]] = {}
    for e in sorted(set(tk.runs) | set(tk.tail)):
        for a, b in _good_intervals(tk, e, Ti, di, 0, hi):
            events.setdefault(a, ([], []))[0].append(e)
            events.setdefault(b, ([], []))[1].append(e)
    times = sorted(events)
    if not times or times[0] > 0:
        # No edge is good right after t = 0: the empty graph fails (n > 1).
        return _Sweep(False, (0, times[0] if times else hi), 1), tk
    current: set[Edge] = set()
    parent: dict[int, int] | None = None
    removed_since_check = True
    tested = 0
    for k, x in enumerate(times):
        adds, removes = events[x]
        for e in removes:
            current.discard(e)
            if parent is not None and parent.get(e[0]) == e[1]:
                parent = None
        if removes:
            removed_since_check = True
        for e in adds:
            current.add(e)
        nxt = times[k + 1] if k + 1 < len(times) else hi
        if x >= hi or nxt <= x:
            continue
        if removed_since_check:
            tested += 1
            if parent is None:
                _root, p, unreached = spanning_tree(nodes, current)
                if unreached:
                    return _Sweep(False, (x, nxt), tested), tk
                parent = p
            removed_since_check = False
    if not tk.periodic:
        # Every window starting at or after the end of the finite part lies in the tail.
        tested += 1
        tail_edges = tk.tail if Ti >= di else frozenset()
        _root, _p, unreached = spanning_tree(nodes, tail_edges)
        if unreached:
            return _Sweep(False, (hi, hi + 1), tested), tk
    return _Sweep(True, None, tested), tk


def _holds(schedule: Schedule, T: Fraction, delta: Fraction) -> bool:
    return _sweep(schedule, T, delta)[0].holds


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


def max_delta(schedule: Schedule, T_s: Fraction | float | str) -> tuple[Fraction, Fraction | None]:
    """Largest δ for which Assumption 3 holds with window T, and a window where it is attained.

    Returns ``(delta_star, worst_window_start)``; ``(0, t)`` with a window that has no
    spanning tree at all when no δ > 0 works.
    """
    T = _exact(T_s)
    if T <= 0:
        raise ValueError(f"T must be > 0, got {T}")
    # δ* is a multiple of 1/(2·scale): bisect over those integers in [0, 2·scale·T].
    base = _lcm_den([*(s.duration_s for s in schedule.slots), T]) * 2
    lo, hi = 0, int(T * base)  # holds at lo/base (vacuous at 0), test upward
    if _holds(schedule, T, T):
        return T, _worst_window(schedule, T, T, base)
    if not _holds(schedule, T, Fraction(1, base)):
        return Fraction(0), _worst_window(schedule, T, Fraction(0), base)
    lo = 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _holds(schedule, T, Fraction(mid, base)):
            lo = mid
        else:
            hi = mid
    delta_star = Fraction(lo, base)
    return delta_star, _worst_window(schedule, T, delta_star, base)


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
        if spanning_tree(nodes, [e for e, v in w.items() if v >= values[mid]])[2]:
            hi = mid - 1
        else:
            lo = mid
    return values[lo] if lo >= 0 else Fraction(0)


def _worst_window(schedule: Schedule, T: Fraction, delta_star: Fraction, base: int) -> Fraction:
    """A window start t with window_margin(t) = δ* exactly.

    The margin β(t) is continuous and piecewise linear with slopes in {−1, 0, 1}, vertices on
    the grid h = 1/base and vertex values on that grid. The set {β < δ* + h/4} therefore lies
    within h/4 of points where β = δ*, one of which is a grid point; the first failing interval
    of the sweep at δ* + h/4 brackets it, and the grid points around it are evaluated exactly.
    """
    h = Fraction(1, base)
    sw, tk = _sweep(schedule, T, delta_star + h / 4)
    if sw.failing is None:  # pragma: no cover - δ* + h/4 must fail by maximality of δ*
        raise AssertionError("δ* is not maximal")
    a = Fraction(sw.failing[0], tk.scale)
    b = Fraction(sw.failing[1], tk.scale)
    candidates = {(a + b) / 2}
    k = math.floor((a - h) / h)
    while k * h <= b + h:
        candidates.add(k * h)
        k += 1
    if schedule.periodic:
        P = schedule.period_s
        candidates = {c % P for c in candidates}
    candidates = {c for c in candidates if c >= 0}
    best = min(sorted(candidates), key=lambda c: window_margin(schedule, c, T))
    return best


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
    lo, hi = int(delta * base), int(upper * base)  # T ∈ [δ, upper]
    if not _holds(schedule, Fraction(hi, base), delta):  # pragma: no cover - by construction
        raise AssertionError("upper bound for T_min does not hold")
    if _holds(schedule, Fraction(lo, base), delta):
        return Fraction(lo, base)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _holds(schedule, Fraction(mid, base), delta):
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
    sw, tk = _sweep(schedule, T, delta)
    delta_star, worst = max_delta(schedule, T)
    if sw.holds:
        assert worst is not None
        witness = _witness(schedule, worst, T, delta)
        return Assumption3Result(True, T, delta, delta_star, witness, None, None, None, sw.tested)
    assert sw.failing is not None
    a, b = sw.failing
    sample = Fraction(a + b, 2 * tk.scale)
    counter = _witness(schedule, sample, T, delta)
    interval = (Fraction(a, tk.scale), Fraction(b, tk.scale))
    return Assumption3Result(
        False, T, delta, delta_star, None, interval[0], interval, counter, sw.tested
    )
