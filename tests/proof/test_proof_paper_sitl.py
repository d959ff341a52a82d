"""The paper result in the SITL harness, compared with the lockstep harness (issue 7, item 1).

One SITL flight of ``scenarios/paper_5quad.toml`` on the fleet clock (``--clock sim``, the
simulators and the agents each co-hosted in one process) — MAVLink over UDP between those
processes, γ over Zenoh, the ground station's mission sequence — kept coordinating 3 s after the
last arrival (``mission_cases.fly_sitl``), against the lockstep flight of the same scenario.
Both are read through the report and compared with :func:`tcpf_gcs.report.compare`
(differences lockstep − SITL).

On the fleet clock every phase of a tick consumes exactly what the previous one sent, so the
flight is the same on a quiet and on a loaded machine, and it runs the lockstep harness's rounds
(physics, then every agent, then delivery) over the real wire. What still differs from lockstep
(docs/architecture.md § Fleet clock): the vehicles took off and flew to their start points
before mission time 0 (lockstep resets them there), telemetry is MAVLink's (float32, position
at 50 Hz predicted to the tick, ms time stamps), and the ground station decides every 100 ms.

Tolerances (measured 2026-12-21: first arrival 0.12 ms after lockstep's, spreads equal to
0.01 ms, the same numbers on every run and process layout):

* **arrival instants** — the fleet's common shift, mean_i Δ_i, within 5 ms, and each vehicle's
  deviation from it, |Δ_i − mean Δ|, within 2 ms. (On the wall clock the common shift was
  −37 to −82 ms: the simulator sent the messages it built after earlier physics steps of a
  tick with the last, so agents read positions up to 7.5 ms fresher than they were, a
  vehicle-dependent perception lag coordination turns into a common delay; fixed: messages
  are built at the end of the tick.)
* **final γ** (γ_i at each run's last arrival) — within 2 ms per vehicle.
* **peak coordination error** max_t max|γ_i − γ_j| — within 2 ms of lockstep's.
* **peak ‖e_PF‖** per vehicle — within 0.05 m: the start error (t ≈ 0), where the SITL
  vehicles hover within the ground station's settle bound (0.05 m) of the start point the
  lockstep vehicles are reset to.

The decay of ‖ξ_TC‖ after the arrivals is checked in SITL too: the agents' coordination must be
the theory's linear system, as in lockstep (``predicted_fit``; 2 %).

If an assertion fails, the message carries the agents' loop statistics
(``vehicles/*/summary.json`` → ``loop``).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import pytest
from fleet_helpers import assert_all_down, launch

from tcpf_gcs.gcs.mission import MissionOutcome
from tcpf_gcs.report import Analysis, Comparison, analyse, compare

pytestmark = pytest.mark.slow

ARRIVAL_SHIFT_S = 0.005
ARRIVAL_DEVIATION_S = 0.002
FINAL_GAMMA_S = 0.002
PEAK_COORD_S = 0.002
PEAK_E_PF_M = 0.05


@dataclass(frozen=True, eq=False)
class SitlFlight:
    outcome: MissionOutcome
    sitl: Analysis
    comparison: Comparison
    """compare(SITL, lockstep): differences lockstep − SITL."""
    loop: dict[int, dict]
    """Each agent's loop statistics (lateness), for failure messages."""

    def why(self) -> str:
        late = {v: round(s.get("lateness_p99_ms", float("nan")), 1) for v, s in self.loop.items()}
        return f"agents' loop statistics: {late}"


@pytest.fixture(scope="module")
def flight(
    tmp_path_factory: pytest.TempPathFactory, cases: ModuleType, paper
) -> Iterator[SitlFlight]:
    run_dir = tmp_path_factory.mktemp("sitl") / "paper"
    launcher = launch(cases.PAPER, run_dir, clock="sim", processes=1)
    try:
        outcome = cases.fly_sitl(launcher, after_arrival_s=3.0)
    finally:
        launcher.down()
        assert_all_down(launcher)
    sitl = analyse(run_dir)
    loop = {
        v: json.loads((run_dir / "vehicles" / str(v) / "summary.json").read_text()).get("loop", {})
        for v in sitl.summary.vehicle_ids
    }
    yield SitlFlight(
        outcome, sitl, compare(sitl.summary, paper.summary, ("sitl", "lockstep")), loop
    )


