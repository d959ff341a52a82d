"""The fleet's logs aligned on one mission-time grid.

Rows are per agent tick; in a SITL run each agent ticks on its own clock, so the vehicles'
mission times differ slightly (and an agent may stall). :func:`align` interpolates every
vehicle's log linearly onto one uniform grid:

* each vehicle contributes its *mission rows*: the rows in which its agent was coordinating
  (phase ``RUNNING`` or ``ARRIVED``; after a hand-over to the autopilot — LAND, HOLD, a
  failsafe — γ is still logged but frozen), with finite mission time and γ, strictly
  increasing in time (a row whose time does not exceed every earlier one is skipped);
* the grid runs from the latest first mission row to the earliest last mission row (the span
  in which every vehicle has γ), with the median tick interval of all vehicles' mission rows
  as its step;
* values are interpolated linearly between a vehicle's neighbouring rows; a NaN in either
  neighbour gives NaN (positions while a MAVLink link was down stay unknown).

For a lockstep run every vehicle ticks at the same instants and the grid reproduces the rows.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tcpf_core.coordination import q_matrix
from tcpf_gcs.report.rundir import VehicleLog

__all__ = ["COORDINATING_PHASES", "FleetSeries", "NoCommonTimeError", "align", "mission_rows"]

FloatArray = NDArray[np.float64]


class NoCommonTimeError(ValueError):
    """The vehicles' mission rows do not overlap in time (``vehicle_id`` names the culprit)."""

    def __init__(self, vehicle_id: int, problem: str) -> None:
        self.vehicle_id = vehicle_id
        super().__init__(f"vehicle {vehicle_id}: {problem}")


COORDINATING_PHASES: tuple[str, ...] = ("RUNNING", "ARRIVED")
"""Agent phases in which γ is integrated (after a hand-over γ is logged but frozen)."""


def mission_rows(log: VehicleLog) -> NDArray[np.bool_]:
    """Mask of the rows used: phase RUNNING or ARRIVED, finite mission time and γ, strictly
    increasing mission time."""
    t = log.t_mission_s
    ok = np.isfinite(t) & np.isfinite(log.gamma_s) & np.isin(log.phase, COORDINATING_PHASES)
    tf = np.where(ok, t, -np.inf)
    prev = np.maximum.accumulate(np.concatenate([[-np.inf], tf[:-1]]))
    return ok & (tf > prev)


@dataclass(frozen=True, eq=False)
class FleetSeries:
    """Every vehicle on the common grid: arrays of shape ``(n, m)`` (vectors ``(n, m, 3)``),
    rows in ``vehicle_ids`` order."""

    vehicle_ids: tuple[int, ...]
    t_s: FloatArray
    """The grid, mission time, s, shape (m,)."""
    gamma_s: FloatArray
    """γ_i, s."""
    gamma_dot: FloatArray
    """γ̇_i."""
    gamma_dot_d: FloatArray
    """γ̇_d as each vehicle logged it."""
    alpha_bar: FloatArray
    """ᾱ_i, 1/s²."""
    e_pf_m: FloatArray
    """‖e_PF,i‖, m."""
    p_enu_m: FloatArray
    """Flown positions, m."""

    @property
    def step_s(self) -> float:
        """Grid step, s."""
        return float(self.t_s[1] - self.t_s[0]) if self.t_s.size > 1 else 0.0

    @property
    def coordination_error_s(self) -> FloatArray:
        """max_{i<j} |γ_i − γ_j| = max_i γ_i − min_i γ_i at every grid time, s."""
        return np.ptp(self.gamma_s, axis=0)

    @property
    def gamma_dot_error(self) -> FloatArray:
        """max_i |γ̇_i − γ̇_d| at every grid time."""
        return np.max(np.abs(self.gamma_dot - self.gamma_dot_d), axis=0)

    @property
    def xi_tc_norm(self) -> FloatArray:
        """‖ξ_TC‖ = ‖[Qγ; γ̇ − γ̇_d 1]‖ at every grid time (s and s/s mixed, as in the paper)."""
        n = len(self.vehicle_ids)
        if n < 2:
            return np.linalg.norm(self.gamma_dot - self.gamma_dot_d, axis=0)
        qg = q_matrix(n) @ self.gamma_s
        rate = self.gamma_dot - self.gamma_dot_d
        return np.sqrt(np.sum(qg * qg, axis=0) + np.sum(rate * rate, axis=0))


def align(logs: Mapping[int, VehicleLog]) -> FleetSeries:
    """Interpolate the vehicles' mission rows onto the common grid (see the module docstring).

    Raises
    ------
    NoCommonTimeError
        If a vehicle has fewer than two mission rows, or the vehicles' spans do not overlap.
    """
    ids = tuple(logs)
    masks = {v: mission_rows(logs[v]) for v in ids}
    for v in ids:
        if int(masks[v].sum()) < 2:
            raise NoCommonTimeError(v, "fewer than two mission rows (the mission never ran)")
    times = {v: logs[v].t_mission_s[masks[v]] for v in ids}
    lo = max(float(t[0]) for t in times.values())
    hi = min(float(t[-1]) for t in times.values())
    if hi <= lo:
        late = max(ids, key=lambda v: float(times[v][0]))
        raise NoCommonTimeError(
            late, f"its mission rows start at {lo:.3f} s, after another vehicle's end ({hi:.3f} s)"
        )
    step = float(np.median(np.concatenate([np.diff(t) for t in times.values()])))
    count = int(np.floor((hi - lo) / step + 1e-9)) + 1
    grid = lo + step * np.arange(count)
    grid[-1] = min(grid[-1], hi)

    def on_grid(v: int, values: FloatArray) -> FloatArray:
        return np.interp(grid, times[v], values[masks[v]])

    def stack(name: str) -> FloatArray:
        return np.stack([on_grid(v, getattr(logs[v], name)) for v in ids])

    pos = np.stack(
        [np.stack([on_grid(v, logs[v].p_enu_m[:, k]) for k in range(3)], axis=-1) for v in ids]
    )
    out = FleetSeries(
        vehicle_ids=ids,
        t_s=grid,
        gamma_s=stack("gamma_s"),
        gamma_dot=stack("gamma_dot"),
        gamma_dot_d=stack("gamma_dot_d"),
        alpha_bar=stack("alpha_bar"),
        e_pf_m=stack("e_pf_m"),
        p_enu_m=pos,
    )
    for a in (out.t_s, out.gamma_s, out.gamma_dot, out.gamma_dot_d, out.alpha_bar, out.e_pf_m):
        a.setflags(write=False)
    out.p_enu_m.setflags(write=False)
    return out
