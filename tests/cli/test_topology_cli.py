"""``tcpf-gcs topology check`` as a user runs it: a real process, exit status, JSON."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

PAPER = "scenarios/paper_5quad.toml"


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tcpf_gcs.cli", "topology", "check", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_paper_holds_and_reports_everything() -> None:
    r = _run(PAPER, "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["holds"] is True
    assert doc["delta_star"]["exact"] == "3/100"
    assert doc["T_min"]["exact"] == "9/100"
    assert doc["witness"]["root"] in (1, 2, 3, 4, 5) and len(doc["witness"]["tree"]) == 4
    assert doc["theorem"]["gain_condition_holds"] is False
    assert doc["exact_rate"]["rate_per_s"] > 0.1
    assert doc["lemma1"]["lambda_per_s"] < 1e-7
    assert abs(sum(doc["consensus_weights"]["gamma"].values()) - 1) < 1e-9


def test_failing_window_exits_1_with_counterexample() -> None:
    r = _run(PAPER, "--T", "0.06", "--json")
    assert r.returncode == 1
    doc = json.loads(r.stdout)
    assert doc["holds"] is False
    assert doc["counterexample"]["unreachable"]
    assert doc["first_failing_interval"][0]["exact"] == "0"
    text = _run(PAPER, "--T", "0.06")
    assert "FAILS" in text.stdout and "cannot reach" in text.stdout


def test_bad_input_exits_2() -> None:
    r = _run("tests/data/bad_scenarios/self_loop.toml")
    assert r.returncode == 2
    assert "network.graphs.D1: edge [2, 2] is a self-loop" in r.stderr
    r = _run(PAPER, "--delta", "zero")
    assert r.returncode == 2 and "--delta" in r.stderr
    r = _run(PAPER, "--T", "0.01")  # δ = 0.03 > T
    assert r.returncode == 2 and "exceeds" in r.stderr
    assert _run(str(Path("no/such/file.toml"))).returncode == 2
