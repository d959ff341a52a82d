"""Monte Carlo campaigns: reproducible draws within their ranges, results independent of the
workers, a small real campaign (a tiny 3-vehicle, 6 s scenario: every run flies in about a
second), workers reaped also when the caller stops a campaign, the summary statistics and
``tcpf-gcs montecarlo``."""

from __future__ import annotations

import csv
import json
import math
import multiprocessing
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tcpf_core.clock import SimClock
from tcpf_core.scenario import Scenario, load_scenario, loads_scenario
from tcpf_gcs.cli import main
from tcpf_gcs.montecarlo import (
    CampaignConfig,
    RunDraw,
    RunResult,
    draw_run,
    histogram,
    run_campaign,
    run_one,
    summarize,
    variant,
    wait_for_quiet,
)

PAPER = "scenarios/paper_5quad.toml"

TINY = """
# Three vehicles 12 m apart fly 20 m straight legs 5 m above their spawn points in 6 s,
# coordinating over a ring in both directions (two 0.03 s slots).
[mission]
fleet = "tiny"
t_f_s = 6.0
[mission.origin]
lat_deg = 47.397742
lon_deg = 8.545594
alt_m = 488.0
[mission.gains]
a = 3.75
b = 4.82
epsilon_m_s = 12.0
[network]
[[network.slots]]
edges = [[1, 2], [2, 3], [3, 1]]
duration_s = 0.03
[[network.slots]]
edges = [[2, 1], [3, 2], [1, 3]]
duration_s = 0.03
[[vehicles]]
id = 1
[[vehicles]]
id = 2
[[vehicles]]
id = 3
""" + "".join(
    f"""[[trajectories]]
vehicle = {v}
control_points_enu_m = [[{x}, 0.0, 5.0], [{x}, 0.0, 5.0], [{x}, 20.0, 5.0], [{x}, 20.0, 5.0]]
"""
    for v, x in ((1, 0.0), (2, 12.0), (3, 24.0))
)

SPREAD_BOUND_S = 0.02
"""Bound on the arrival spread of a run of the tiny scenario with the default ranges: the
largest of its first 6 runs (seed 11) was 3.1 ms (×6 for margin)."""


@pytest.fixture(scope="module")
def paper() -> Scenario:
    return load_scenario(PAPER)


@pytest.fixture(scope="module")
def tiny() -> Scenario:
    return loads_scenario(TINY, "tiny.toml")


@pytest.fixture
def tiny_file(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    return path


# ------------------------------------------------------------------------------------ draws


def test_same_seed_same_draws_and_each_run_drawn_alone(paper: Scenario) -> None:
    cfg = CampaignConfig(seed=7)
    first = [draw_run(cfg, paper, i) for i in range(20)]
    again = [draw_run(cfg, paper, i) for i in reversed(range(20))][::-1]
    assert first == again  # a run's draw does not depend on what was drawn before
    other = [draw_run(replace(cfg, seed=8), paper, i) for i in range(20)]
    assert all(a != b for a, b in zip(first, other, strict=True))
    assert len({d.wind_seed for d in first}) == 20 and len({d.loss_seed for d in first}) == 20
    # a campaign of more runs starts with the same draws
    assert draw_run(replace(cfg, runs=3), paper, 2) == first[2]


_ranges = st.tuples(
    st.floats(0.0, 10.0, allow_nan=False), st.floats(0.0, 10.0, allow_nan=False)
).map(sorted)


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**63),
    index=st.integers(0, 10**6),
    wind=_ranges,
    gust=_ranges,
    duration=_ranges.map(lambda r: (r[0] + 0.1, r[1] + 0.1)),
    turbulence=_ranges,
    loss=st.tuples(st.floats(0.0, 0.99), st.floats(0.0, 0.99)).map(sorted),
    offset=st.tuples(*[st.floats(0.0, 20.0)] * 3),
)
def test_draws_lie_within_the_configured_ranges(
    paper: Scenario, seed, index, wind, gust, duration, turbulence, loss, offset
) -> None:
    cfg = CampaignConfig(
        seed=seed,
        steady_wind_speed_range_m_s=tuple(wind),
        gust_peak_range_m_s=tuple(gust),
        gust_duration_range_s=tuple(duration),
        turbulence_intensity_range_m_s=tuple(turbulence),
        loss_range=tuple(loss),
        initial_offset_max_enu_m=offset,
    )
    d = draw_run(cfg, paper, index)
    tol = 1e-9

    def within(x: float, r: tuple[float, float]) -> bool:
        return r[0] - tol <= x <= r[1] + tol

    assert (d.index, d.seed) == (index, seed)
    assert within(d.steady_wind_speed_m_s, cfg.steady_wind_speed_range_m_s)
    assert within(d.gust_peak_m_s, cfg.gust_peak_range_m_s)
    assert d.steady_wind_enu_m_s[2] == 0.0 and d.gust_peak_enu_m_s[2] == 0.0
    assert within(d.gust_duration_s, cfg.gust_duration_range_s)
    assert 0.0 <= d.gust_start_s <= paper.mission.t_f_s
    assert within(d.turbulence_intensity_m_s, cfg.turbulence_intensity_range_m_s)
    assert within(d.loss, cfg.loss_range) and 0.0 <= d.loss < 1.0
    assert [v for v, _ in d.initial_offsets_enu_m] == list(paper.vehicle_ids)
    for _, off in d.initial_offsets_enu_m:
        assert all(abs(c) <= m + tol for c, m in zip(off, offset, strict=True))
    assert 0 <= d.wind_seed < 2**31 and 0 <= d.loss_seed < 2**31
    variant(paper, d)  # every draw makes a valid scenario (the dataclasses validate)


