"""One vehicle's coordination: the link schedule applied on receive, and γ integrated.

:class:`LinkEmulator` decides, sample by sample, what vehicle i hears from each neighbour j:
the schedule first (a γ_j that arrives while edge (i, j) is inactive at mission time is
dropped), then optional random loss, after an optional fixed delay plus Gaussian jitter (all
seeded per link). Every decision is counted per link.

:class:`Coordinator` integrates the law γ̈_i = −b(γ̇_i − γ̇_d) − aΣ_j(γ_i − γ_j) + ᾱ_i with
fixed-step RK4 at the agent's rate, cutting steps at schedule switches so that the neighbour set
is constant over every step (the same rule as the fleet integrator). It uses a neighbour's
latest delivered sample only while the edge is active and the sample is fresh (younger than
``stale_timeout_s``, so a dead vehicle is not a frozen anchor), extrapolated to the stage time
with the sample's own γ̇_j (``extrapolate``; it removes most of the effect of transport delay).
"""

from __future__ import annotations

import bisect
import collections
import heapq
import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field

from tcpf_core.coordination import Gains, PaceProfile, coordination_accel
from tcpf_core.topology import Schedule

_NOBODY: frozenset[int] = frozenset()

LATENCY_WINDOW = 20_000
"""Latency samples kept per link (the most recent)."""

__all__ = [
    "Coordinator",
    "LinkEmulator",
    "LinkSettings",
    "LinkStats",
    "NeighbourSample",
]


@dataclass(frozen=True, slots=True)
class NeighbourSample:
    """A neighbour's coordination state as delivered to this vehicle."""

    sender: int
    gamma: float
    gamma_dot: float
    sent_mission_s: float
    """The sender's mission time when it published the sample, s."""
    delivered_mission_s: float
    """This vehicle's mission time when the sample was delivered (after any emulated delay)."""


@dataclass(frozen=True)
class LinkSettings:
    """Loss, delay and jitter of one incoming link."""

    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0


@dataclass
class LinkStats:
    """Counters of one incoming link j → i (cumulative)."""

    received: int = 0
    """Samples from j that reached this agent."""
    dropped_by_schedule: int = 0
    """Of those, dropped because edge (i, j) was inactive when they arrived."""
    dropped_by_loss: int = 0
    """Of those, dropped by the emulated random loss."""
    stale: int = 0
    """Integration steps at which the edge was active but j's latest sample was older than the
    stale timeout (so j's γ was not used)."""
    used: int = 0
    """Integration steps at which j's γ entered the law."""
    latency_s: collections.deque[float] = field(
        default_factory=lambda: collections.deque(maxlen=LATENCY_WINDOW)
    )
    """Transport latency of the latest samples: arrival − send, by mission time, s."""
    age_at_use_s: collections.deque[float] = field(
        default_factory=lambda: collections.deque(maxlen=LATENCY_WINDOW)
    )
    """Age (use time − send time) of j's γ each time it entered the law, s."""

    def quantiles_ms(self) -> dict[str, float]:
        """p50/p99 of the transport latency and of the age at use, ms."""

        def q(values: collections.deque[float], p: float) -> float:
            if not values:
                return math.nan
            v = sorted(values)
            return 1e3 * v[min(len(v) - 1, int(p * len(v)))]

        return {
            "latency_p50_ms": q(self.latency_s, 0.5),
            "latency_p99_ms": q(self.latency_s, 0.99),
            "age_at_use_p50_ms": q(self.age_at_use_s, 0.5),
            "age_at_use_p99_ms": q(self.age_at_use_s, 0.99),
        }


