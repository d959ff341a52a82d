"""``tcpf-gcs mission run``: the Assumption-3 refusal, and a forced on-time flight in SITL."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

from tcpf_core.ports import find_free_plan
from tcpf_gcs.cli import main
from tcpf_gcs.fleet.launcher import FleetLauncher

pytestmark = pytest.mark.wallclock


@pytest.fixture
def violating_scenario(tmp_path: Path) -> Path:
    """The paper scenario claiming T = 0.06 s: too short a window for δ = 0.03 s."""
    text = Path("scenarios/paper_5quad.toml").read_text(encoding="utf-8")
    text, n = re.subn(r"(?m)^T_s = 0\.09\b", "T_s = 0.06", text)
    assert n == 1
    path = tmp_path / "paper_T006.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_a_violating_schedule_is_refused_before_flight(
    violating_scenario: Path, capsys: Any
) -> None:
    nobody = find_free_plan(1, start=9000, step=300)  # no router there: nothing is contacted
    rc = main(["mission", "run", str(violating_scenario), "--port-offset", str(nobody.offset)])
    out = capsys.readouterr()
    assert rc == 1
    assert "Assumption 3 does NOT hold for T = 0.06 s, δ = 0.03 s" in out.out
    assert "cannot reach vehicle(s)" in out.out and "refused" in out.out
    assert "cannot reach fleet" not in out.err
    rc = main(["mission", "run", str(violating_scenario), "--json", "--port-offset", "0"])
    doc = json.loads(capsys.readouterr().out)
    assert rc == 1 and doc["refused"] is True and "does NOT hold" in doc["assumption3"]
    assert main(["mission", "run", "no/such/file.toml"]) == 2


@pytest.mark.slow
def test_forced_on_time_mission_flies_and_warns(
    module_fleet: FleetLauncher, violating_scenario: Path, capsys: Any
) -> None:
    argv = ["mission", "run", str(violating_scenario), "--force", "--on-time", "--json"]
    argv += ["--port-offset", str(module_fleet.plan.offset), "--start-lead-s", "1.5"]
    rc = main(argv)
    out = capsys.readouterr()
    assert rc == 0, out.err
    doc = json.loads(out.out)
    assert sorted(doc["arrival_s"]) == ["1", "2", "3", "4", "5"]
    assert doc["arrival_spread_s"] < 0.05
    # The paper's own pace arrives ~0.4 s late (test_pacing); on time: within 0.1 s of t_f.
    assert abs(doc["mean_arrival_minus_t_f_s"]) < 0.1, doc
    assert doc["pace_changes"] and doc["pace_changes"][0][0] >= 0.0
    assert "mission: on time: γ̇_d =" in out.err
    # The forced violation is announced before the flight and again during it.
    assert out.err.count("WARNING: flying a schedule that violates its claim") >= 2, out.err
    for step in ("arm", "takeoff", "prepare", "start", "fly", "land"):
        assert f"mission: {step}\n" in out.err
