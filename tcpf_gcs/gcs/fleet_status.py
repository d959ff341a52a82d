"""The fleet as a table: one row per vehicle, the coordination error, in-flight warnings.

Pure functions of a :class:`~tcpf_gcs.gcs.fleet_view.FleetView` snapshot and the liveliness
set, used by ``tcpf-gcs status``, ``monitor`` and ``mission run``:

* :func:`build_rows` — a :class:`VehicleRow` per vehicle (link, PX4 mode, armed, battery,
  phase, position, γ, γ̇, ‖e_PF‖, neighbours used, link counters, telemetry age);
* :func:`coordination_error_s` — the fleet's coordination error max|γ_i − γ_j| over the
  vehicles flying the mission, each γ_i carried from the mission time t_i at which it was sent
  to a common instant by its γ̇_i, which removes the skew between telemetry samples taken at
  different instants (with γ̇ = 1 it is the spread of γ_i − t_i);
* :class:`FleetWatch` — the warnings a ground station shows in flight: stale or lost
  telemetry, an agent gone, a MAVLink link lost, a low battery, a coordination error above a
  threshold or growing, plus standing warnings (e.g. a schedule that violates Assumption 3).

PX4 mode names come from :func:`tcpf_gcs.agent.mavlink_link.decode_px4_mode` (imported on
first use: it loads pymavlink, which the other GCS commands do not need).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Collection, Iterable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

from tcpf_core.transport.wire import AgentPhase, CommandCode, LandedState, LinkState
from tcpf_gcs.gcs.fleet_view import VehicleSnapshot

__all__ = [
    "FleetWarning",
    "FleetWatch",
    "VehicleRow",
    "WatchSettings",
    "build_rows",
    "coordination_error_s",
    "px4_mode_name",
]

_NAN = math.nan
_NAN3 = (_NAN, _NAN, _NAN)
_COORDINATING = (AgentPhase.RUNNING.name, AgentPhase.ARRIVED.name)


def px4_mode_name(custom_mode: int) -> str:
    """PX4 mode name of a ``custom_mode`` word (the link module's decoder)."""
    from tcpf_gcs.agent.mavlink_link import decode_px4_mode

    return decode_px4_mode(custom_mode)


@dataclass(frozen=True)
class VehicleRow:
    """What the ground station shows for one vehicle."""

    vehicle_id: int
    alive: bool
    """Its agent's liveliness token is seen."""
    telemetry_age_s: float
    """Seconds since its last telemetry (inf: never received)."""
    link: str
    """The agent's MAVLink link to the vehicle: ``OK``, ``LOST``, ``NONE`` (or ``""``)."""
    mode: str
    """PX4 mode name (``""`` when unknown)."""
    armed: bool | None
    landed: str
    """``ON_GROUND``, ``IN_AIR``, ``TAKEOFF``, ``LANDING``, ``UNDEFINED`` (or ``""``)."""
    battery_pct: float
    phase: str
    """The agent's phase (``IDLE``, ``PREPARING``, ``READY``, ``RUNNING``, ...)."""
    position_enu_m: tuple[float, float, float]
    velocity_enu_m_s: tuple[float, float, float]
    gamma: float
    gamma_dot: float
    e_pf_m: float
    neighbours_used: tuple[int, ...]
    sent_mission_time_s: float
    """The agent's mission time when it sent this telemetry (NaN before the mission)."""
    mission_time_s: float
    """That mission time carried forward to now by the telemetry's age (NaN before)."""
    rx: int
    """γ samples received from its neighbours (all incoming links)."""
    dropped_by_schedule: int
    dropped_by_loss: int
    stale: int
    latch: str = ""
    """The operator latch as its agent holds it: the operator command that set it (``ABORT``,
    ``LAND``, ...), ``""`` when none is set."""

    @classmethod
    def unheard(cls, vehicle_id: int, alive: bool) -> VehicleRow:
        """The row of a vehicle whose telemetry never arrived."""
        return cls(
            vehicle_id=vehicle_id,
            alive=alive,
            telemetry_age_s=math.inf,
            link="",
            mode="",
            armed=None,
            landed="",
            battery_pct=_NAN,
            phase="",
            position_enu_m=_NAN3,
            velocity_enu_m_s=_NAN3,
            gamma=_NAN,
            gamma_dot=_NAN,
            e_pf_m=_NAN,
            neighbours_used=(),
            sent_mission_time_s=_NAN,
            mission_time_s=_NAN,
            rx=0,
            dropped_by_schedule=0,
            dropped_by_loss=0,
            stale=0,
        )

    @property
    def has_telemetry(self) -> bool:
        """True once telemetry was received."""
        return math.isfinite(self.telemetry_age_s)

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary (NaN and inf become None)."""

        def clean(x: Any) -> Any:
            if isinstance(x, float) and not math.isfinite(x):
                return None
            if isinstance(x, tuple):
                return [clean(v) for v in x]
            return x

        return {k: clean(v) for k, v in asdict(self).items()}


def _sum_links(t: Any) -> tuple[int, int, int, int]:
    rx = sched = loss = stale = 0
    for k in t.links:
        rx += k.received
        sched += k.dropped_by_schedule
        loss += k.dropped_by_loss
        stale += k.stale
    return rx, sched, loss, stale


def build_rows(
    snapshots: Mapping[int, VehicleSnapshot],
    alive: Collection[int],
    now_s: float,
    vehicles: Iterable[int] | None = None,
    *,
    mode_name: Callable[[int], str] = px4_mode_name,
) -> list[VehicleRow]:
    """One row per vehicle, in id order.

    Parameters
    ----------
    snapshots
        The newest telemetry per vehicle (:meth:`FleetView.snapshot`).
    alive
        Vehicle ids whose agent is alive.
    now_s
        The view's clock now (for ages).
    vehicles
        The vehicles to show (default: every vehicle alive or heard from).
    mode_name
        Decoder of ``custom_mode``.
    """
    ids = sorted(set(vehicles) if vehicles is not None else set(alive) | set(snapshots))
    rows = []
    for v in ids:
        s = snapshots.get(v)
        if s is None:
            rows.append(VehicleRow.unheard(v, v in alive))
            continue
        t = s.telemetry
        age = max(0.0, now_s - s.received_s)
        link = LinkState(t.link_state)
        rx, sched, loss, stale = _sum_links(t)
        rows.append(
            VehicleRow(
                vehicle_id=v,
                alive=v in alive,
                telemetry_age_s=age,
                link=link.name,
                mode=mode_name(t.custom_mode) if link is not LinkState.NONE else "",
                armed=t.armed if link is not LinkState.NONE else None,
                landed=LandedState(t.landed_state).name,
                battery_pct=t.battery_pct,
                phase=AgentPhase(t.phase).name,
                position_enu_m=t.position_enu_m,
                velocity_enu_m_s=t.velocity_enu_m_s,
                gamma=t.gamma,
                gamma_dot=t.gamma_dot,
                e_pf_m=t.e_pf_m,
                neighbours_used=t.neighbours_used,
                sent_mission_time_s=s.mission_time_s,
                mission_time_s=s.mission_time_s + age,
                rx=rx,
                dropped_by_schedule=sched,
                dropped_by_loss=loss,
                stale=stale,
                latch=CommandCode(t.latch).name if t.latch else "",
            )
        )
    return rows


def coordination_error_s(rows: Iterable[VehicleRow]) -> float:
    """max_ij |γ_i − γ_j| of the vehicles flying the mission (RUNNING or ARRIVED).

    Telemetry samples are taken at different instants: each γ_i is carried to the latest
    sending instant T = max t_i as γ_i + γ̇_i (T − t_i) (with γ̇ = 1 this is the spread of
    γ_i − t_i). NaN with fewer than two such vehicles.
    """
    flying = [
        r
        for r in rows
        if r.phase in _COORDINATING
        and math.isfinite(r.gamma)
        and math.isfinite(r.gamma_dot)
        and math.isfinite(r.sent_mission_time_s)
    ]
    if len(flying) < 2:
        return _NAN
    t_latest = max(r.sent_mission_time_s for r in flying)
    g = [r.gamma + r.gamma_dot * (t_latest - r.sent_mission_time_s) for r in flying]
    return max(g) - min(g)


# --------------------------------------------------------------------------------- warnings


@dataclass(frozen=True)
class WatchSettings:
    """Thresholds of :class:`FleetWatch`."""

    stale_s: float = 1.0
    """Telemetry older than this is stale (agents send it at 10 Hz)."""
    lost_s: float = 3.0
    """Telemetry older than this is lost."""
    coord_error_s: float = 0.1
    """A coordination error above this is a warning, s."""
    growth_window_s: float = 3.0
    """The coordination error is *growing* if it is ``growth_factor`` times its minimum over
    this window ..."""
    growth_factor: float = 2.0
    growth_min_fraction: float = 0.9
    """... and above this fraction of ``coord_error_s``: an early warning that the threshold is
    near, not a report of the start-up transient every fleet flies through (its initial
    path-following errors spread γ; the paper fleet's peaks at ~71 ms, twenty times its value
    at the start, then decays; 90 ms is 27 % above that)."""
    battery_low_pct: float = 20.0


@dataclass(frozen=True)
class FleetWarning:
    """One warning; ``key`` identifies it across updates (to print it once)."""

    key: tuple[str, int]
    text: str


class FleetWatch:
    """In-flight warnings from successive fleet tables.

    Parameters
    ----------
    settings
        Thresholds.
    standing
        Warnings that hold for the whole mission (shown on every update).
    """

    def __init__(self, settings: WatchSettings | None = None, standing: Iterable[str] = ()) -> None:
        self.settings = settings if settings is not None else WatchSettings()
        self.standing = tuple(standing)
        self._history: deque[tuple[float, float]] = deque()

    def update(self, rows: Iterable[VehicleRow], now_s: float) -> list[FleetWarning]:
        """The warnings that hold now (``now_s``: the view's clock)."""
        s = self.settings
        rows = list(rows)
        out = [FleetWarning(("standing", k), text) for k, text in enumerate(self.standing)]
        for r in rows:
            v = r.vehicle_id
            if not r.alive:
                out.append(FleetWarning(("gone", v), f"vehicle {v}: agent not alive"))
            if not r.has_telemetry:
                out.append(FleetWarning(("lost", v), f"vehicle {v}: no telemetry received"))
            elif r.telemetry_age_s > s.lost_s:
                out.append(
                    FleetWarning(
                        ("lost", v), f"vehicle {v}: telemetry lost ({r.telemetry_age_s:.1f} s old)"
                    )
                )
            elif r.telemetry_age_s > s.stale_s:
                out.append(
                    FleetWarning(
                        ("stale", v),
                        f"vehicle {v}: telemetry stale ({r.telemetry_age_s:.1f} s old)",
                    )
                )
            if r.link == LinkState.LOST.name:
                out.append(FleetWarning(("mavlink", v), f"vehicle {v}: MAVLink link lost"))
            if r.battery_pct < s.battery_low_pct:
                out.append(
                    FleetWarning(("battery", v), f"vehicle {v}: battery {r.battery_pct:.0f} %")
                )
        err = coordination_error_s(rows)
        hist = self._history
        if math.isfinite(err):
            hist.append((now_s, err))
        while hist and hist[0][0] < now_s - s.growth_window_s:
            hist.popleft()
        if math.isfinite(err):
            if err > s.coord_error_s:
                out.append(
                    FleetWarning(
                        ("coord", 0),
                        f"coordination error {err * 1000:.0f} ms exceeds "
                        f"{s.coord_error_s * 1000:.0f} ms",
                    )
                )
            low = min(e for _, e in hist)
            if err > s.growth_min_fraction * s.coord_error_s and err > s.growth_factor * low:
                out.append(
                    FleetWarning(
                        ("growing", 0),
                        f"coordination error growing: {low * 1000:.0f} → {err * 1000:.0f} ms "
                        f"within {s.growth_window_s:g} s",
                    )
                )
        return out
