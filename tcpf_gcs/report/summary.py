"""The mission summary: pure functions of the logs (and of the scenario's expectations).

Definitions (``docs/user-guide.md`` § Report states them for users):

* **arrival instant** of vehicle i: the first mission time at which γ_i ≥ t_f, linear between
  the mission row before and the first row at or beyond t_f (the agent's own rule, so it
  agrees with ``summary.json``); **arrival spread** = max − min over the vehicles, NaN unless
  every vehicle arrived;
* **final instant**: the last arrival if every vehicle arrived, else the end of the common grid
  (:mod:`tcpf_gcs.report.series`); "final" values are the vehicles' logs interpolated there;
* **coordination error** max_{i<j} |γ_i − γ_j| and ‖ξ_TC‖ = ‖[Qγ; γ̇ − γ̇_d 1]‖ on the grid;
* **observed decay rates** of ‖ξ_TC‖, least-squares slopes of ln‖ξ_TC‖ over two windows
  (:func:`flight_window`, :func:`unforced_window`);
* **path following**: max and final ‖e_PF,i‖ over each vehicle's own mission rows;
* **min separation flown**: min over pairs and grid times of ‖p_i − p_j‖;
* **links**: the per-link counters of ``summary.json`` and their totals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tcpf_gcs.report.expected import ScenarioExpectations
from tcpf_gcs.report.rundir import LinkCounts, RunData, VehicleLog
from tcpf_gcs.report.series import COORDINATING_PHASES, FleetSeries, mission_rows

__all__ = [
    "ALPHA_ZERO",
    "ARRIVAL_AGREEMENT_S",
    "MIN_WINDOW_S",
    "XI_FLOOR",
    "ArrivalSummary",
    "CoordinationSummary",
    "DecayFit",
    "FlownSeparation",
    "LinkSummary",
    "LinkTotals",
    "RunSummary",
    "VehicleSummary",
    "arrival_instant",
    "fit_decay",
    "flight_window",
    "link_summary",
    "min_separation",
    "pace_changes",
    "summarize",
    "unforced_window",
]

FloatArray = NDArray[np.float64]

MIN_WINDOW_S = 0.5
"""A decay window shorter than this (s) is not fitted."""
XI_FLOOR = 1e-10
"""‖ξ_TC‖ below this is rounding noise (γ ~ 10 s carries ~1e-15 s): unforced windows end there."""
ALPHA_ZERO = 1e-12
"""|ᾱ| at or below this (1/s²) counts as no path-following forcing."""
ARRIVAL_AGREEMENT_S = 1e-6
"""Log-derived and agent-recorded arrival instants further apart than this (s) are flagged."""


# ------------------------------------------------------------------------------------ arrival


def arrival_instant(t_s: FloatArray, gamma_s: FloatArray, t_f_s: float) -> float | None:
    """First time γ ≥ t_f, interpolated linearly within the tick; ``None`` if never.

    Rows with a NaN time or γ are ignored; ``t_s`` must increase.
    """
    ok = np.isfinite(t_s) & np.isfinite(gamma_s)
    t, g = t_s[ok], gamma_s[ok]
    hits = np.flatnonzero(g >= t_f_s)
    if hits.size == 0:
        return None
    k = int(hits[0])
    if k == 0:
        return float(t[0])
    g0, g1 = float(g[k - 1]), float(g[k])
    frac = (t_f_s - g0) / (g1 - g0) if g1 > g0 else 1.0
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


# ------------------------------------------------------------------------------------ decay


@dataclass(frozen=True)
class DecayFit:
    """Least-squares fit ln‖ξ_TC(t)‖ ≈ c − rate·t over a window."""

    window: str
    """``in flight`` or ``unforced`` (:func:`flight_window`, :func:`unforced_window`)."""
    t_start_s: float
    t_end_s: float
    samples: int
    rate_per_s: float
    """Observed decay rate, 1/s (negative: the error grows)."""
    r_squared: float
    """Coefficient of determination of the log-linear fit (1: a pure exponential)."""
    xi_start: float
    """‖ξ_TC‖ at the window start."""
    xi_end: float
    """‖ξ_TC‖ at the window end."""


def fit_decay(
    t_s: FloatArray, xi: FloatArray, t_start_s: float, t_end_s: float, window: str
) -> DecayFit | None:
    """Fit ln‖ξ‖ over ``[t_start_s, t_end_s]`` (positive finite samples; ``None`` if < 3)."""
    sel = (t_s >= t_start_s) & (t_s <= t_end_s) & np.isfinite(xi) & (xi > 0)
    if int(sel.sum()) < 3:
        return None
    t, y = t_s[sel], np.log(xi[sel])
    slope, intercept = np.polyfit(t, y, 1)
    resid = y - (slope * t + intercept)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid**2)) / ss_tot if ss_tot > 0 else 1.0
    return DecayFit(
        window,
        float(t[0]),
        float(t[-1]),
        int(t.size),
        float(-slope),
        r2,
        float(xi[sel][0]),
        float(xi[sel][-1]),
    )


def pace_changes(series: FleetSeries, tol: float = 1e-9) -> FloatArray:
    """Grid times after which some vehicle's γ̇_d changes (the earlier grid point of each)."""
    d = np.abs(np.diff(series.gamma_dot_d, axis=1)).max(axis=0) if series.t_s.size > 1 else []
    return series.t_s[:-1][np.asarray(d) > tol]