def test_sitl_fleet_arrives_together(flight: SitlFlight) -> None:
    s = flight.sitl.summary
    assert s.kind == "sitl"
    assert s.arrival.not_arrived == (), flight.why()
    assert s.arrival.spread_s <= 0.05, (s.arrivals_s, flight.why())
    # Every link of the schedule carried γ over Zenoh and entered the law.
    assert s.links.silent == ()
    assert all(lk.used > 0 for lk in s.links.links)
    # The ground station's telemetry-based arrival estimate agrees with the agents' logs
    # within a telemetry period (10 Hz) plus a tick.
    for vid, t in flight.outcome.arrival_s.items():
        assert abs(t - s.vehicle(vid).arrival_mission_s) <= 0.11
    # Every agent flew from the mission time 0 the GCS announced.
    for vid in s.vehicle_ids:
        doc = json.loads((Path(s.run_dir) / "vehicles" / str(vid) / "summary.json").read_text())
        assert doc["t0_utc_ns"] == flight.outcome.t0_utc_ns, vid


def test_arrival_instants_agree_with_lockstep(flight: SitlFlight) -> None:
    diffs = {v.vehicle_id: v.arrival_diff_s for v in flight.comparison.vehicles}
    assert len(diffs) == 5
    shift = sum(diffs.values()) / len(diffs)
    assert abs(shift) <= ARRIVAL_SHIFT_S, (diffs, flight.why())
    for vid, d in diffs.items():
        assert abs(d - shift) <= ARRIVAL_DEVIATION_S, (vid, diffs, flight.why())


def test_final_gamma_agrees_with_lockstep(flight: SitlFlight) -> None:
    for v in flight.comparison.vehicles:
        assert abs(v.final_gamma_diff_s) <= FINAL_GAMMA_S, (v, flight.why())


def test_peak_coordination_error_agrees_with_lockstep(flight: SitlFlight) -> None:
    d = flight.comparison.fleet_delta("peak_max_gamma_diff_s")
    assert abs(d.diff) <= PEAK_COORD_S, (d, flight.why())


def test_peak_path_following_error_agrees_with_lockstep(flight: SitlFlight) -> None:
    for v in flight.comparison.vehicles:
        assert abs(v.peak_e_pf_diff_m) <= PEAK_E_PF_M, (v, flight.why())
    d = flight.comparison.fleet_delta("max_e_pf_m")
    assert abs(d.diff) <= PEAK_E_PF_M


def test_sitl_coordination_is_the_exact_linear_system(
    flight: SitlFlight, cases: ModuleType
) -> None:
    """After the arrivals (ᾱ = 0) the SITL agents' ‖ξ_TC‖ decays as the exact dynamics predict
    from the flight's own state over the same window: within 2 % (lockstep: 1 %; here the
    report's common grid also interpolates five agents ticking on their own clocks; measured
    ≤ 0.13 % in eight SITL flights).

    Not compared with the asymptotic exact rate: the SITL window starts wherever the fleet's
    state happens to be after the arrivals, and over a 1.5 s window the paper's slowest modes (a
    complex pair at 0.560 1/s and 0.34 rad/s, then a pair at 0.740 1/s) give fitted rates from
    0.89× to 1.37× the asymptotic one (measured; the window's exact answer matched each).
    """
    s = flight.sitl.summary
    fit = s.coordination.decay_unforced
    assert fit is not None, (s.coordination.decay_unforced_note, flight.why())
    assert fit.r_squared >= 0.99
    pred = cases.predicted_fit(flight.sitl.series, flight.sitl.run.scenario, fit)
    assert pred is not None
    assert abs(fit.rate_per_s / pred.rate_per_s - 1.0) <= 0.02, (fit, pred, flight.why())
