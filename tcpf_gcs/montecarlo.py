"""Monte Carlo campaigns in the lockstep harness: the distribution of the arrival spread.

A campaign flies one scenario many times in :func:`~tcpf_gcs.lockstep.run_lockstep`, each run
a *variant* of it drawn at random within the ranges of a :class:`CampaignConfig`:

* a steady horizontal wind (speed and direction), one discrete (1 − cos) gust (peak, direction,
  start, duration) and Dryden turbulence (intensity), with a drawn turbulence seed;
* every vehicle's initial path-following error (``initial_offset_enu_m``), each ENU component
  uniform in ``[−max, max]``;
* random loss on every link (``[network.emulation] loss``), with a drawn loss seed.

Everything else — trajectories, schedule, gains, pace, the emulation's delay and jitter, the
per-link overrides of ``[[network.links]]`` — is the scenario's. Run ``i``'s variant is a
function of ``(seed, i)`` alone (:func:`draw_run`: a numpy Generator seeded with
``SeedSequence([seed, i])``), and the lockstep harness is deterministic, so a campaign is
reproducible, any run can be flown again alone (:func:`run_one`, with a run directory for its
report), and the results do not depend on how the runs were scheduled over the workers.

:func:`run_campaign` runs the variants in parallel over processes
(:class:`concurrent.futures.ProcessPoolExecutor`, ``spawn`` start method, so no thread of the
caller is forked) and returns one :class:`RunResult` per run, in run order; a run that raises
is recorded with its error rather than ending the campaign. :func:`summarize` gives the spread
distribution (median, p90, p99, max, fractions within 50 ms and 100 ms); :func:`write_campaign`
writes ``results.csv`` and ``summary.json``. ``tcpf-gcs montecarlo`` is the command line.

>>> from tcpf_gcs.montecarlo import CampaignConfig, run_campaign, summarize   # doctest: +SKIP
>>> results = run_campaign(CampaignConfig(runs=200, seed=1), scenario)       # doctest: +SKIP
>>> summarize(results).spread_p90_s                                          # doctest: +SKIP
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import multiprocessing
import os
import platform
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from tcpf_core.clock import Clock, SystemClock
from tcpf_core.scenario import Scenario
from tcpf_core.vehicle_model import Gust, WindParams
from tcpf_gcs.lockstep import run_lockstep

__all__ = [
    "CampaignConfig",
    "CampaignSummary",
    "Progress",
    "RunDraw",
    "RunResult",
    "draw_run",
    "histogram",
    "machine_info",
    "run_campaign",
    "run_one",
    "summarize",
    "variant",
    "wait_for_quiet",
    "write_campaign",
]

Range = tuple[float, float]
Vec3 = tuple[float, float, float]

Progress = Callable[[int, int, "RunResult"], None]
"""``progress(done, total, result)``: called in the caller's process as each run finishes."""

_SEED_MAX = 2**31 - 1


def _check_range(name: str, r: Range, *, upper: float = math.inf, open_upper: bool = False) -> None:
    lo, hi = r
    if not (math.isfinite(lo) and lo >= 0.0):
        raise ValueError(f"CampaignConfig.{name}: the lower end must be >= 0 (got {lo})")
    if not hi >= lo:
        raise ValueError(f"CampaignConfig.{name}: needs low <= high (got ({lo}, {hi}))")
    if (hi >= upper) if open_upper else (hi > upper):
        bound = f"< {upper}" if open_upper else f"<= {upper}"
        raise ValueError(f"CampaignConfig.{name}: the upper end must be {bound} (got {hi})")


