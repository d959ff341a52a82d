"""Scale: 10 and 20 vehicles (planned trajectories, 3-slot circulant schedules satisfying
Assumption 3 at a useful rate) in the lockstep harness and in co-hosted SITL (one simulator
process, one agent process).

The scale scenarios' networks are ``circulant_schedule(n, (2, 5, 6), "0.03")``: in each 0.03 s
slot every vehicle hears one neighbour, no slot is connected, Assumption 3 holds with
T = 0.09 s, δ = 0.03 s, and the exact asymptotic rate is 0.592 1/s (n = 10) and 0.561 1/s
(n = 20), the paper's 0.560 1/s. The former directed rings (one edge per slot) also satisfied
Assumption 3 but converged at 0.0145 and 0.0019 1/s, too slowly to act within a mission:
:func:`test_scale_schedules_converge_at_a_useful_rate` keeps such a schedule from coming back.

The scale scenarios are planned with climbs and descents within 2.5 m/s
(``v_up_max_m_s``/``v_down_max_m_s`` of their plan specs) and boot their vehicles with
``MPC_Z_VEL_MAX_DN = 3`` m/s (PX4's default ``MPC_Z_VEL_MAX_UP``, 3 m/s, stays), so an autopilot
with PX4's vertical speed limits can fly them as shipped:
:func:`test_planned_vertical_speeds_are_within_the_autopilot_limits` checks it.

The flight helpers are shared with ``bench/bench_scale.py``, which times the same flights for
n = 5, 10, 20 and flies co-hosted SITL with 10 and 20 vehicles (docs/benchmarks.md § Scale). In
CI: the two lockstep flights and the co-hosted SITL flight of 10 vehicles (~60 s on 2 cores;
the suite runs on two pytest-xdist workers).
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fleet_helpers import assert_all_down, launch

from sim_vehicles.parameters import default_param_specs
from tcpf_core.scenario import Scenario, load_scenario
from tcpf_core.theory.assumption3 import check_assumption3, spanning_tree
from tcpf_core.theory.rates import exact_rate
from tcpf_core.topology import circulant_schedule
from tcpf_core.trajectories.trajectory import Trajectory
from tcpf_gcs.cli.gcs_common import fleet_clock
from tcpf_gcs.gcs.fleet_view import FleetView
from tcpf_gcs.gcs.mission import MissionError, run_mission
from tcpf_gcs.lockstep import LockstepResult, run_lockstep

pytestmark = pytest.mark.slow

SCALE = {10: Path("scenarios/scale_10.toml"), 20: Path("scenarios/scale_20.toml")}

# Measured bounds (docs/benchmarks.md § Scale, 2026-12-13 with the circulant schedules).
LOCKSTEP_SPREAD_BOUND_S = {10: 0.005, 20: 0.005}
"""Lockstep: 10 vehicles 0.35 ms measured, 20 vehicles 0.12 ms (deterministic; the directed rings
gave 6.2 and 2.1 ms). Bound ×14 the larger, to absorb changes of the controller or the
simulated vehicle, and still below what the rings gave."""
SITL_SPREAD_BOUND_S = {10: 0.02, 20: 0.02}
"""Co-hosted SITL: 10 vehicles 1.39 and 1.34 ms measured in two flights (the directed ring:
55 and 62 ms); bound ×14 the larger, 2.5× inside the paper's 0.05 s. No 20-vehicle flight
arrived on 2026-12-13 with either schedule (a simulator failsafe, docs/benchmarks.md § Scale):
its bound is the 10-vehicle one, checked by ``bench_scale`` only."""
SCHEDULE_OFFSETS = (2, 5, 6)
"""Ring offsets of the scale scenarios' three slots (:func:`circulant_schedule`)."""
MIN_EXACT_RATE_PER_S = 0.5
"""The scale scenarios' schedules must converge at least this fast (exact asymptotic rate of
the coordination error, ``tcpf-gcs topology check``): a time constant of at most 2 s, short
against a 25-45 s mission. They reach 0.592 (n = 10) and 0.561 1/s (n = 20), the paper's
schedule 0.560 1/s; the former directed rings, 0.0145 and 0.0019 1/s, fall short 34- and
260-fold."""
VERTICAL_HEADROOM = 1.15
"""Every scale scenario leaves the autopilot this factor above the planned vertical speeds
(2.5 m/s planned against 3 m/s: 1.2), room for the path follower's corrections."""


# ------------------------------------------------------------------------------ scenarios


def planned_vertical_speeds_m_s(scenario: Scenario, samples: int = 2001) -> tuple[float, float]:
    """Fastest planned climb and descent over the fleet (positive numbers), m/s."""
    t = np.linspace(0.0, scenario.mission.t_f_s, samples)
    climb = descent = 0.0
    for tr in scenario.trajectories:
        vz = Trajectory.from_config(tr, scenario.mission.t_f_s).velocity(t)[:, 2]
        climb, descent = max(climb, float(vz.max())), max(descent, float(-vz.min()))
    return climb, descent