def flight_window(t_s: FloatArray, xi: FloatArray, t_stop_s: float) -> tuple[float, float] | str:
    """The in-flight decay window, or why there is none.

    Within ``t ≤ t_stop_s`` (the first γ̇_d change, the first arrival, or the end of the data):
    from the first time ‖ξ_TC‖ has fallen to 1/e of its peak (the initial transient is over)
    to the time of its minimum after that (the floor left by path-following forcing), if that
    is at least :data:`MIN_WINDOW_S` long.
    """
    seg = np.flatnonzero((t_s <= t_stop_s) & np.isfinite(xi))
    if seg.size < 3:
        return "too few samples before the first pace change or arrival"
    x = xi[seg]
    kp = int(np.argmax(x))
    below = np.flatnonzero(x[kp:] <= x[kp] / math.e)
    if below.size == 0:
        return (
            f"‖ξ_TC‖ never falls to 1/e of its peak ({x[kp]:.3g} at {t_s[seg[kp]]:.2f} s) "
            f"before {t_s[seg[-1]]:.2f} s: no convergence seen"
        )
    ks = kp + int(below[0])
    ke = ks + int(np.argmin(x[ks:]))
    t0, t1 = float(t_s[seg[ks]]), float(t_s[seg[ke]])
    if t1 - t0 < MIN_WINDOW_S:
        return f"decay window {t0:.2f}-{t1:.2f} s is shorter than {MIN_WINDOW_S} s"
    return t0, t1


def unforced_window(
    t_s: FloatArray, xi: FloatArray, alpha_bar: FloatArray, gamma_dot_d: FloatArray
) -> tuple[float, float] | str:
    """The unforced decay window, or why there is none.

    Take the longest stretch of grid times on which every vehicle's ᾱ is zero (|ᾱ| ≤
    :data:`ALPHA_ZERO`) and no γ̇_d changes — there the coordination dynamics are exactly the
    linear system whose exact rate the theory computes (in a real run: after the last arrival,
    when ṗ_d = 0) — cut where ‖ξ_TC‖ falls below :data:`XI_FLOOR`. The window is its second
    half (the faster modes, excited when the forcing stopped, have decayed by then; the exact
    rate is the asymptotic one), if at least :data:`MIN_WINDOW_S` long.
    """
    if t_s.size < 3:
        return "too few samples"
    quiet = np.all(np.abs(alpha_bar) <= ALPHA_ZERO, axis=0)
    steady = np.ones_like(quiet)
    steady[1:] = np.abs(np.diff(gamma_dot_d, axis=1)).max(axis=0) <= 1e-9
    ok = quiet & steady & np.isfinite(xi)
    best: tuple[int, int] | None = None
    k = 0
    n = ok.size
    while k < n:
        if not ok[k]:
            k += 1
            continue
        e = k
        while e + 1 < n and ok[e + 1]:
            e += 1
        if best is None or t_s[e] - t_s[k] > t_s[best[1]] - t_s[best[0]]:
            best = (k, e)
        k = e + 1
    if best is None:
        return "ᾱ is never zero for every vehicle at once (no unforced stretch)"
    ks, ke = best
    floor = np.flatnonzero(xi[ks : ke + 1] < XI_FLOOR)
    if floor.size:
        ke = ks + int(floor[0]) - 1
    ke = max(ke, ks)
    mid = 0.5 * (float(t_s[ks]) + float(t_s[ke]))
    if t_s[ke] - mid < MIN_WINDOW_S:
        return (
            f"the second half of the longest unforced stretch ({t_s[ks]:.2f}-{t_s[ke]:.2f} s) "
            f"is shorter than {MIN_WINDOW_S} s"
        )
    return mid, float(t_s[ke])