@dataclass(frozen=True)
class CampaignConfig:
    """What a Monte Carlo campaign draws, how many runs, and how it runs them.

    Every range is ``(low, high)``, drawn uniformly; ``(x, x)`` fixes the value. The drawn
    wind, initial errors and loss *replace* the scenario's own.
    """

    runs: int = 200
    """Number of runs (≥ 1)."""
    seed: int = 0
    """Campaign seed (≥ 0): run i's variant is drawn from ``SeedSequence([seed, i])``."""
    steady_wind_speed_range_m_s: Range = (0.0, 5.0)
    """Speed of the steady horizontal wind, m/s (direction uniform over 360°)."""
    gust_peak_range_m_s: Range = (0.0, 3.0)
    """Peak speed of the one horizontal (1 − cos) gust of every run, m/s (direction uniform)."""
    gust_duration_range_s: Range = (1.0, 4.0)
    """Length of the gust, s (> 0); its start is uniform over [0, t_f]."""
    turbulence_intensity_range_m_s: Range = (0.0, 1.0)
    """RMS Dryden turbulence velocity σ, m/s (length scale: the scenario's)."""
    initial_offset_max_enu_m: Vec3 = (2.0, 4.0, 1.0)
    """Largest initial path-following error per ENU axis, m: each vehicle's offset from
    p_d(0) has each component uniform in [−max, max]."""
    loss_range: Range = (0.0, 0.5)
    """Probability that a γ sample is lost on a link, in [0, 1) (the scenario's delay, jitter
    and per-link overrides stay)."""
    workers: int | None = None
    """Worker processes (≥ 1; ``None``: ``os.cpu_count()``); 1 runs in the caller's process."""
    physics_hz: float = 400.0
    """Physics rate of the lockstep harness, Hz (a multiple of the agents' rate)."""
    max_mission_s: float | None = None
    """Stop a run at this mission time even if some vehicle has not arrived (default 1.5·t_f)."""

    def __post_init__(self) -> None:
        if isinstance(self.runs, bool) or not isinstance(self.runs, int) or self.runs < 1:
            raise ValueError(f"CampaignConfig.runs: must be an integer >= 1 (got {self.runs!r})")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"CampaignConfig.seed: must be an integer >= 0 (got {self.seed!r})")
        _check_range("steady_wind_speed_range_m_s", self.steady_wind_speed_range_m_s)
        _check_range("gust_peak_range_m_s", self.gust_peak_range_m_s)
        _check_range("gust_duration_range_s", self.gust_duration_range_s)
        if not self.gust_duration_range_s[0] > 0.0:
            raise ValueError(
                "CampaignConfig.gust_duration_range_s: a gust lasts > 0 s "
                f"(got {self.gust_duration_range_s})"
            )
        _check_range("turbulence_intensity_range_m_s", self.turbulence_intensity_range_m_s)
        _check_range("loss_range", self.loss_range, upper=1.0, open_upper=True)
        if len(self.initial_offset_max_enu_m) != 3 or not all(
            math.isfinite(m) and m >= 0.0 for m in self.initial_offset_max_enu_m
        ):
            raise ValueError(
                "CampaignConfig.initial_offset_max_enu_m: needs three finite values >= 0 m "
                f"(got {self.initial_offset_max_enu_m})"
            )
        if self.workers is not None and (
            isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1
        ):
            raise ValueError(
                f"CampaignConfig.workers: must be an integer >= 1 or None (got {self.workers!r})"
            )
        if not self.physics_hz > 0.0:
            raise ValueError(f"CampaignConfig.physics_hz: must be > 0 Hz (got {self.physics_hz})")
        if self.max_mission_s is not None and not self.max_mission_s > 0.0:
            raise ValueError(
                f"CampaignConfig.max_mission_s: must be > 0 s (got {self.max_mission_s})"
            )

    @property
    def resolved_workers(self) -> int:
        """``workers``, or the number of CPUs when it is ``None``."""
        return self.workers if self.workers is not None else (os.cpu_count() or 1)


