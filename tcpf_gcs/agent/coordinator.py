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

import collections
import heapq
import math
import random
from dataclasses import dataclass, field

from tcpf_gcs.coordination import Gains, PaceProfile, coordination_accel
from tcpf_gcs.topology import Schedule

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
        self._seed = seed
        self._rng: dict[int, random.Random] = {}
        self.stats: dict[int, LinkStats] = {
            j: LinkStats() for j in sorted(schedule.in_neighbours[me])
        }
        self._pending: list[tuple[float, int, NeighbourSample]] = []
        self._ready: list[NeighbourSample] = []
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
        sample = NeighbourSample(
            sender, gamma, gamma_dot, sent_mission_s, arrived_mission_s + delay
        )
        if delay == 0.0:
            self._ready.append(sample)
            return
        self._order += 1
        heapq.heappush(self._pending, (sample.delivered_mission_s, self._order, sample))

    def deliver(self, now_mission_s: float) -> list[NeighbourSample]:
        """Samples due by ``now_mission_s`` that pass the schedule and the loss, in order."""
        due = self._ready
        self._ready = []
        while self._pending and self._pending[0][0] <= now_mission_s:
            due.append(heapq.heappop(self._pending)[2])
        out = []
        is_active = self.schedule.is_active
        for s in due:
            stats = self.stats[s.sender]
            t = s.delivered_mission_s
            if t < 0.0 or not is_active(self.me, s.sender, t):
                stats.dropped_by_schedule += 1
                continue
            loss = self._settings.get(s.sender, self._default).loss
            if loss > 0.0 and self._rng_for(s.sender).random() < loss:
                stats.dropped_by_loss += 1
                continue
            out.append(s)
        return out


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

    def advance(self, t_s: float, alpha: float, stats: dict[int, LinkStats] | None = None) -> None:
        """Integrate from :attr:`t_s` to ``t_s`` (mission time), steps cut at switches."""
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

        The law is :func:`~tcpf_gcs.coordination.coordination_accel` with the coupling
        Σ_j (γ − γ_j(t)), γ_j(t) = γ_j + γ̇_j·(t − t_j), written out with the same operations
        in the same order (so the same floats) as :meth:`_rk4_reference`, which
        ``tests/agent/test_tick_equivalence.py`` compares it with. Only what does not depend
        on the stage state is computed once per distinct stage time (t0, the midpoint, t1):
        γ̇_d and the neighbours' extrapolated γ_j(t).
        """
        h = t1 - t0
        h2 = h / 2
        tm = t0 + h2
        neg_b, a_gain = -self.gains.b, self.gains.a
        r0, rm, r1 = self._pace_rates(t0, tm, t1)
        x0 = [gj + rj * (t0 - tj) for gj, rj, tj in nbrs]
        xm = [gj + rj * (tm - tj) for gj, rj, tj in nbrs]
        x1 = [gj + rj * (t1 - tj) for gj, rj, tj in nbrs]
        g, gd = self.gamma, self.gamma_dot
        # a1 = acc(t0, g, gd)
        c = 0.0
        for x in x0:
            c += g - x
        a1 = neg_b * (gd - r0) - a_gain * c + alpha
        # a2 = acc(tm, g + h/2·gd, gd + h/2·a1)
        g2, gd2 = g + h2 * gd, gd + h2 * a1
        c = 0.0
        for x in xm:
            c += g2 - x
        a2 = neg_b * (gd2 - rm) - a_gain * c + alpha
        # a3 = acc(tm, g + h/2·(gd + h/2·a1), gd + h/2·a2)
        g3, gd3 = g + h2 * (gd + h2 * a1), gd + h2 * a2
        c = 0.0
        for x in xm:
            c += g3 - x
        a3 = neg_b * (gd3 - rm) - a_gain * c + alpha
        # a4 = acc(t1, g + h·(gd + h/2·a2), gd + h·a3)
        g4, gd4 = g + h * (gd + h2 * a2), gd + h * a3
        c = 0.0
        for x in x1:
            c += g4 - x
        a4 = neg_b * (gd4 - r1) - a_gain * c + alpha
        # RK4 on (γ, γ̇): k_x = velocities, k_v = accelerations.
        kx1, kx2, kx3, kx4 = gd, gd + h2 * a1, gd + h2 * a2, gd + h * a3
        g = self.gamma = g + h / 6 * (kx1 + 2 * kx2 + 2 * kx3 + kx4)
        gd = self.gamma_dot = gd + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        # γ̈ at the end of the step: acc(t1, γ, γ̇)
        c = 0.0
        for x in x1:
            c += g - x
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