# ------------------------------------------------------------------------------------ separation


@dataclass(frozen=True)
class FlownSeparation:
    """The closest approach of two vehicles on the common grid."""

    min_m: float
    """min over pairs and grid times of ‖p_i − p_j‖, m."""
    pair: tuple[int, int]
    t_s: float
    """Mission time of the closest approach, s."""


def min_separation(
    t_s: FloatArray, vehicle_ids: tuple[int, ...], p_enu_m: FloatArray
) -> FlownSeparation | None:
    """Minimum pairwise distance of positions ``(n, m, 3)`` (NaNs ignored; ``None`` if none)."""
    n = len(vehicle_ids)
    if n < 2:
        return None
    a, b = np.triu_indices(n, 1)
    d = np.linalg.norm(p_enu_m[a] - p_enu_m[b], axis=-1)  # (pairs, m)
    if not np.isfinite(d).any():
        return None
    flat = int(np.nanargmin(d))
    pk, tk = np.unravel_index(flat, d.shape)
    return FlownSeparation(
        float(d[pk, tk]), (vehicle_ids[a[pk]], vehicle_ids[b[pk]]), float(t_s[tk])
    )


# ------------------------------------------------------------------------------------ links


@dataclass(frozen=True)
class LinkTotals:
    """Counters summed over every link."""

    received: int
    dropped_by_schedule: int
    dropped_by_loss: int
    stale: int
    used: int


@dataclass(frozen=True)
class LinkSummary:
    """Per-link counters (receiver i, sender j), their totals, and schedule edges never heard."""

    links: tuple[LinkCounts, ...]
    totals: LinkTotals
    silent: tuple[tuple[int, int], ...]
    """Edges (i, j) of the schedule that received nothing (missing or ``received == 0``)."""


def link_summary(run: RunData) -> LinkSummary:
    """Collect the links of every vehicle's record."""
    links = tuple(lk for v in run.vehicle_ids for lk in run.records[v].links)
    totals = LinkTotals(
        *(
            sum(getattr(lk, c) for lk in links)
            for c in ("received", "dropped_by_schedule", "dropped_by_loss", "stale", "used")
        )
    )
    heard = {(lk.receiver, lk.sender) for lk in links if lk.received > 0}
    ids = set(run.vehicle_ids)
    edges = run.scenario.schedule.union_edges
    if run.scenario.schedule.tail is not None:
        edges = edges | run.scenario.schedule.tail.edges
    silent = tuple(sorted(e for e in edges if e[0] in ids and e[1] in ids and e not in heard))
    return LinkSummary(links, totals, silent)


# ------------------------------------------------------------------------------------ summary


@dataclass(frozen=True)
class VehicleSummary:
    """One vehicle's numbers."""

    vehicle_id: int
    arrival_mission_s: float | None
    """From the log (:func:`arrival_instant`), s."""
    agent_arrival_mission_s: float | None
    """As the agent recorded it in ``summary.json``, s."""
    final_gamma_s: float
    """γ_i at the final instant, s."""
    final_gamma_dot_error: float
    """γ̇_i − γ̇_d at the final instant."""
    max_e_pf_m: float
    """max ‖e_PF,i‖ over the mission rows, m."""
    t_max_e_pf_s: float
    """When that maximum occurred, s."""
    final_e_pf_m: float
    """‖e_PF,i‖ at the vehicle's arrival (interpolated), else at its last mission row, m."""
    gamma_end_of_log_s: float
    """γ_i in the last mission row, s."""
    mission_rows: int
    """Mission rows in the log."""
    max_tick_gap_s: float
    """Largest interval between consecutive mission rows, s (a stalled agent shows here)."""


@dataclass(frozen=True)
class ArrivalSummary:
    t_f_s: float
    """The mission's t_f, s."""
    spread_s: float
    """max − min of the arrival instants, s (NaN unless every vehicle arrived)."""
    first_s: float | None
    """The earliest arrival, s."""
    last_s: float | None
    """The latest arrival, s."""
    not_arrived: tuple[int, ...]
    """Vehicles whose γ never reached t_f."""
    log_vs_agent_max_diff_s: float
    """max |log-derived − agent-recorded| arrival instant, s (0 when none arrived)."""


