"""Writing synthetic run directories with known answers (the agent's own FlightLog)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from tcpf_core.scenario import loads_scenario
from tcpf_core.trajectories import FleetTrajectories
from tcpf_gcs.agent.flightlog import FlightLog, FlightRow

PAPER_PATH = Path("scenarios/paper_5quad.toml")


def _floats(v: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


GammaFn = Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]]


def write_synthetic_run(
    directory: Path,
    scenario_text: str,
    gamma: GammaFn,
    *,
    t_end_s: float = 25.0,
    dt_s: float = 0.01,
    e_pf: Callable[[np.ndarray, int], np.ndarray] | None = None,
    links: dict[int, dict[str, dict[str, int]]] | None = None,
    time_offsets_s: Sequence[float] | None = None,
    phases: Callable[[np.ndarray, int], Sequence[str]] | None = None,
) -> Path:
    """A run directory with prescribed γ_i(t), γ̇_i(t) (``gamma(t, k)`` for the k-th vehicle),
    γ̇_d = 1, ᾱ = 0, positions on the planned trajectories at γ (plus ``e_pf`` along +x),
    written with the agent's own :class:`FlightLog`.

    ``time_offsets_s[k]`` shifts vehicle k's tick instants (SITL-like unaligned clocks);
    ``phases(t, k)`` gives the agent phase of each row (default ``RUNNING``).
    """
    sc = loads_scenario(scenario_text, "synthetic")
    fleet = FleetTrajectories.from_scenario_configs(sc.trajectories, sc.mission.t_f_s)
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "scenario.toml").write_text(scenario_text, encoding="utf-8")
    arrivals = {}
    for k, vid in enumerate(sc.vehicle_ids):
        off = time_offsets_s[k] if time_offsets_s is not None else 0.0
        t = off + dt_s * np.arange(round(t_end_s / dt_s) + 1)
        g, gd = gamma(t, k)
        err = e_pf(t, k) if e_pf is not None else np.zeros_like(t)
        pd = fleet[vid].position(g)
        phase = list(phases(t, k)) if phases is not None else ["RUNNING"] * t.size
        log = FlightLog(directory / "vehicles" / str(vid))
        # Two rows before the mission (NaN mission time), as a real agent logs them.
        for pre in (-0.02, -0.01):
            log.write(
                FlightRow(
                    t_s=pre,
                    t_mission_s=math.nan,
                    phase="READY",
                    mode="OFFBOARD",
                    armed=True,
                    link_ok=True,
                    p_enu_m=_floats(pd[0]),
                )
            )
        arrival = None
        for m in range(t.size):
            p = _floats((pd[m, 0] + err[m], pd[m, 1], pd[m, 2]))
            log.write(
                FlightRow(
                    t_s=float(t[m]) + 1.0,
                    t_mission_s=float(t[m]),
                    phase=phase[m],
                    mode="OFFBOARD",
                    armed=True,
                    link_ok=True,
                    gamma=float(g[m]),
                    gamma_dot=float(gd[m]),
                    gamma_dot_d=1.0,
                    alpha_bar=0.0,
                    e_pf_enu_m=(float(err[m]), 0.0, 0.0),
                    p_enu_m=p,
                    v_enu_m_s=(0.0, 0.0, 0.0),
                    pd_enu_m=_floats(pd[m]),
                )
            )
            if arrival is None and g[m] >= sc.mission.t_f_s and m > 0:
                f = (sc.mission.t_f_s - g[m - 1]) / (g[m] - g[m - 1])
                arrival = float(t[m - 1] + f * (t[m] - t[m - 1]))
        arrivals[vid] = arrival
        log.summary = {
            "vehicle_id": vid,
            "arrival_mission_s": arrival,
            "gamma": float(g[-1]),
            "links": (links or {}).get(vid, {}),
        }
        log.close()
    (directory / "run.json").write_text(
        json.dumps(
            {
                "kind": "sitl",
                "scenario": "synthetic.toml",
                "fleet": sc.mission.fleet,
                "vehicles": list(sc.vehicle_ids),
                "t0_utc_ns": 0,
                "arrival_mission_s": {str(k): v for k, v in arrivals.items()},
            }
        ),
        encoding="utf-8",
    )
    (directory / "events.csv").write_text('t_s,sender,text\n0.0,1,"vehicle 1: synthetic"\n')
    return directory
