"""Comparing runs: a run with itself differs by nothing; without coupling (a = 0) the fleet
arrives far less together."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from tcpf_core.scenario import Scenario, loads_scenario
from tcpf_gcs.cli import main
from tcpf_gcs.lockstep import run_lockstep
from tcpf_gcs.report import analyse, compare


@pytest.fixture(scope="module")
def uncoupled_run(tmp_path_factory: pytest.TempPathFactory, paper: Scenario) -> Path:
    """The paper mission with a = 0. The gain is changed in the scenario *text*: the run
    directory's scenario.toml is a copy of ``Scenario.text``, so a ``dataclasses.replace`` of
    the gains would fly a = 0 but record a = 3.75."""
    assert paper.text.count("a = 3.75") == 1
    sc = loads_scenario(paper.text.replace("a = 3.75", "a = 0.0"), "paper_a0")
    assert sc.mission.gains.a == 0.0
    out = tmp_path_factory.mktemp("report") / "uncoupled"
    run_lockstep(sc, out, margin_s=0.5)  # no unforced tail needed
    return out


def test_a_run_compared_with_itself_differs_by_nothing(paper_run: Path) -> None:
    s = analyse(paper_run).summary
    c = compare(s, s)
    assert c.only_in_a == () and c.only_in_b == ()
    assert len(c.vehicles) == 5
    for v in c.vehicles:
        assert v.arrival_diff_s == 0.0
        assert v.final_gamma_diff_s == 0.0
        assert v.peak_e_pf_diff_m == 0.0
    for f in c.fleet:
        assert f.diff == 0.0 or (math.isnan(f.a) and math.isnan(f.b)), f


def test_coupling_shrinks_the_arrival_spread(
    paper_run: Path, uncoupled_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cmp"
    assert main(["report", str(paper_run), str(uncoupled_run), "--compare", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "arrival_spread_s" in printed and str(out) in printed
    doc = json.loads((out / "comparison.json").read_text())
    spread = doc["fleet"]["arrival_spread_s"]
    assert spread["b"] > 10 * spread["a"] and spread["diff"] == pytest.approx(
        spread["b"] - spread["a"]
    )
    assert doc["fleet"]["peak_max_gamma_diff_s"]["diff"] > 0
    for vid, v in doc["vehicles"].items():
        a = doc["a"]["arrival"]["instants_mission_s"][vid]
        b = doc["b"]["arrival"]["instants_mission_s"][vid]
        assert v["arrival_diff_s"] == pytest.approx(b - a)
    # Without coupling nothing pulls the virtual times together.
    assert doc["b"]["coordination"]["decay"]["exact_rate_per_s"] == pytest.approx(0.0, abs=1e-9)
    unforced = doc["b"]["coordination"]["decay"]["unforced"]
    assert unforced is None or abs(unforced["rate_per_s"]) < 0.01
    assert "a = 0" in doc["b"]["coordination"]["decay"]["lambda_tc_note"]
    assert (out / "comparison.png").stat().st_size > 20_000
    text = (out / "comparison.txt").read_text()
    assert "arrival_spread_s" in text and "vehicle 4: Δ arrival" in text
