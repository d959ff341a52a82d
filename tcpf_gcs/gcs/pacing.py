"""On-time pacing: choose γ̇_d so that the fleet's γ reaches t_f at mission time t_f.

The paper's law makes the vehicles agree on γ; *when* they arrive depends on the desired pace
γ̇_d(t) and on how far the path-following errors pushed γ ahead or behind (the paper's own run
slows to γ̇_d = 0.9 at 15.3 s and arrives ≈ 0.4 s late). A ground station that wants the
planned arrival instant adjusts γ̇_d during the flight (beyond the paper): every
``period_s`` it announces, ``lead_s`` ahead in mission time, the pace

    γ̇_d = (t_f − γ̄(t_a)) / (t_f − t_a),   t_a = t + lead_s,

clipped to ``[min_rate, max_rate]``, where γ̄(t_a) is the fleet's mean γ carried to t_a by each
vehicle's γ̇. Each change replaces the rest of the pace profile (PACE semantics:
:meth:`~tcpf_core.coordination.PaceProfile.with_change`), so the scenario's later pace steps no
longer apply. Within ``min_horizon_s`` of t_f the pace is left alone (the law's gain
1/(t_f − t) grows without bound there).

Pure: :func:`fleet_gamma_at`, :func:`on_time_rate`; :class:`OnTimePacer` only remembers when it
last decided (no I/O, no clock of its own: it is given mission time).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

__all__ = [
    "GammaSample",
    "OnTimePacer",
    "OnTimeSettings",
    "PaceDecision",
    "fleet_gamma_at",
    "on_time_rate",
]


@dataclass(frozen=True, slots=True)
class GammaSample:
    """One vehicle's γ and γ̇ as it sent them at its mission time ``mission_time_s``."""

    mission_time_s: float
    gamma: float
    gamma_dot: float

    @property
    def finite(self) -> bool:
        """All three values are known."""
        return (
            math.isfinite(self.mission_time_s)
            and math.isfinite(self.gamma)
            and math.isfinite(self.gamma_dot)
        )


def fleet_gamma_at(samples: Iterable[GammaSample], at_s: float) -> float:
    """Mean of γ_i + γ̇_i (t_a − t_i) over the samples with known values (NaN if none)."""
    values = [s.gamma + s.gamma_dot * (at_s - s.mission_time_s) for s in samples if s.finite]
    return math.fsum(values) / len(values) if values else math.nan


def on_time_rate(
    t_f_s: float, gamma_at: float, at_s: float, *, min_rate: float, max_rate: float
) -> float:
    """The constant γ̇_d that takes γ from ``gamma_at`` at mission time ``at_s`` to t_f at t_f.

    Clipped to ``[min_rate, max_rate]``.

    Raises
    ------
    ValueError
        If ``at_s`` is not before ``t_f_s``, a value is not finite, or the range is empty.
    """
    if not (math.isfinite(t_f_s) and math.isfinite(gamma_at) and math.isfinite(at_s)):
        raise ValueError(f"t_f, γ and t must be finite, got {t_f_s!r}, {gamma_at!r}, {at_s!r}")
    if not 0.0 < min_rate <= max_rate:
        raise ValueError(f"need 0 < min_rate <= max_rate, got {min_rate!r}, {max_rate!r}")
    horizon = t_f_s - at_s
    if horizon <= 0.0:
        raise ValueError(f"mission time {at_s:g} s is not before t_f = {t_f_s:g} s")
    return min(max_rate, max(min_rate, (t_f_s - gamma_at) / horizon))


@dataclass(frozen=True)
class OnTimeSettings:
    """How often and how far :class:`OnTimePacer` adjusts the pace."""

    period_s: float = 1.0
    """A pace change at most this often (mission time), s."""
    lead_s: float = 0.3
    """Each change takes effect this far ahead of the mission time it is decided at, s
    (the agents must have it before; PACE in the past is refused)."""
    min_rate: float = 0.5
    max_rate: float = 1.5
    min_horizon_s: float = 1.0
    """No change takes effect later than t_f − this, s."""
    min_change: float = 0.002
    """A new rate closer than this to the last one is not sent."""

    def __post_init__(self) -> None:
        for name in ("period_s", "lead_s", "min_horizon_s", "min_change"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        if not 0.0 < self.min_rate <= self.max_rate:
            raise ValueError(
                f"need 0 < min_rate <= max_rate, got {self.min_rate!r}, {self.max_rate!r}"
            )


@dataclass(frozen=True, slots=True)
class PaceDecision:
    """Announce γ̇_d = ``rate`` from mission time ``at_mission_time_s`` on."""

    rate: float
    at_mission_time_s: float


class OnTimePacer:
    """Decide the on-time pace changes of one mission.

    Parameters
    ----------
    t_f_s
        Planned arrival instant (mission time) = final virtual time.
    settings
        Period, lead, clipping.
    """

    def __init__(self, t_f_s: float, settings: OnTimeSettings | None = None) -> None:
        if not (math.isfinite(t_f_s) and t_f_s > 0.0):
            raise ValueError(f"t_f must be > 0 s, got {t_f_s!r}")
        self.t_f_s = t_f_s
        self.settings = settings if settings is not None else OnTimeSettings()
        self._next_s = -math.inf
        self.last_rate: float | None = None
        """The last rate decided (None before the first decision)."""
        self.finished = False
        """True once no further change will be decided (too close to t_f, or arrived)."""
        self.decisions: list[PaceDecision] = []

    def update(self, samples: Iterable[GammaSample], now_mission_s: float) -> PaceDecision | None:
        """A pace change to announce now, or None.

        Parameters
        ----------
        samples
            The latest γ of the vehicles flying the mission.
        now_mission_s
            Mission time now.
        """
        cfg = self.settings
        if self.finished or not math.isfinite(now_mission_s) or now_mission_s < self._next_s:
            return None
        samples = [s for s in samples if s.finite]
        if not samples:
            return None
        at = now_mission_s + cfg.lead_s
        if self.t_f_s - at < cfg.min_horizon_s or any(s.gamma >= self.t_f_s for s in samples):
            self.finished = True
            return None
        self._next_s = now_mission_s + cfg.period_s
        rate = on_time_rate(
            self.t_f_s,
            fleet_gamma_at(samples, at),
            at,
            min_rate=cfg.min_rate,
            max_rate=cfg.max_rate,
        )
        if self.last_rate is not None and abs(rate - self.last_rate) < cfg.min_change:
            return None
        self.last_rate = rate
        decision = PaceDecision(rate, at)
        self.decisions.append(decision)
        return decision