@dataclass(frozen=True)
class CoordinationSummary:
    final_instant_s: float
    """The final instant, s."""
    final_instant_rule: str
    """``last arrival`` or ``end of data``."""
    final_max_gamma_diff_s: float
    """max_{i<j} |γ_i − γ_j| at the final instant, s."""
    peak_max_gamma_diff_s: float
    """Its maximum over the grid, s."""
    t_peak_max_gamma_diff_s: float
    """When, s."""
    final_max_gamma_dot_error: float
    """max_i |γ̇_i − γ̇_d| at the final instant."""
    peak_xi_tc: float
    """max ‖ξ_TC‖ over the grid."""
    t_peak_xi_tc_s: float
    final_xi_tc: float
    """‖ξ_TC‖ at the final instant."""
    pace_changes_s: tuple[float, ...]
    """Grid times after which γ̇_d changed, s."""
    decay_in_flight: DecayFit | None
    decay_in_flight_note: str
    """Why there is no in-flight fit (empty if there is)."""
    decay_unforced: DecayFit | None
    decay_unforced_note: str


@dataclass(frozen=True)
class RunSummary:
    """Everything the report states about one run."""

    run_dir: str
    kind: str
    scenario_source: str
    fleet: str
    vehicle_ids: tuple[int, ...]
    gains: tuple[float, float, float]
    """(a 1/s², b 1/s, ε m/s)."""
    grid_step_s: float
    """Step of the common grid, s."""
    grid_span_s: tuple[float, float]
    """Its first and last mission time, s."""
    arrival: ArrivalSummary
    coordination: CoordinationSummary
    vehicles: tuple[VehicleSummary, ...]
    flown_separation: FlownSeparation | None
    links: LinkSummary
    expected: ScenarioExpectations
    warnings: tuple[str, ...]

    def vehicle(self, vehicle_id: int) -> VehicleSummary:
        """The summary of one vehicle."""
        for v in self.vehicles:
            if v.vehicle_id == vehicle_id:
                return v
        raise KeyError(f"no vehicle {vehicle_id} in {self.run_dir}")

    @property
    def max_e_pf_m(self) -> float:
        """max over vehicles of max ‖e_PF,i‖, m."""
        return max(v.max_e_pf_m for v in self.vehicles)

    @property
    def arrivals_s(self) -> dict[int, float | None]:
        """Arrival instants by vehicle, s."""
        return {v.vehicle_id: v.arrival_mission_s for v in self.vehicles}


def _at(t: FloatArray, values: FloatArray, when: float) -> float:
    ok = np.isfinite(values)
    if not ok.any():
        return math.nan
    return float(np.interp(when, t[ok], values[ok]))


def _vehicle(
    log: VehicleLog, arrival: float | None, agent_arrival: float | None, final_s: float
) -> VehicleSummary:
    m = mission_rows(log)
    t = log.t_mission_s[m]
    e = log.e_pf_m[m]
    ok = np.isfinite(e)
    if ok.any():
        k = int(np.nanargmax(e))
        max_e, t_max_e = float(e[k]), float(t[k])
        final_e = _at(t, e, arrival) if arrival is not None else float(e[ok][-1])
    else:
        max_e = t_max_e = final_e = math.nan
    gd_err = log.gamma_dot[m] - log.gamma_dot_d[m]
    return VehicleSummary(
        vehicle_id=log.vehicle_id,
        arrival_mission_s=arrival,
        agent_arrival_mission_s=agent_arrival,
        final_gamma_s=_at(t, log.gamma_s[m], final_s),
        final_gamma_dot_error=_at(t, gd_err, final_s),
        max_e_pf_m=max_e,
        t_max_e_pf_s=t_max_e,
        final_e_pf_m=final_e,
        gamma_end_of_log_s=float(log.gamma_s[m][-1]),
        mission_rows=int(t.size),
        max_tick_gap_s=float(np.diff(t).max()) if t.size > 1 else math.nan,
    )