@dataclass(frozen=True)
class RunDraw:
    """The random part of one run: what :func:`variant` puts into the scenario."""

    index: int
    """Run number within the campaign (0-based)."""
    seed: int
    """The campaign seed; (seed, index) determines every field below."""
    steady_wind_enu_m_s: Vec3
    """Steady wind velocity, ENU, m/s (horizontal)."""
    gust_start_s: float
    """Start of the gust, s (the simulator's clock, as ``[[wind.gusts]] start_s``)."""
    gust_duration_s: float
    """Length of the gust, s."""
    gust_peak_enu_m_s: Vec3
    """Peak gust velocity, ENU, m/s (horizontal)."""
    turbulence_intensity_m_s: float
    """RMS turbulence velocity σ, m/s."""
    wind_seed: int
    """Seed of the turbulence noise (``[wind] seed``)."""
    loss: float
    """Loss probability on every link."""
    loss_seed: int
    """Seed of the loss draws (``[network.emulation] seed``)."""
    initial_offsets_enu_m: tuple[tuple[int, Vec3], ...]
    """(vehicle id, initial path-following error ENU in m), in scenario order."""

    @property
    def steady_wind_speed_m_s(self) -> float:
        """‖steady wind‖, m/s."""
        return math.hypot(*self.steady_wind_enu_m_s)

    @property
    def gust_peak_m_s(self) -> float:
        """‖gust peak‖, m/s."""
        return math.hypot(*self.gust_peak_enu_m_s)

    @property
    def max_initial_offset_m(self) -> float:
        """Largest ‖initial offset‖ over the vehicles, m."""
        return max((math.hypot(*o) for _, o in self.initial_offsets_enu_m), default=0.0)


@dataclass(frozen=True)
class RunResult:
    """The outcome of one run of a campaign."""

    draw: RunDraw
    """What was drawn for this run (its index and seed included)."""
    vehicle_ids: tuple[int, ...]
    """Vehicle ids, in scenario order (the order of ``arrival_mission_s``)."""
    arrival_mission_s: tuple[float | None, ...]
    """When each vehicle's γ reached t_f, mission time, s (``None``: it did not)."""
    arrival_spread_s: float
    """max − min of the arrival instants, s (NaN unless every vehicle arrived)."""
    wall_s: float
    """Wall time of the run, s."""
    cpu_s: float
    """CPU time of the run (the process that flew it), s."""
    sim_s: float
    """Simulated time, s (NaN if the run failed)."""
    error: str | None = None
    """Why the run failed (an exception of the harness), or ``None``."""

    @property
    def index(self) -> int:
        """Run number within the campaign."""
        return self.draw.index

    @property
    def all_arrived(self) -> bool:
        """Whether every vehicle arrived."""
        return self.error is None and all(t is not None for t in self.arrival_mission_s)


@dataclass(frozen=True)
class CampaignSummary:
    """The distribution of the arrival spread over a campaign's runs.

    A run in which some vehicle did not arrive (or that failed) counts as an infinite spread:
    it is in every quantile's denominator and never "within" a bound. Quantiles are empirical
    (the smallest spread s with at least q of the runs ≤ s; numpy's ``inverted_cdf``), so they
    are spreads that some run really had.
    """

    runs: int
    """Runs in the campaign."""
    all_arrived_runs: int
    """Runs in which every vehicle arrived."""
    failed_runs: int
    """Runs that raised (their error is in the results)."""
    spread_median_s: float
    """Median arrival spread, s."""
    spread_p90_s: float
    """90th percentile of the arrival spread, s."""
    spread_p99_s: float
    """99th percentile of the arrival spread, s."""
    spread_max_s: float
    """Largest arrival spread, s (inf if some run did not arrive)."""
    within_50ms_fraction: float
    """Fraction of runs with every vehicle arrived within 0.05 s of each other."""
    within_100ms_fraction: float
    """Fraction of runs with every vehicle arrived within 0.1 s of each other."""
    wall_s_total: float
    """Sum of the runs' wall times, s (not the campaign's duration: runs overlap)."""
    cpu_s_total: float
    """Sum of the runs' CPU times, s."""
    sim_s_total: float
    """Sum of the simulated times, s."""


