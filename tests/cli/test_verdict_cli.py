"""The Assumption 3 verdict where users look (issue 11, item 11): ``scenario check`` prints it,
``simulate`` refuses a schedule that violates its own claim unless ``--force``."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from tcpf_gcs.cli import main


@pytest.fixture
def violating(tmp_path: Path) -> Path:
    """The paper scenario claiming T = 0.06 s: too short a window for δ = 0.03 s."""
    text = Path("scenarios/paper_5quad.toml").read_text(encoding="utf-8")
    text, n = re.subn(r"(?m)^T_s = 0\.09\b", "T_s = 0.06", text)
    assert n == 1
    path = tmp_path / "paper_T006.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_scenario_check_prints_the_verdict(violating: Path, capsys: Any) -> None:
    assert main(["scenario", "check", "scenarios/paper_5quad.toml"]) == 0
    assert "Assumption 3 holds for T = 0.09 s, δ = 0.03 s" in capsys.readouterr().out
    assert main(["scenario", "check", str(violating)]) == 1
    out = capsys.readouterr().out
    assert "OK — fleet 'paper'" in out  # the file itself is valid
    assert "Assumption 3 does NOT hold for T = 0.06 s, δ = 0.03 s" in out


def test_simulate_refuses_a_violating_schedule_unless_forced(
    violating: Path, tmp_path: Path, capsys: Any
) -> None:
    out_dir = tmp_path / "run"
    assert main(["simulate", str(violating), "-o", str(out_dir)]) == 1
    out = capsys.readouterr().out
    assert "does NOT hold" in out and "refused" in out and "--force" in out
    assert not out_dir.exists()  # nothing flown
    rc = main(["simulate", str(violating), "-o", str(out_dir), "--force", "--max-mission-s", "2"])
    out = capsys.readouterr().out
    assert "WARNING: flying a schedule that violates its claim" in out
    assert (out_dir / "run.json").exists()
    assert rc in (0, 1)  # stopped at 2 s of mission time: not every vehicle arrived (1)