def summarize(run: RunData, series: FleetSeries, expected: ScenarioExpectations) -> RunSummary:
    """The summary of a run (see the module docstring for every definition)."""
    sc = run.scenario
    t_f = sc.mission.t_f_s
    ids = run.vehicle_ids
    warnings = list(run.warnings)
    # Arrivals first: they fix the final instant.
    arrivals = {}
    for v in ids:
        m = mission_rows(run.logs[v])
        arrivals[v] = arrival_instant(run.logs[v].t_mission_s[m], run.logs[v].gamma_s[m], t_f)
    not_arrived = tuple(v for v in ids if arrivals[v] is None)
    done = [a for a in arrivals.values() if a is not None]
    t = series.t_s
    if not not_arrived:
        final_s, rule = min(max(done), float(t[-1])), "last arrival"
    else:
        final_s, rule = float(t[-1]), "end of data"
    vehicles = tuple(
        _vehicle(run.logs[v], arrivals[v], run.records[v].arrival_mission_s, final_s) for v in ids
    )
    for v in ids:
        log = run.logs[v]
        m = mission_rows(log)
        if m.any():
            last = int(np.flatnonzero(m)[-1])
            after = log.phase[last + 1 :]
            left = np.flatnonzero(~np.isin(after, COORDINATING_PHASES))
            if left.size and arrivals[v] is None:
                k = last + 1 + int(left[0])
                warnings.append(
                    f"vehicle {v} left the mission before arriving (phase {log.phase[k]} "
                    f"at mission time {log.t_mission_s[k]:.3f} s)"
                )
    diffs = []
    for vs in vehicles:
        a, b = vs.arrival_mission_s, vs.agent_arrival_mission_s
        if (a is None) != (b is None):
            warnings.append(
                f"vehicle {vs.vehicle_id}: the log says arrival {a}, summary.json says {b}"
            )
        elif a is not None and b is not None:
            diffs.append(abs(a - b))
    max_diff = max(diffs, default=0.0)
    if max_diff > ARRIVAL_AGREEMENT_S:
        warnings.append(
            f"log-derived and agent-recorded arrival instants differ by up to {max_diff:.3g} s"
        )
    arrival = ArrivalSummary(
        t_f_s=t_f,
        spread_s=(max(done) - min(done)) if not not_arrived else math.nan,
        first_s=min(done) if done else None,
        last_s=max(done) if done else None,
        not_arrived=not_arrived,
        log_vs_agent_max_diff_s=max_diff,
    )
    # Coordination on the grid.
    ce = series.coordination_error_s
    xi = series.xi_tc_norm
    kp = int(np.nanargmax(ce))
    kx = int(np.nanargmax(xi))
    final_g = np.array([vs.final_gamma_s for vs in vehicles])
    final_gd = np.array([vs.final_gamma_dot_error for vs in vehicles])
    final_xi = _at(t, xi, final_s)
    changes = pace_changes(series)
    stop = min([float(t[-1]), *(float(c) for c in changes[:1]), *([min(done)] if done else [])])
    fw = flight_window(t, xi, stop)
    fit_f = note_f = None
    if isinstance(fw, str):
        note_f = fw
    else:
        fit_f = fit_decay(t, xi, *fw, "in flight")
    uw = unforced_window(t, xi, series.alpha_bar, series.gamma_dot_d)
    fit_u = note_u = None
    if isinstance(uw, str):
        note_u = uw
    else:
        fit_u = fit_decay(t, xi, *uw, "unforced")
    coordination = CoordinationSummary(
        final_instant_s=final_s,
        final_instant_rule=rule,
        final_max_gamma_diff_s=float(np.ptp(final_g)),
        peak_max_gamma_diff_s=float(ce[kp]),
        t_peak_max_gamma_diff_s=float(t[kp]),
        final_max_gamma_dot_error=float(np.max(np.abs(final_gd))),
        peak_xi_tc=float(xi[kx]),
        t_peak_xi_tc_s=float(t[kx]),
        final_xi_tc=final_xi,
        pace_changes_s=tuple(float(c) for c in changes),
        decay_in_flight=fit_f,
        decay_in_flight_note=note_f or ("" if fit_f else "fewer than 3 positive samples"),
        decay_unforced=fit_u,
        decay_unforced_note=note_u or ("" if fit_u else "fewer than 3 positive samples"),
    )
    g = sc.mission.gains
    return RunSummary(
        run_dir=str(run.path),
        kind=run.kind,
        scenario_source=run.scenario_source,
        fleet=run.fleet,
        vehicle_ids=ids,
        gains=(g.a, g.b, g.epsilon_m_s),
        grid_step_s=series.step_s,
        grid_span_s=(float(t[0]), float(t[-1])),
        arrival=arrival,
        coordination=coordination,
        vehicles=vehicles,
        flown_separation=min_separation(t, ids, series.p_enu_m),
        links=link_summary(run),
        expected=expected,
        warnings=tuple(warnings),
    )