class ScheduleTable:
    """One vehicle's view of a :class:`~tcpf_core.topology.Schedule` at float mission times.

    :meth:`slot`, :attr:`switch_after`, :attr:`rows` and :attr:`active` give what
    ``Schedule.slot_index_at``, ``next_switch_after_s``, ``neighbours_at(me, ·)`` and
    ``is_active(me, ·, ·)`` give, by the same operations on the same floats, without their
    per-call dispatch (the agent asks two to four times per tick; each call there costs about
    a microsecond). ``tests/agent/test_tick_equivalence.py`` compares them.

    Parameters
    ----------
    schedule
        The link schedule.
    me
        The receiving vehicle.
    """

    __slots__ = ("active", "me", "period", "periodic", "rows", "schedule", "starts", "switch_after")

    def __init__(self, schedule: Schedule, me: int) -> None:
        self.schedule = schedule
        self.me = me
        self.periodic = schedule.periodic
        self.period = float(schedule.period_s)
        self.starts = [float(s) for s in schedule.starts_s]
        self.switch_after: Callable[[float], float] = schedule.next_switch_after_s
        """``Schedule.next_switch_after_s`` itself (already float arithmetic)."""
        graphs = [s.graph for s in schedule.slots]
        rows = [g.neighbours(me) for g in graphs]
        rows.append(schedule.tail.neighbours(me) if schedule.tail is not None else ())
        self.rows: tuple[tuple[int, ...], ...] = tuple(rows)
        """Sorted in-neighbours of ``me`` per slot, the tail last (index ``-1``)."""
        self.active: tuple[frozenset[int], ...] = tuple(frozenset(r) for r in rows)
        """The same as sets: j ∈ ``active[slot(t)]`` ⟺ edge (me, j) is active at t."""

    def slot(self, t_s: float) -> int:
        """``Schedule.slot_index_at(t_s)``, with ``-1`` (the tail row) for ``None``."""
        if type(t_s) is not float or t_s < 0:  # exact times, errors: the schedule's own path
            k = self.schedule.slot_index_at(t_s)
            return -1 if k is None else k
        if self.periodic:
            t_s = math.fmod(t_s, self.period)
        elif t_s >= self.period:
            return -1
        return bisect.bisect_right(self.starts, t_s) - 1


class LinkEmulator:
    """The receive side of vehicle ``me``'s links.

    Parameters
    ----------
    me
        This vehicle's id.
    schedule
        The link schedule (by mission time).
    settings
        Per-neighbour loss/delay/jitter; missing neighbours use ``default``.
    seed
        Seed of the loss and jitter draws (each link draws from (seed, me, j)).
    """

    def __init__(
        self,
        me: int,
        schedule: Schedule,
        *,
        default: LinkSettings = LinkSettings(),
        settings: dict[int, LinkSettings] | None = None,
        seed: int = 0,
    ) -> None:
        self.me = me
        self.schedule = schedule
        self._default = default
        self._settings = dict(settings or {})
        self._lossy = default.loss > 0.0 or any(c.loss > 0.0 for c in self._settings.values())
        """Whether any link of ours has an emulated loss (else no draw is ever made)."""
        self._seed = seed
        self._rng: dict[int, random.Random] = {}
        self.stats: dict[int, LinkStats] = {
            j: LinkStats() for j in sorted(schedule.in_neighbours[me])
        }
        self._table = ScheduleTable(schedule, me)
        self._pending: list[tuple[float, int, NeighbourSample]] = []
        self._ready: list[tuple[int, float, float, float, float]] = []
        """Undelayed samples as (sender, γ, γ̇, sent, delivered) tuples: a
        :class:`NeighbourSample` is built only for those the schedule lets through."""
        self._order = 0

    def settings_for(self, j: int) -> LinkSettings:
        """Loss/delay/jitter of link j → me."""
        return self._settings.get(j, self._default)

    def _rng_for(self, j: int) -> random.Random:
        r = self._rng.get(j)
        if r is None:
            r = self._rng[j] = random.Random(f"{self._seed}:{self.me}:{j}")
        return r

    def offer(
        self,
        sender: int,
        gamma: float,
        gamma_dot: float,
        sent_mission_s: float,
        arrived_mission_s: float,
    ) -> None:
        """A sample from ``sender`` arrived at mission time ``arrived_mission_s``."""
        stats = self.stats.get(sender)
        if stats is None:  # never an in-neighbour of this vehicle: not a link of ours
            return
        stats.received += 1
        stats.latency_s.append(arrived_mission_s - sent_mission_s)
        cfg = self._settings.get(sender, self._default)
        delay = cfg.delay_s
        if cfg.jitter_s > 0.0:
            delay += max(0.0, self._rng_for(sender).gauss(0.0, cfg.jitter_s))
        if delay == 0.0:
            self._ready.append(
                (sender, gamma, gamma_dot, sent_mission_s, arrived_mission_s + delay)
            )
            return
        sample = NeighbourSample(
            sender, gamma, gamma_dot, sent_mission_s, arrived_mission_s + delay
        )
        self._order += 1
        heapq.heappush(self._pending, (sample.delivered_mission_s, self._order, sample))

    def deliver(self, now_mission_s: float) -> list[NeighbourSample]:
        """Samples due by ``now_mission_s`` that pass the schedule and the loss, in order
        (the undelayed ones first, then the delayed ones by delivery time)."""
        ready, pending = self._ready, self._pending
        out: list[NeighbourSample] = []
        if not ready and not (pending and pending[0][0] <= now_mission_s):
            return out
        self._ready = []
        table = self._table
        if table.schedule is not self.schedule:
            table = self._table = ScheduleTable(self.schedule, self.me)
        slot, active = table.slot, table.active
        stats_of = self.stats
        lossy = self._lossy
        t_slot, on = math.nan, active[-1]  # samples of one delivery mostly share an arrival
        for sender, g, gd, sent, t in ready:
            if t != t_slot:
                t_slot = t
                on = _NOBODY if t < 0.0 else active[slot(t)]
            if sender not in on:
                stats_of[sender].dropped_by_schedule += 1
                continue
            if lossy and self._lost(sender):
                continue
            out.append(NeighbourSample(sender, g, gd, sent, t))
        while pending and pending[0][0] <= now_mission_s:
            s = heapq.heappop(pending)[2]
            t = s.delivered_mission_s
            if t < 0.0 or s.sender not in active[slot(t)]:
                stats_of[s.sender].dropped_by_schedule += 1
                continue
            if lossy and self._lost(s.sender):
                continue
            out.append(s)
        return out

    def _lost(self, sender: int) -> bool:
        """Draw the emulated loss of one sample of ``sender`` (counted when lost)."""
        loss = self._settings.get(sender, self._default).loss
        if loss > 0.0 and self._rng_for(sender).random() < loss:
            self.stats[sender].dropped_by_loss += 1
            return True
        return False


