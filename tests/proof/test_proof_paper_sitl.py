"""The paper result in the SITL harness, compared with the lockstep harness (issue 7, item 1).

One SITL flight of ``scenarios/paper_5quad.toml`` — five ``tcpf-sim-vehicle`` and five
``tcpf-agent`` processes, MAVLink over UDP, γ over Zenoh, the ground station's mission sequence —
kept coordinating 3 s after the last arrival (``mission_cases.fly_sitl``), against the lockstep
flight of the same scenario. Both are read through the report and compared with
:func:`tcpf_gcs.report.compare` (differences lockstep − SITL).

Tolerances (measured over eleven SITL flights on the shared project machine, of which the
bench's six are in docs/benchmarks.md § Mission):

* **arrival instants** — the fleet's common shift, mean_i Δ_i, within 0.1 s, and each vehicle's
  deviation from it, |Δ_i − mean Δ|, within 0.01 s. The common shift differs from flight to
  flight: from −48 to +53 ms (lockstep − SITL), and −37 to −82 ms in six later flights on a quiet
  machine (docs/benchmarks.md § Mission, "Scheduling and load"). In SITL every agent sees its
  vehicle a few cm ahead of or behind p_d(γ) on average over the flight (±5 cm, different for
  every vehicle and every flight; lockstep: fixed, +1.5 to +3.7 cm), and ᾱ turns a fleet-mean
  along-track bias into γ̇ − γ̇_d: ≈ 1 s of γ per metre of mean bias by t = 15 s (γ(15 s) − 15 s
  tracked the fleet-mean bias within 6 ms in every flight examined). Twice the largest shift seen
  at first, 0.1 s (0.5 % of the mission), is the bound. The shift is common to the fleet —
  coordination removes the differences — so the deviations are much smaller (measured ≤ 2.2 ms):
  they are bounded by the two flights' arrival spreads, and 0.01 s, a fifth of the 0.05 s
  requirement and a nineteenth of the a = 0 spread, still fails a SITL fleet that does not
  coordinate.
* **final γ** (γ_i at each run's last arrival) — within 0.01 s per vehicle: γ_i(t_last) =
  t_f + (γ_i − γ_last), a difference of final coordination errors (measured ≤ 2.4 ms).
* **peak coordination error** max_t max|γ_i − γ_j| — within 5 ms of 70.6 ms (7 %). It occurs
  at 1.5 s and is set by the initial offsets through ᾱ, which both harnesses fly alike
  (measured differences 0.06–1.6 ms).
* **peak ‖e_PF‖** per vehicle — within 0.1 m: it is the start error (t ≈ 0), where SITL
  vehicles hover within ~0.15 m (vertical) of the start point the lockstep vehicles are reset
  to (measured differences ≤ 0.022 m).

The decay of ‖ξ_TC‖ after the arrivals is checked in SITL too: the agents' real-time
coordination must be the theory's linear system, as in lockstep (``predicted_fit``; 2 %,
measured ≤ 0.13 %).

If an assertion fails, the message carries the agents' loop lateness (``vehicles/*/summary.json``
→ ``loop``): on an overloaded machine, rerun before concluding anything. A virtual machine whose
vCPUs are both kept busy loses them to its host for ~100 ms at a time, stopping every process of
the fleet together; `SCHED_FIFO` does not help there (same section), so the fleet flies
time-shared, as ``tcpf-fleet up`` does by default.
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

ARRIVAL_SHIFT_S = 0.1
ARRIVAL_DEVIATION_S = 0.01
FINAL_GAMMA_S = 0.01
PEAK_COORD_S = 0.005
PEAK_E_PF_M = 0.1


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
        return f"agents' loop lateness p99 (ms): {late}; rerun if the machine was overloaded"


@pytest.fixture(scope="module")
def flight(
    tmp_path_factory: pytest.TempPathFactory, cases: ModuleType, paper
) -> Iterator[SitlFlight]:
    run_dir = tmp_path_factory.mktemp("sitl") / "paper"
    launcher = launch(cases.PAPER, run_dir)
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