def test_variant_carries_the_draw_and_keeps_the_rest(paper: Scenario) -> None:
    d = draw_run(CampaignConfig(seed=3), paper, 5)
    v = variant(paper, d)
    assert v.wind.steady_enu_m_s == d.steady_wind_enu_m_s and v.wind.seed == d.wind_seed
    (gust,) = v.wind.gusts
    assert (gust.start_s, gust.duration_s, gust.peak_enu_m_s) == (
        d.gust_start_s,
        d.gust_duration_s,
        d.gust_peak_enu_m_s,
    )
    assert v.wind.turbulence.intensity_m_s == d.turbulence_intensity_m_s
    assert (v.network.emulation.loss, v.network.emulation.seed) == (d.loss, d.loss_seed)
    assert tuple((x.id, x.initial_offset_enu_m) for x in v.vehicles) == d.initial_offsets_enu_m
    assert v.trajectories == paper.trajectories and v.schedule == paper.schedule
    assert v.mission == paper.mission and v.autopilot_params == paper.autopilot_params
    # the variant written out (as in a run directory) reads back as the same scenario
    back = loads_scenario(v.to_toml())
    assert (back.wind, back.network, back.vehicles) == (v.wind, v.network, v.vehicles)
    other = replace(paper, vehicles=paper.vehicles[:4])
    with pytest.raises(ValueError, match="the draw is for vehicles"):
        variant(other, d)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"runs": 0}, "runs: must be an integer >= 1"),
        ({"seed": -1}, "seed: must be an integer >= 0"),
        ({"loss_range": (0.0, 1.0)}, "loss_range: the upper end must be < 1.0"),
        ({"steady_wind_speed_range_m_s": (3.0, 1.0)}, "needs low <= high"),
        ({"turbulence_intensity_range_m_s": (-1.0, 1.0)}, "lower end must be >= 0"),
        ({"gust_duration_range_s": (0.0, 1.0)}, "a gust lasts > 0 s"),
        ({"initial_offset_max_enu_m": (1.0, -1.0, 0.0)}, "three finite values >= 0"),
        ({"workers": 0}, "workers: must be an integer >= 1 or None"),
        ({"physics_hz": 0.0}, "physics_hz: must be > 0"),
    ],
)
def test_bad_config_is_a_clear_error(changes: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        CampaignConfig(**changes)


# ---------------------------------------------------------------------------------- summary


def _result(index: int, spread_s: float | None, error: str | None = None) -> RunResult:
    draw = RunDraw(index, 0, (0, 0, 0), 0, 1, (0, 0, 0), 0, 0, 0, 0, ((1, (0, 0, 0)),))
    arrivals = (20.0, None if spread_s is None else 20.0 + spread_s)
    return RunResult(
        draw=draw,
        vehicle_ids=(1, 2),
        arrival_mission_s=arrivals,
        arrival_spread_s=math.nan if spread_s is None else spread_s,
        wall_s=1.0,
        cpu_s=0.5,
        sim_s=math.nan if error else 25.0,
        error=error,
    )


def test_summary_counts_non_arrivals_as_infinite_spreads() -> None:
    spreads = [0.001 * k for k in range(1, 9)] + [0.08, None]  # 10 runs, one never arrived
    results = [_result(i, s) for i, s in enumerate(spreads)]
    s = summarize(results)
    assert (s.runs, s.all_arrived_runs, s.failed_runs) == (10, 9, 0)
    assert s.spread_median_s == 0.005  # the 5th of 10 (an observed spread, not interpolated)
    assert s.spread_p90_s == 0.08 and s.spread_p99_s == math.inf and s.spread_max_s == math.inf
    assert (s.within_50ms_fraction, s.within_100ms_fraction) == (0.8, 0.9)
    assert s.cpu_s_total == 5.0 and s.sim_s_total == 250.0
    hist = histogram(results, (0.0, 0.005, 0.05))
    assert hist == ((0.0, 0.005, 4), (0.005, 0.05, 4), (0.05, math.inf, 2))
    failed = summarize([_result(0, None, error="TimeoutError: x")])
    assert failed.failed_runs == 1 and failed.spread_median_s == math.inf
    with pytest.raises(ValueError, match="edges must increase"):
        histogram(results, (0.0, 0.0))


def test_a_run_that_raises_is_recorded_not_raised(paper: Scenario) -> None:
    # 150 Hz is no multiple of the agents' 100 Hz: the harness refuses at once.
    r = run_one(CampaignConfig(physics_hz=150.0), paper, 0)
    assert r.error is not None and "physics_hz" in r.error
    assert not r.all_arrived and math.isnan(r.arrival_spread_s)


# --------------------------------------------------------------------------------- campaigns


def test_small_campaign_in_parallel_is_bounded_in_order_and_reaped(tiny: Scenario) -> None:
    cfg = CampaignConfig(runs=4, seed=11, workers=2)
    calls: list[tuple[int, int, int]] = []
    results = run_campaign(cfg, tiny, progress=lambda d, t, r: calls.append((d, t, r.index)))
    assert multiprocessing.active_children() == []  # the workers were joined
    assert [r.index for r in results] == [0, 1, 2, 3]
    assert [d for d, _, _ in calls] == [1, 2, 3, 4] and {t for _, t, _ in calls} == {4}
    assert sorted(i for _, _, i in calls) == [0, 1, 2, 3]
    for r in results:
        assert r.error is None and r.all_arrived, r
        assert 0.0 <= r.arrival_spread_s <= SPREAD_BOUND_S, r
        assert r.draw == draw_run(cfg, tiny, r.index)
        assert r.cpu_s > 0.0 and r.sim_s > tiny.mission.t_f_s
    # The same seed in one worker (this process), fewer runs: the same first runs, exactly.
    serial = run_campaign(replace(cfg, runs=2, workers=1), tiny)
    for a, b in zip(serial, results[:2], strict=True):
        assert (a.draw, a.arrival_mission_s, a.sim_s) == (b.draw, b.arrival_mission_s, b.sim_s)
    summary = summarize(results)
    assert summary.within_50ms_fraction == 1.0
    assert summary.spread_max_s == max(r.arrival_spread_s for r in results)


class _Stop(Exception):
    pass


def test_a_campaign_stopped_by_its_caller_reaps_its_workers(tiny: Scenario) -> None:
    # progress raising (as Ctrl-C does in the command) ends the campaign: the runs not yet
    # started are cancelled, the running ones finish, every worker is joined
    def stop(done: int, total: int, r: RunResult) -> None:
        raise _Stop

    with pytest.raises(_Stop):
        run_campaign(CampaignConfig(runs=8, seed=1, workers=2), tiny, progress=stop)
    assert multiprocessing.active_children() == []


def test_campaign_refuses_a_scenario_without_trajectories(paper: Scenario) -> None:
    with pytest.raises(ValueError, match="needs a trajectory"):
        run_campaign(CampaignConfig(runs=1), replace(paper, trajectories=()))


def test_cli_runs_a_tiny_campaign(
    tiny: Scenario, tiny_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "mc"
    argv = ["montecarlo", str(tiny_file), "--runs", "2", "--seed", "11", "--workers", "1"]
    assert main([*argv, "--out", str(out), "--no-progress"]) == 0
    stdout = capsys.readouterr().out
    assert "arrival spread over 2 runs" in stdout and "within 50 ms" in stdout
    rows = list(csv.DictReader((out / "results.csv").open(encoding="utf-8")))
    assert [int(x["index"]) for x in rows] == [0, 1]
    doc = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert doc["config"]["runs"] == 2 and doc["config"]["seed"] == 11
    assert doc["summary"]["all_arrived_runs"] == 2 and doc["machine"]["cpus"] >= 1
    assert doc["summary"]["spread_max_s"] == max(float(x["arrival_spread_s"]) for x in rows)
    for x in rows:
        assert x["all_arrived"] == "1" and float(x["arrival_spread_s"]) <= SPREAD_BOUND_S
    # the same seed as the library test: the same draws (the CSV has them)
    d = draw_run(CampaignConfig(seed=11), tiny, 1)
    assert float(rows[1]["loss"]) == d.loss and int(rows[1]["wind_seed"]) == d.wind_seed


def test_cli_bad_arguments_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["montecarlo", PAPER, "--runs", "0"]) == 2
    assert "runs: must be an integer >= 1" in capsys.readouterr().err
    assert main(["montecarlo", PAPER, "--loss", "0.2:1.5"]) == 2
    assert "loss_range" in capsys.readouterr().err
    assert main(["montecarlo", str(tmp_path / "none.toml")]) == 2
    assert "none.toml" in capsys.readouterr().err


# ------------------------------------------------------------------------------- benchmarks


def test_wait_for_quiet_returns_once_quiet_or_at_the_deadline() -> None:
    clock, loads = SimClock(), iter([3.0, 2.5, 1.5, 9.0])
    assert wait_for_quiet(2.0, 60.0, poll_s=5.0, clock=clock, load=lambda: next(loads)) == 1.5
    assert clock.t_s == 10.0  # two polls
    clock = SimClock()
    assert wait_for_quiet(2.0, 12.0, poll_s=5.0, clock=clock, load=lambda: 4.0) == 4.0
    assert clock.t_s == 12.0  # bounded: the last wait is cut at the deadline
    assert wait_for_quiet(2.0, 60.0, clock=SimClock(), load=lambda: 0.5) == 0.5