@dataclass
class Coordinator:
    """γ_i, γ̇_i of one vehicle and the law that moves them.

    Call :meth:`receive` with delivered samples and :meth:`advance` to integrate up to a
    mission time; ``alpha`` (ᾱ_i) is held constant over each advance.
    """

    me: int
    schedule: Schedule
    gains: Gains
    pace: PaceProfile
    gamma: float
    gamma_dot: float
    t_s: float = 0.0
    """Mission time of (γ, γ̇)."""
    stale_timeout_s: float = 0.5
    extrapolate: bool = True
    max_step_s: float = 0.01
    gamma_ddot: float = 0.0
    latest: dict[int, NeighbourSample] = field(default_factory=dict)
    used_at: dict[int, float] = field(default_factory=dict)
    """Mission time at which each neighbour's γ last entered the law."""

    def receive(self, samples: list[NeighbourSample]) -> None:
        """Keep each neighbour's newest sample (by its send time)."""
        for s in samples:
            cur = self.latest.get(s.sender)
            if cur is None or s.sent_mission_s >= cur.sent_mission_s:
                self.latest[s.sender] = s

    _flat_pace: tuple[PaceProfile, float, float, float] | None = field(
        default=None, init=False, repr=False
    )
    """(profile, from, until, rate): γ̇_d(t) = rate for from ≤ t < until (:meth:`_pace_rates`)."""
    last_used: tuple[int, ...] = field(default=(), init=False)
    """Neighbours whose γ entered the law during the latest :meth:`advance`, sorted (the same
    as ``neighbours_used_since(t)`` with t the mission time that advance started from)."""

    def _neighbour_terms(
        self, t_mid: float, stats: dict[int, LinkStats] | None
    ) -> tuple[list[tuple[float, float, float]], list[int]]:
        """(γ_j, γ̇_j, t_j) of the neighbours usable on the step containing ``t_mid``, and
        their ids (sorted)."""
        out = []
        ids = []
        latest = self.latest
        for j in self.schedule.neighbours_at(self.me, t_mid):
            s = latest.get(j)
            if s is None:  # not heard yet
                continue
            age = t_mid - s.sent_mission_s
            if age > self.stale_timeout_s:
                if stats is not None:
                    stats[j].stale += 1
                continue
            if stats is not None:
                sj = stats[j]
                sj.used += 1
                sj.age_at_use_s.append(age)
            self.used_at[j] = t_mid
            rate = s.gamma_dot if self.extrapolate else 0.0
            out.append((s.gamma, rate, s.sent_mission_s))
            ids.append(j)
        return out, ids

    _table: ScheduleTable | None = field(default=None, init=False, repr=False)
    _switch: tuple[float, float] = field(default=(math.inf, -math.inf), init=False, repr=False)
    """(t, s) of the latest schedule switch looked up: ``next_switch_after_s(τ) == s`` for
    every t ≤ τ < s − 1 µs (no switch lies between, so the same slot and period are found)."""

    def advance(self, t_s: float, alpha: float, stats: dict[int, LinkStats] | None = None) -> None:
        """Integrate from :attr:`t_s` to ``t_s`` (mission time), steps cut at switches.

        The steps, neighbour sets and counters of :meth:`_advance_reference` (the same floats;
        ``tests/agent/test_tick_equivalence.py``), with the schedule looked up through a
        :class:`ScheduleTable` and the neighbour terms gathered in the loop.
        """
        t = self.t_s
        if t_s <= t:
            self.last_used = ()
            return
        table = self._table
        if table is None or table.schedule is not self.schedule or table.me != self.me:
            table = self._table = ScheduleTable(self.schedule, self.me)
            self._switch = (math.inf, -math.inf)
        switch_after, slot, rows = table.switch_after, table.slot, table.rows
        sw_from, sw = self._switch
        latest, used_at = self.latest, self.used_at
        stale_s, extrapolate, max_step = self.stale_timeout_s, self.extrapolate, self.max_step_s
        used: list[int] = []
        end = t_s - 1e-12
        while t < end:
            if not sw_from <= t < sw - 1e-6:
                sw_from, sw = t, switch_after(t)
            t1 = min(t_s, t + max_step, sw)
            if t1 <= t + 1e-12:  # float rounding at a switch: step past it
                t1 = min(t_s, t + max_step)
            t_mid = 0.5 * (t + t1)
            nbrs = []
            ids = []
            for j in rows[slot(t_mid)]:
                s = latest.get(j)
                if s is None:  # not heard yet
                    continue
                age = t_mid - s.sent_mission_s
                if age > stale_s:
                    if stats is not None:
                        stats[j].stale += 1
                    continue
                if stats is not None:
                    sj = stats[j]
                    sj.used += 1
                    sj.age_at_use_s.append(age)
                used_at[j] = t_mid
                nbrs.append((s.gamma, s.gamma_dot if extrapolate else 0.0, s.sent_mission_s))
                ids.append(j)
            self._rk4(t, t1, alpha, nbrs)
            if ids:
                used = ids if not used else sorted(set(used).union(ids))
            t = t1
        self._switch = (sw_from, sw)
        self.t_s = t_s
        self.last_used = tuple(used)

    def _advance_reference(
        self, t_s: float, alpha: float, stats: dict[int, LinkStats] | None = None
    ) -> None:
        """The loop that :meth:`advance` reproduces (kept for the equivalence test)."""
        t = self.t_s
        if t_s <= t:
            self.last_used = ()
            return
        used: list[int] = []
        next_switch = self.schedule.next_switch_after_s
        while t < t_s - 1e-12:
            t1 = min(t_s, t + self.max_step_s, next_switch(t))
            if t1 <= t + 1e-12:  # float rounding at a switch: step past it
                t1 = min(t_s, t + self.max_step_s)
            nbrs, ids = self._neighbour_terms(0.5 * (t + t1), stats)
            self._rk4(t, t1, alpha, nbrs)
            if ids:
                used = ids if not used else sorted(set(used).union(ids))
            t = t1
        self.t_s = t_s
        self.last_used = tuple(used)

    def _rk4(
        self, t0: float, t1: float, alpha: float, nbrs: list[tuple[float, float, float]]
    ) -> None:
        """One RK4 step of the law on [t0, t1] with the neighbour set held.

        The law is :func:`~tcpf_core.coordination.coordination_accel` with the coupling
        Σ_j (γ − γ_j(t)), γ_j(t) = γ_j + γ̇_j·(t − t_j), written out with the same operations
        in the same order (so the same floats) as :meth:`_rk4_reference`, which
        ``tests/agent/test_tick_equivalence.py`` compares it with. Only what does not depend
        on the stage state is computed once per distinct stage time (t0, the midpoint, t1):
        γ̇_d and the neighbours' extrapolated γ_j(t).
        """
        h = t1 - t0
        h2 = h / 2
        tm = t0 + h2
        gains = self.gains
        neg_b, a_gain = -gains.b, gains.a
        flat = self._flat_pace
        if flat is not None and flat[0] is self.pace and flat[1] <= t0 and t1 < flat[2]:
            r0 = rm = r1 = flat[3]
        else:
            r0, rm, r1 = self._pace_rates(t0, tm, t1)
        # Coupling Σ_j (γ − γ_j(t)) summed from 0.0 in neighbour order, as the reference does;
        # written out for no neighbour and for one (every step of the paper's schedule).
        k = len(nbrs)
        if k == 1:
            ((gj, rj, tj),) = nbrs
            y0, ym, y1 = gj + rj * (t0 - tj), gj + rj * (tm - tj), gj + rj * (t1 - tj)
        elif k > 1:
            x0 = [gj + rj * (t0 - tj) for gj, rj, tj in nbrs]
            xm = [gj + rj * (tm - tj) for gj, rj, tj in nbrs]
            x1 = [gj + rj * (t1 - tj) for gj, rj, tj in nbrs]
        g, gd = self.gamma, self.gamma_dot
        # a1 = acc(t0, g, gd)
        c = 0.0 if k == 0 else 0.0 + (g - y0) if k == 1 else _coupling(g, x0)
        a1 = neg_b * (gd - r0) - a_gain * c + alpha
        # a2 = acc(tm, g + h/2·gd, gd + h/2·a1)
        g2, gd2 = g + h2 * gd, gd + h2 * a1
        c = 0.0 if k == 0 else 0.0 + (g2 - ym) if k == 1 else _coupling(g2, xm)
        a2 = neg_b * (gd2 - rm) - a_gain * c + alpha
        # a3 = acc(tm, g + h/2·(gd + h/2·a1), gd + h/2·a2)
        g3, gd3 = g + h2 * (gd + h2 * a1), gd + h2 * a2
        c = 0.0 if k == 0 else 0.0 + (g3 - ym) if k == 1 else _coupling(g3, xm)
        a3 = neg_b * (gd3 - rm) - a_gain * c + alpha
        # a4 = acc(t1, g + h·(gd + h/2·a2), gd + h·a3)
        g4, gd4 = g + h * (gd + h2 * a2), gd + h * a3
        c = 0.0 if k == 0 else 0.0 + (g4 - y1) if k == 1 else _coupling(g4, x1)
        a4 = neg_b * (gd4 - r1) - a_gain * c + alpha
        # RK4 on (γ, γ̇): k_x = velocities, k_v = accelerations.
        kx1, kx2, kx3, kx4 = gd, gd + h2 * a1, gd + h2 * a2, gd + h * a3
        g = self.gamma = g + h / 6 * (kx1 + 2 * kx2 + 2 * kx3 + kx4)
        gd = self.gamma_dot = gd + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        # γ̈ at the end of the step: acc(t1, γ, γ̇)
        c = 0.0 if k == 0 else 0.0 + (g - y1) if k == 1 else _coupling(g, x1)
        self.gamma_ddot = neg_b * (gd - r1) - a_gain * c + alpha

    def _pace_rates(self, t0: float, tm: float, t1: float) -> tuple[float, float, float]:
        """γ̇_d at t0 ≤ tm ≤ t1: ``pace.rate`` at each, or once while a flat piece of the
        profile holds them all (the piece found at the last call is remembered)."""
        pace = self.pace
        flat = self._flat_pace
        if flat is not None and flat[0] is pace and flat[1] <= t0 and t1 < flat[2]:
            r = flat[3]
            return r, r, r
        r0 = pace.rate(t0)
        until = pace.flat_until(t0)
        if t1 < until:
            self._flat_pace = (pace, t0, until, r0)
            return r0, r0, r0
        return r0, pace.rate(tm), pace.rate(t1)

    def _rk4_reference(
        self, t0: float, t1: float, alpha: float, nbrs: list[tuple[float, float, float]]
    ) -> None:
        """The plain RK4 step that :meth:`_rk4` reproduces (kept for the equivalence test)."""
        h = t1 - t0
        gains, pace = self.gains, self.pace

        def acc(t: float, g: float, gd: float) -> float:
            coupling = 0.0
            for gj, rj, tj in nbrs:
                coupling += g - (gj + rj * (t - tj))
            return coordination_accel(gd, coupling, pace.rate(t), alpha, gains)

        g, gd = self.gamma, self.gamma_dot
        a1 = acc(t0, g, gd)
        a2 = acc(t0 + h / 2, g + h / 2 * gd, gd + h / 2 * a1)
        g3, gd3 = g + h / 2 * (gd + h / 2 * a1), gd + h / 2 * a2
        a3 = acc(t0 + h / 2, g3, gd3)
        g4, gd4 = g + h * (gd + h / 2 * a2), gd + h * a3
        a4 = acc(t1, g4, gd4)
        kx1, kx2, kx3, kx4 = gd, gd + h / 2 * a1, gd + h / 2 * a2, gd + h * a3
        self.gamma = g + h / 6 * (kx1 + 2 * kx2 + 2 * kx3 + kx4)
        self.gamma_dot = gd + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        self.gamma_ddot = acc(t1, self.gamma, self.gamma_dot)

    def neighbours_used_since(self, t_s: float) -> tuple[int, ...]:
        """Neighbours whose γ entered the law at or after mission time ``t_s``."""
        return tuple(sorted(j for j, t in self.used_at.items() if t >= t_s))


def _coupling(g: float, xs: list[float]) -> float:
    """Σ_j (g − x_j), summed from 0.0 in order (the reference's loop)."""
    c = 0.0
    for x in xs:
        c += g - x
    return c
