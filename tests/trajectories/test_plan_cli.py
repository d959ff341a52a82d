"""``tcpf-gcs plan``: the round trip on a temporary copy of a scenario, exit statuses, errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tcpf_core.scenario import load_scenario
from tcpf_core.trajectories.scenario_block import (
    BEGIN_MARKER,
    END_MARKER,
    BlockError,
    replace_block,
)
from tcpf_gcs.cli import main

SPEC = Path("scenarios/paper_5quad.plan.toml")
SCENARIO = Path("scenarios/paper_5quad.toml")


@pytest.fixture
def base_text() -> str:
    """The paper scenario without its generated block (what the lead owns)."""
    text = SCENARIO.read_text(encoding="utf-8")
    return text.split(BEGIN_MARKER)[0].rstrip("\n") + "\n"


@pytest.fixture
def scenario(tmp_path: Path, base_text: str) -> Path:
    path = tmp_path / "paper.toml"
    path.write_bytes(base_text.encode("utf-8"))
    return path


def spec_variant(tmp_path: Path, old: str, new: str, name: str = "variant.plan.toml") -> Path:
    text = SPEC.read_text(encoding="utf-8")
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1), encoding="utf-8")
    return path


def block_of(text: str) -> str:
    start = text.index(BEGIN_MARKER)
    end = text.index(END_MARKER) + len(END_MARKER) + 1
    return text[start:end]


def test_round_trip_inserts_then_replaces_and_keeps_the_rest(
    tmp_path: Path, scenario: Path, base_text: str, capsys: pytest.CaptureFixture[str]
) -> None:
    # 1. no block yet: appended at the end, everything before it byte for byte
    assert main(["plan", str(SPEC), "-o", str(scenario)]) == 0
    out = capsys.readouterr().out
    text = scenario.read_bytes().decode("utf-8")
    assert text.startswith(base_text)
    assert text.count(BEGIN_MARKER) == 1 and text.endswith(END_MARKER + "\n")
    sc = load_scenario(scenario)
    assert sc.has_trajectories and sc.mission.t_f_s == 19.86
    assert "planned 5 trajectories" in out and "min separation m" in out
    for vid in sc.vehicle_ids:
        assert sc.trajectory(vid).kind == "bezier"
        assert len(sc.trajectory(vid).control_points_enu_m) == 11

    # 2. text after the block, then re-plan with another degree: replaced in place
    scenario.write_bytes((text + "# a note the lead added after the block\n").encode("utf-8"))
    degree8 = spec_variant(tmp_path, "degree = 10", "degree = 8")
    assert main(["plan", str(degree8), "-o", str(scenario)]) == 0
    text2 = scenario.read_bytes().decode("utf-8")
    before, after = text2.split(BEGIN_MARKER)
    assert before == text.split(BEGIN_MARKER)[0]
    assert after.split(END_MARKER + "\n")[1] == "# a note the lead added after the block\n"
    sc2 = load_scenario(scenario)
    assert all(len(t.control_points_enu_m) == 9 for t in sc2.trajectories)
    assert "variant.plan.toml" in block_of(text2)

    # 3. same spec again: the same bytes (deterministic, idempotent)
    assert main(["plan", str(degree8), "-o", str(scenario)]) == 0
    assert scenario.read_bytes().decode("utf-8") == text2


def test_written_control_points_are_the_certified_ones(scenario: Path) -> None:
    from tcpf_core.trajectories import Trajectory, certify_plan, load_spec, plan

    spec = load_spec(SPEC)
    expected = plan(spec)
    assert main(["plan", str(SPEC), "-o", str(scenario)]) == 0
    sc = load_scenario(scenario)
    curves = {}
    for pv in expected.vehicles:
        tr = Trajectory.from_config(sc.trajectory(pv.vehicle_id), sc.mission.t_f_s)
        np.testing.assert_array_equal(tr.control_points_enu_m, pv.curve.control_points)
        curves[pv.vehicle_id] = tr.curve
    assert certify_plan(spec, curves).ok


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("t_f_s = 19.86", "t_f_s = 20.0", "t_f_s: is 20 s but"),
        ("\n[[vehicles]]\nid = 5", "\n[[vehicles]]\nid = 6", "vehicles: scenario vehicles without"),
        ("d_safe_m = 10.0", "d_safe_m = 10.0\nspeed = 3", "speed: unknown key"),
        ("degree = 10", "degree = 1", "degree: must be in 3..30"),
    ],
)
def test_bad_input_exits_2_and_leaves_the_scenario(
    tmp_path: Path,
    scenario: Path,
    capsys: pytest.CaptureFixture[str],
    old: str,
    new: str,
    message: str,
) -> None:
    before = scenario.read_bytes()
    spec = spec_variant(tmp_path, old, new)
    assert main(["plan", str(spec), "-o", str(scenario)]) == 2
    err = capsys.readouterr().err
    assert f"{spec}: " in err and message in err
    assert scenario.read_bytes() == before


def test_infeasible_exits_1_naming_the_constraint(
    tmp_path: Path, scenario: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = scenario.read_bytes()
    spec = spec_variant(tmp_path, "d_safe_m = 10.0", "d_safe_m = 20.0")
    assert main(["plan", str(spec), "-o", str(scenario)]) == 1
    err = capsys.readouterr().err
    assert "infeasible: separation constraint, vehicles 1 and 2" in err
    assert "less than d_safe = 20 m" in err
    assert scenario.read_bytes() == before


def test_malformed_markers_exit_2(scenario: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = scenario.read_text(encoding="utf-8") + BEGIN_MARKER + "\n"
    scenario.write_text(text, encoding="utf-8")
    assert main(["plan", str(SPEC), "-o", str(scenario)]) == 2
    assert "expected one generated block" in capsys.readouterr().err
    assert scenario.read_text(encoding="utf-8") == text


def test_missing_scenario_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", str(SPEC), "-o", str(tmp_path / "nope.toml")]) == 2
    assert "cannot read file" in capsys.readouterr().err


def test_plot_writes_both_figures(tmp_path: Path, scenario: Path) -> None:
    out = tmp_path / "figs"
    assert main(["plan", str(SPEC), "-o", str(scenario), "--plot", str(out)]) == 0
    for name in ("trajectories_3d.png", "separation.png"):
        data = (out / name).read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 10_000


def test_console_script_runs_in_a_real_process(scenario: Path) -> None:
    exe = Path(sys.executable).with_name("tcpf-gcs")
    proc = subprocess.run(
        [str(exe), "plan", str(SPEC), "-o", str(scenario)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "wrote 5 [[trajectories]]" in proc.stdout
    assert load_scenario(scenario).has_trajectories


def test_replace_block_text_rules() -> None:
    block = f"{BEGIN_MARKER}\nx = 1\n{END_MARKER}\n"
    assert replace_block("", block) == block
    assert replace_block("a = 1", block) == "a = 1\n\n" + block  # newline added, not changed
    crlf = "a = 1\r\n"
    assert replace_block(crlf, block).startswith(crlf)
    old = f"a = 1\n\n{BEGIN_MARKER}\nold\n{END_MARKER}"  # no final newline
    assert replace_block(old, block) == f"a = 1\n\n{BEGIN_MARKER}\nx = 1\n{END_MARKER}"
    with pytest.raises(BlockError, match="wrong order"):
        replace_block(f"{END_MARKER}\n{BEGIN_MARKER}\n", block)
    with pytest.raises(BlockError, match="2 begin"):
        replace_block(block + block, block)
