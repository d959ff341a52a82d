"""Building a report: read a run directory, compute, write the files (the I/O edge).

``build_report(RUN_DIR)`` writes into ``RUN_DIR/report/`` (or ``out_dir``):

* ``summary.json``, ``summary.txt`` (:mod:`tcpf_gcs.report.writers`);
* ``paths_3d.png``, ``topologies.png``, ``gamma_differences.png``, ``gamma_dot.png``,
  ``e_pf.png``, ``xi_tc.png`` (:mod:`tcpf_gcs.report.figures`).

``build_comparison(RUN_A, RUN_B, OUT_DIR)`` writes ``comparison.json``, ``comparison.txt`` and
``comparison.png``.

d_safe is not part of a scenario file. It is taken from ``d_safe_m`` if given, else from the
planner spec ``spec_path`` if given, else from the spec beside the scenario the run recorded
(``<stem>.plan.toml`` next to ``run.json``'s ``scenario``, as ``tcpf-gcs plan`` lays them out)
if that exists and plans the same vehicles with the same t_f; otherwise it is reported unknown.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

from tcpf_core.config import ConfigError
from tcpf_core.trajectories.spec import load_spec
from tcpf_gcs.report.compare import (
    Comparison,
    compare,
    comparison_rows,
    comparison_text,
    comparison_to_json,
)
from tcpf_gcs.report.expected import expectations
from tcpf_gcs.report.rundir import RunData, RunDirError, load_run
from tcpf_gcs.report.series import FleetSeries, NoCommonTimeError, align
from tcpf_gcs.report.summary import RunSummary, summarize
from tcpf_gcs.report.writers import summary_text, summary_to_json, write_json, write_text

__all__ = [
    "Analysis",
    "ComparisonReport",
    "Report",
    "analyse",
    "build_comparison",
    "build_report",
    "find_d_safe",
]


@dataclass(frozen=True, eq=False)
class Analysis:
    """A run read and computed, nothing written."""

    run: RunData
    series: FleetSeries
    summary: RunSummary


@dataclass(frozen=True, eq=False)
class Report:
    """A written report."""

    analysis: Analysis
    out_dir: Path
    summary_json: Path
    summary_txt: Path
    figures: dict[str, Path]
    """Figure name → PNG path (empty with ``figures=False``)."""
    build_s: float
    """Wall time to build it, s."""

    @property
    def summary(self) -> RunSummary:
        """The run's summary."""
        return self.analysis.summary


@dataclass(frozen=True, eq=False)
class ComparisonReport:
    """A written comparison of two runs."""

    comparison: Comparison
    analyses: tuple[Analysis, Analysis]
    out_dir: Path
    comparison_json: Path
    comparison_txt: Path
    figure: Path | None
    build_s: float


def find_d_safe(
    run: RunData, *, d_safe_m: float | None = None, spec_path: str | Path | None = None
) -> tuple[float | None, str, tuple[str, ...]]:
    """d_safe, where it came from, and warnings (see the module docstring for the order).

    Raises
    ------
    RunDirError
        If an explicit ``spec_path`` cannot be read or does not match the run's scenario.
    """
    if d_safe_m is not None:
        if not d_safe_m > 0:
            raise RunDirError("--d-safe", None, f"must be > 0 m, got {d_safe_m}")
        return float(d_safe_m), "the command line", ()
    sc = run.scenario
    explicit = spec_path is not None
    if explicit:
        candidate = Path(spec_path)  # type: ignore[arg-type]
    elif run.scenario_source:
        src = Path(run.scenario_source)
        candidate = src.with_name(src.stem + ".plan.toml")
    else:
        return None, "", ()
    if not explicit and not candidate.is_file():
        return None, "", ()
    try:
        spec = load_spec(candidate)
    except ConfigError as exc:
        if explicit:
            raise RunDirError(exc.source, exc.key, exc.problem) from exc
        return None, "", (f"{candidate}: not a usable planner spec ({exc.problem})",)
    problem = ""
    if set(spec.vehicle_ids) != set(run.vehicle_ids):
        problem = f"plans vehicles {sorted(spec.vehicle_ids)}, the run flew {list(run.vehicle_ids)}"
    elif not math.isclose(spec.t_f_s, sc.mission.t_f_s, rel_tol=1e-12):
        problem = f"has t_f = {spec.t_f_s:g} s, the scenario {sc.mission.t_f_s:g} s"
    if problem:
        if explicit:
            raise RunDirError(str(candidate), None, problem)
        return None, "", (f"{candidate}: ignored for d_safe: {problem}",)
    return spec.d_safe_m, f"planner spec {candidate}", ()