def vertical_limits_m_s(scenario: Scenario) -> tuple[float, float]:
    """The (MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN) the scenario's vehicles boot with."""
    specs = {s.name: s for s in default_param_specs(scenario.vehicle_model, 1)}
    p = scenario.autopilot_params
    return (
        p.get("MPC_Z_VEL_MAX_UP", specs["MPC_Z_VEL_MAX_UP"].default),
        p.get("MPC_Z_VEL_MAX_DN", specs["MPC_Z_VEL_MAX_DN"].default),
    )


def schedule_rate_per_s(scenario: Scenario) -> float:
    """Exact asymptotic rate of the scenario's coordination error (its gains and schedule), 1/s."""
    g = scenario.mission.gains
    return exact_rate(scenario.schedule, g.a, g.b).rate_per_s


# ---------------------------------------------------------------------------------- flights


def fly_lockstep(scenario: Scenario) -> tuple[LockstepResult, float]:
    """One lockstep flight (no run directory) and its CPU time, s."""
    cpu0 = time.process_time()
    result = run_lockstep(scenario)
    return result, time.process_time() - cpu0


def process_cpu_s(pid: int) -> float:
    """User + system CPU time of a live process (all its threads), s (``/proc/<pid>/stat``)."""
    text = Path(f"/proc/{pid}/stat").read_text()
    fields = text[text.rindex(")") + 2 :].split()  # after "pid (comm) "
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system


@dataclass
class SitlFlight:
    """What a co-hosted SITL flight measured (see :func:`fly_cohosted`)."""

    scenario: Scenario
    run_dir: Path
    bring_up_s: float = math.nan
    """Launcher start to every vehicle healthy, s."""
    flight_wall_s: float = math.nan
    """Launcher start to the last arrival, s (bring-up, takeoff, start points, mission)."""
    mission_wall_s: float = math.nan
    """Wall time of the measured window: from START to the last arrival, s."""
    mission_span_s: float = math.nan
    """Mission time covered by that window, s (0 → last arrival)."""
    cpu_s: dict[str, float] = field(default_factory=dict)
    """CPU time over the window per process (``simulators``, ``agents``, ``launcher``: the
    router and the GCS in this process), s."""
    arrivals: dict[int, float | None] = field(default_factory=dict)
    """Arrival instants from the agents' flight logs (``summary.json``), mission time, s."""
    sim_loop: dict[str, Any] = field(default_factory=dict)
    """The simulator host's loop statistics (its ``tcpf-sim-vehicle loop`` line)."""
    agent_loop: dict[int, dict[str, float]] = field(default_factory=dict)
    """Each agent's loop statistics (``summary.json`` ``loop``)."""
    load_average: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    """os.getloadavg() at the end of the mission."""
    error: str | None = None
    """Why the ground station stopped the mission (a :class:`MissionError`), or ``None``."""

    @property
    def spread_s(self) -> float:
        """Arrival spread, s (NaN unless every vehicle arrived)."""
        ts = list(self.arrivals.values())
        if not ts or any(t is None for t in ts):
            return math.nan
        return max(ts) - min(ts)  # type: ignore[type-var]