def draw_run(config: CampaignConfig, scenario: Scenario, index: int) -> RunDraw:
    """Draw run ``index``'s variant: a pure function of ``(config, scenario's vehicles, index)``.

    Parameters
    ----------
    config
        The ranges and the campaign seed.
    scenario
        The base scenario (its vehicle ids and t_f are used).
    index
        Run number, ≥ 0.

    Returns
    -------
    RunDraw
        The same for the same ``(config.seed, index)``, whatever else was drawn before.
    """
    if index < 0:
        raise ValueError(f"run index must be >= 0 (got {index})")
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, index]))

    def uniform(r: Range) -> float:
        return float(rng.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])

    def horizontal(speed_m_s: float) -> Vec3:
        heading = float(rng.uniform(0.0, 2.0 * math.pi))
        return (speed_m_s * math.cos(heading), speed_m_s * math.sin(heading), 0.0)

    steady = horizontal(uniform(config.steady_wind_speed_range_m_s))
    turbulence = uniform(config.turbulence_intensity_range_m_s)
    gust = horizontal(uniform(config.gust_peak_range_m_s))
    gust_start = float(rng.uniform(0.0, scenario.mission.t_f_s))
    gust_duration = uniform(config.gust_duration_range_s)
    loss = uniform(config.loss_range)
    mx = config.initial_offset_max_enu_m
    offsets = []
    for vid in scenario.vehicle_ids:
        u = rng.uniform(-1.0, 1.0, size=3)
        offsets.append((vid, (float(u[0] * mx[0]), float(u[1] * mx[1]), float(u[2] * mx[2]))))
    wind_seed, loss_seed = (int(s) for s in rng.integers(0, _SEED_MAX, size=2))
    return RunDraw(
        index=index,
        seed=config.seed,
        steady_wind_enu_m_s=steady,
        gust_start_s=gust_start,
        gust_duration_s=gust_duration,
        gust_peak_enu_m_s=gust,
        turbulence_intensity_m_s=turbulence,
        wind_seed=wind_seed,
        loss=loss,
        loss_seed=loss_seed,
        initial_offsets_enu_m=tuple(offsets),
    )


def variant(scenario: Scenario, draw: RunDraw) -> Scenario:
    """``scenario`` with the drawn wind, initial errors and loss (a new frozen Scenario).

    Raises
    ------
    ValueError
        If the draw is for other vehicles than the scenario's.
    """
    offsets = dict(draw.initial_offsets_enu_m)
    if tuple(offsets) != scenario.vehicle_ids:
        raise ValueError(
            f"the draw is for vehicles {tuple(offsets)}, the scenario has {scenario.vehicle_ids}"
        )
    wind = WindParams(
        steady_enu_m_s=draw.steady_wind_enu_m_s,
        gusts=(Gust(draw.gust_start_s, draw.gust_duration_s, draw.gust_peak_enu_m_s),),
        turbulence=replace(scenario.wind.turbulence, intensity_m_s=draw.turbulence_intensity_m_s),
        seed=draw.wind_seed,
    )
    emulation = replace(scenario.network.emulation, loss=draw.loss, seed=draw.loss_seed)
    return replace(
        scenario,
        wind=wind,
        network=replace(scenario.network, emulation=emulation),
        vehicles=tuple(replace(v, initial_offset_enu_m=offsets[v.id]) for v in scenario.vehicles),
        source=f"{scenario.source} (Monte Carlo seed {draw.seed}, run {draw.index})",
        text="",  # to_toml() regenerates the file of the variant
    )


def run_one(
    config: CampaignConfig, scenario: Scenario, index: int, run_dir: Path | None = None
) -> RunResult:
    """Draw run ``index``, fly it in the lockstep harness and return its result.

    Parameters
    ----------
    run_dir
        Write the run directory there (``None``: no files), e.g. to report on one run of a
        campaign again.

    An exception of the harness (a vehicle that never reached its start point, ...) is
    recorded in :attr:`RunResult.error`, not raised.
    """
    draw = draw_run(config, scenario, index)
    sc = variant(scenario, draw)
    ids = scenario.vehicle_ids
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    try:
        r = run_lockstep(
            sc, run_dir, physics_hz=config.physics_hz, max_mission_s=config.max_mission_s
        )
    except Exception as exc:  # recorded with the run: one bad draw does not end a campaign
        return RunResult(
            draw=draw,
            vehicle_ids=ids,
            arrival_mission_s=(None,) * len(ids),
            arrival_spread_s=math.nan,
            wall_s=time.perf_counter() - t_wall,
            cpu_s=time.process_time() - t_cpu,
            sim_s=math.nan,
            error=f"{type(exc).__name__}: {exc}",
        )
    return RunResult(
        draw=draw,
        vehicle_ids=ids,
        arrival_mission_s=tuple(r.arrival_mission_s[v] for v in ids),
        arrival_spread_s=r.arrival_spread_s,
        wall_s=time.perf_counter() - t_wall,
        cpu_s=time.process_time() - t_cpu,
        sim_s=r.sim_s,
    )