def analyse(
    run_dir: str | Path, *, d_safe_m: float | None = None, spec_path: str | Path | None = None
) -> Analysis:
    """Read a run directory and compute its summary (no files written).

    Raises
    ------
    RunDirError
        For anything wrong with the run directory (names the file and the problem).
    """
    run = load_run(run_dir)
    try:
        series = align(run.logs)
    except NoCommonTimeError as exc:
        path = run.path / "vehicles" / str(exc.vehicle_id) / "flight.csv"
        raise RunDirError(str(path), None, str(exc)) from exc
    d_safe, source, notes = find_d_safe(run, d_safe_m=d_safe_m, spec_path=spec_path)
    summary = summarize(run, series, expectations(run.scenario, d_safe, source))
    if notes:
        summary = dataclasses.replace(summary, warnings=summary.warnings + notes)
    return Analysis(run, series, summary)


def build_report(
    run_dir: str | Path,
    out_dir: str | Path | None = None,
    *,
    figures: bool = True,
    d_safe_m: float | None = None,
    spec_path: str | Path | None = None,
) -> Report:
    """Analyse a run and write its report (default ``RUN_DIR/report``)."""
    t0 = time.perf_counter()
    a = analyse(run_dir, d_safe_m=d_safe_m, spec_path=spec_path)
    out = Path(out_dir) if out_dir is not None else Path(run_dir) / "report"
    out.mkdir(parents=True, exist_ok=True)
    j = write_json(summary_to_json(a.summary), out / "summary.json")
    t = write_text(summary_text(a.summary), out / "summary.txt")
    figs: dict[str, Path] = {}
    if figures:
        from tcpf_gcs.report.figures import write_figures

        figs = write_figures(a.run, a.series, a.summary, out)
    return Report(a, out, j, t, figs, time.perf_counter() - t0)


def _label(run: RunData, other: RunData) -> str:
    name = run.path.resolve().name
    if name == other.path.resolve().name:
        name = str(run.path)
    return f"{run.kind}: {name}"


def build_comparison(
    run_a: str | Path,
    run_b: str | Path,
    out_dir: str | Path,
    *,
    labels: tuple[str, str] | None = None,
    figures: bool = True,
    d_safe_m: float | None = None,
) -> ComparisonReport:
    """Analyse two runs and write ``comparison.json``, ``comparison.txt``, ``comparison.png``."""
    t0 = time.perf_counter()
    a = analyse(run_a, d_safe_m=d_safe_m)
    b = analyse(run_b, d_safe_m=d_safe_m)
    if labels is None:
        labels = (_label(a.run, b.run), _label(b.run, a.run))
    c = compare(a.summary, b.summary, labels)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    j = write_json(comparison_to_json(c), out / "comparison.json")
    t = write_text(comparison_text(c), out / "comparison.txt")
    fig = None
    if figures:
        from tcpf_gcs.report.figures import plot_comparison

        fig = plot_comparison(
            (a.series, b.series),
            (a.summary, b.summary),
            labels,
            comparison_rows(c),
            out / "comparison.png",
        )
    return ComparisonReport(c, (a, b), out, j, t, fig, time.perf_counter() - t0)
