"""The mission report: the paper's figures and a summary from a run directory.

Modules (one concept each):

* :mod:`~tcpf_gcs.report.rundir`: reading and checking a run directory (:func:`load_run`);
* :mod:`~tcpf_gcs.report.series`: the vehicles' logs on one mission-time grid (:func:`align`);
* :mod:`~tcpf_gcs.report.expected`: what the scenario promises (exact rate, λ_TC,
  Assumption 3, planned separation);
* :mod:`~tcpf_gcs.report.summary`: the summary, pure functions of the logs (:func:`summarize`);
* :mod:`~tcpf_gcs.report.writers`: ``summary.json`` and ``summary.txt``;
* :mod:`~tcpf_gcs.report.figures`: the PNG figures (matplotlib, imported lazily);
* :mod:`~tcpf_gcs.report.compare`: two runs side by side;
* :mod:`~tcpf_gcs.report.build`: the whole report, read to written (:func:`build_report`,
  :func:`build_comparison`).

``tcpf-gcs report`` is the command line (:mod:`tcpf_gcs.cli.report`); ``docs/user-guide.md``
§ Report defines every number and figure.
"""

from tcpf_gcs.report.build import (
    Analysis,
    ComparisonReport,
    Report,
    analyse,
    build_comparison,
    build_report,
    find_d_safe,
)
from tcpf_gcs.report.compare import Comparison, compare
from tcpf_gcs.report.rundir import RunData, RunDirError, load_run
from tcpf_gcs.report.summary import RunSummary, summarize

__all__ = [
    "Analysis",
    "Comparison",
    "ComparisonReport",
    "Report",
    "RunData",
    "RunDirError",
    "RunSummary",
    "analyse",
    "build_comparison",
    "build_report",
    "compare",
    "find_d_safe",
    "load_run",
    "summarize",
]