def run_campaign(
    config: CampaignConfig, scenario: Scenario, *, progress: Progress | None = None
) -> tuple[RunResult, ...]:
    """Fly ``config.runs`` variants of ``scenario``, in parallel, and return them in run order.

    Parameters
    ----------
    config
        Runs, seed, ranges and workers (``min(workers, runs)`` processes are started; with one
        worker the runs are flown in this process).
    scenario
        The base scenario; every vehicle needs a trajectory.
    progress
        ``progress(done, total, result)``, called in this process as each run finishes (in
        completion order; the returned tuple is in run order).

    Returns
    -------
    tuple of RunResult
        ``results[i].index == i``; identical for any number of workers.

    Raises
    ------
    ValueError
        If the scenario cannot be flown (no trajectories).

    The worker processes are always shut down and joined before this returns or raises (on an
    exception or Ctrl-C the runs not yet started are cancelled).
    """
    if not scenario.has_trajectories:
        raise ValueError(f"{scenario.source}: every vehicle needs a trajectory to fly")
    total = config.runs
    results: list[RunResult | None] = [None] * total
    done = 0

    def finished(r: RunResult) -> None:
        nonlocal done
        results[r.index] = r
        done += 1
        if progress is not None:
            progress(done, total, r)

    workers = min(config.resolved_workers, total)
    if workers == 1:
        for i in range(total):
            finished(run_one(config, scenario, i))
    else:
        pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
        try:
            futures = [pool.submit(run_one, config, scenario, i) for i in range(total)]
            for f in as_completed(futures):
                finished(f.result())
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
    assert all(r is not None for r in results)
    return tuple(results)  # type: ignore[arg-type]


def _spreads(results: Sequence[RunResult]) -> np.ndarray:
    """Arrival spreads, +inf for runs in which some vehicle did not arrive."""
    return np.array([r.arrival_spread_s if r.all_arrived else math.inf for r in results])


def summarize(results: Sequence[RunResult]) -> CampaignSummary:
    """The spread distribution of a campaign (see :class:`CampaignSummary`)."""
    if not results:
        raise ValueError("no runs to summarize")
    s = _spreads(results)

    def q(p: float) -> float:
        return float(np.quantile(s, p, method="inverted_cdf"))

    return CampaignSummary(
        runs=len(results),
        all_arrived_runs=sum(r.all_arrived for r in results),
        failed_runs=sum(r.error is not None for r in results),
        spread_median_s=q(0.5),
        spread_p90_s=q(0.9),
        spread_p99_s=q(0.99),
        spread_max_s=float(s.max()),
        within_50ms_fraction=float(np.mean(s <= 0.05)),
        within_100ms_fraction=float(np.mean(s <= 0.1)),
        wall_s_total=float(sum(r.wall_s for r in results)),
        cpu_s_total=float(sum(r.cpu_s for r in results)),
        sim_s_total=float(np.nansum([r.sim_s for r in results])),
    )


def histogram(
    results: Sequence[RunResult], edges_s: Sequence[float]
) -> tuple[tuple[float, float, int], ...]:
    """Counts of arrival spreads per bin ``[edges[k], edges[k+1])``, plus a last bin from the
    last edge to +inf that also holds the runs in which some vehicle did not arrive."""
    edges = [float(e) for e in edges_s]
    if len(edges) < 2 or any(b <= a for a, b in itertools.pairwise(edges)):
        raise ValueError(f"histogram edges must increase (got {edges})")
    s = _spreads(results)
    bounds = [*edges, math.inf]
    return tuple(
        (lo, hi, int(np.count_nonzero((s >= lo) & (s < hi if math.isfinite(hi) else True))))
        for lo, hi in itertools.pairwise(bounds)
    )