def fly_cohosted(
    scenario_path: Path, run_dir: Path, *, start_lead_s: float = 2.0, clock: str = "wall"
) -> SitlFlight:
    """Fly a scenario file in co-hosted SITL (``FleetOptions(cohost=True)``): bring-up, takeoff,
    start points, the mission until every vehicle arrived; measure; take the fleet down and
    check that nothing is left (``assert_all_down``). ``clock="sim"``: on the fleet clock, the
    mission sequence taking part in it."""
    launcher = launch(scenario_path, run_dir, cohost=True, healthy_timeout_s=60.0, clock=clock)
    flight = SitlFlight(launcher.scenario, run_dir)
    procs = {"simulators": "simulators", "agents": "agents"}
    t_start = time.monotonic()
    marks: dict[str, tuple[float, dict[str, float]]] = {}

    def sample() -> tuple[float, dict[str, float]]:
        cpu = {k: process_cpu_s(launcher.supervisor.processes[n].pid) for k, n in procs.items()}
        return time.monotonic(), cpu | {"launcher": _own_cpu_s()}

    def progress(msg: str) -> None:
        if msg == "fly":  # START was just accepted: mission time 0 is start_lead_s ahead
            marks["start"] = sample()

    try:
        launcher.up()
        flight.bring_up_s = launcher.bring_up_s
        wclock = fleet_clock(launcher.session, participate=True)
        view = FleetView(launcher.session, wclock.monotonic, run_dir / "gcs" / "events.csv")
        try:
            run_mission(
                launcher.session,
                launcher.scenario,
                view,
                progress=progress,
                start_lead_s=start_lead_s,
                land=False,
                hold_after_s=0.0,
                clock=wclock,
            )
        except MissionError as exc:  # recorded: the caller asserts (or reports) it
            flight.error = str(exc)
        finally:
            view.close()
            if hasattr(wclock, "close"):
                wclock.close()
        marks["end"] = sample()
        flight.load_average = os.getloadavg()
    finally:
        launcher.down()
        assert_all_down(launcher)
    (t0, c0), (t1, c1) = marks.get("start", marks["end"]), marks["end"]
    flight.flight_wall_s = t1 - t_start
    flight.mission_wall_s = t1 - t0
    flight.cpu_s = {k: c1[k] - c0[k] for k in c0}
    for vid in flight.scenario.vehicle_ids:
        s = json.loads((run_dir / "vehicles" / str(vid) / "summary.json").read_text())
        flight.arrivals[vid] = s["arrival_mission_s"]
        flight.agent_loop[vid] = s["loop"]
    flight.mission_span_s = max(
        (t for t in flight.arrivals.values() if t is not None), default=math.nan
    )
    log = launcher.supervisor.processes["simulators"].log_path.read_text(encoding="utf-8")
    loops = [x for x in log.splitlines() if x.startswith("tcpf-sim-vehicle loop ")]
    flight.sim_loop = json.loads(loops[-1].split(" ", 2)[2]) if loops else {}
    return flight


# ------------------------------------------------------------------------------------ tests


@pytest.mark.parametrize("n", [10, 20])
def test_scale_schedules_converge_at_a_useful_rate(n: int) -> None:
    """The committed schedule is the 3-slot circulant one, satisfies Assumption 3 with the T and
    δ it claims, is never connected at an instant, and converges at a useful exact rate."""
    sc = load_scenario(SCALE[n])
    expected = circulant_schedule(n, SCHEDULE_OFFSETS, "0.03")
    assert sc.schedule.periodic
    assert [(s.graph.edges, s.duration_s) for s in sc.schedule.slots] == [
        (s.graph.edges, s.duration_s) for s in expected.slots
    ]
    assert (sc.network.T_s, sc.network.delta_s) == (Fraction(9, 100), Fraction(3, 100))
    verdict = check_assumption3(sc.schedule, sc.network.T_s, sc.network.delta_s)
    assert verdict.holds and verdict.delta_star_s == sc.network.delta_s
    for slot in sc.schedule.slots:  # connected only in the integral sense, as the paper's
        assert spanning_tree(sc.vehicle_ids, slot.graph.edges, best_root=False)[2]
    assert schedule_rate_per_s(sc) >= MIN_EXACT_RATE_PER_S


@pytest.mark.parametrize("n", [10, 20])
def test_planned_vertical_speeds_are_within_the_autopilot_limits(n: int) -> None:
    sc = load_scenario(SCALE[n])
    climb, descent = planned_vertical_speeds_m_s(sc)
    up, dn = vertical_limits_m_s(sc)
    assert VERTICAL_HEADROOM * climb <= up, (climb, up)
    assert VERTICAL_HEADROOM * descent <= dn, (descent, dn)
    specs = {s.name: s for s in default_param_specs(sc.vehicle_model, 1)}
    for name, value in sc.autopilot_params.items():  # within the parameters' ranges
        assert specs[name].minimum <= value <= specs[name].maximum, (name, value)


@pytest.mark.parametrize("n", [10, 20])
def test_lockstep_fleet_arrives_together(n: int) -> None:
    scenario = load_scenario(SCALE[n])
    result, cpu_s = fly_lockstep(scenario)
    assert all(t is not None for t in result.arrival_mission_s.values()), result.arrival_mission_s
    assert len(result.arrival_mission_s) == n
    assert result.arrival_spread_s <= LOCKSTEP_SPREAD_BOUND_S[n], result.arrival_mission_s
    assert cpu_s > 0.0 and result.sim_s > scenario.mission.t_f_s


def test_cohosted_sitl_10_vehicles(tmp_path: Path) -> None:
    """On the fleet clock (the real-time load of co-hosting is ``bench/bench_scale.py``'s)."""
    f = fly_cohosted(SCALE[10], tmp_path / "run", clock="sim")
    assert f.error is None, f.error
    assert all(t is not None for t in f.arrivals.values()) and len(f.arrivals) == 10, f.arrivals
    assert f.spread_s <= SITL_SPREAD_BOUND_S[10], f.arrivals
    assert f.cpu_s["simulators"] > 0.0 and f.cpu_s["agents"] > 0.0
    assert f.sim_loop, "the simulator host printed no loop statistics"