def machine_info() -> dict[str, Any]:
    """CPUs, CPU model, Python, load average and date: what a benchmark records with its result."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpus": os.cpu_count(),
        "cpu_model": model or platform.processor(),
        "python": platform.python_version(),
        "load_average": list(os.getloadavg()),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def wait_for_quiet(
    max_load: float = 2.0,
    timeout_s: float = 600.0,
    *,
    poll_s: float = 5.0,
    clock: Clock | None = None,
    load: Callable[[], float] | None = None,
) -> float:
    """Wait, at most ``timeout_s``, until the 1-minute load average is below ``max_load``.

    For benchmarks on a shared machine: call it before a measurement and record what it
    returns. ``clock`` (default the system clock) and ``load`` (default ``os.getloadavg()[0]``)
    are injectable.

    Returns
    -------
    float
        The 1-minute load average when the wait ended (quiet, or the timeout).
    """
    clk = clock if clock is not None else SystemClock()
    now_load = load if load is not None else (lambda: os.getloadavg()[0])
    deadline = clk.monotonic() + timeout_s
    value = now_load()
    while value >= max_load and clk.monotonic() < deadline:
        clk.sleep_until(min(clk.monotonic() + poll_s, deadline))
        value = now_load()
    return value


def _row(r: RunResult) -> dict[str, Any]:
    d = r.draw
    row: dict[str, Any] = {
        "index": d.index,
        "seed": d.seed,
        "steady_wind_e_m_s": d.steady_wind_enu_m_s[0],
        "steady_wind_n_m_s": d.steady_wind_enu_m_s[1],
        "steady_wind_speed_m_s": d.steady_wind_speed_m_s,
        "gust_start_s": d.gust_start_s,
        "gust_duration_s": d.gust_duration_s,
        "gust_peak_e_m_s": d.gust_peak_enu_m_s[0],
        "gust_peak_n_m_s": d.gust_peak_enu_m_s[1],
        "turbulence_intensity_m_s": d.turbulence_intensity_m_s,
        "wind_seed": d.wind_seed,
        "loss": d.loss,
        "loss_seed": d.loss_seed,
    }
    for vid, off in d.initial_offsets_enu_m:
        for axis, value in zip("enu", off, strict=True):
            row[f"offset_{vid}_{axis}_m"] = value
    for vid, t in zip(r.vehicle_ids, r.arrival_mission_s, strict=True):
        row[f"arrival_{vid}_s"] = "" if t is None else t
    row.update(
        arrival_spread_s=r.arrival_spread_s,
        all_arrived=int(r.all_arrived),
        wall_s=r.wall_s,
        cpu_s=r.cpu_s,
        sim_s=r.sim_s,
        error=r.error or "",
    )
    return row


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def write_campaign(
    out_dir: Path | str,
    config: CampaignConfig,
    scenario: Scenario,
    results: Sequence[RunResult],
    extra: dict[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Write ``results.csv`` (one row per run, in run order) and ``summary.json``.

    ``summary.json`` holds the scenario's source, the config, the summary (infinite and NaN
    values as ``null``) and ``extra`` (e.g. the machine and the campaign's wall time).
    Returns the two paths.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = out / "results.csv", out / "summary.json"
    rows = [_row(r) for r in results]
    with csv_path.open("w", newline="", encoding="utf-8") as f:
        if rows:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    stats = asdict(summarize(results))
    summary = {k: (_finite(v) if isinstance(v, float) else v) for k, v in stats.items()}
    doc = {
        "scenario": scenario.source,
        "vehicles": list(scenario.vehicle_ids),
        "config": asdict(config),
        "summary": summary,
        "errors": {str(r.index): r.error for r in results if r.error is not None},
        **(extra or {}),
    }
    json_path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return csv_path, json_path
