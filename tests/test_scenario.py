"""Scenario loader: the paper scenario, and a corpus of broken files, each with its message."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import pytest

from tcpf_core.config import ConfigError
from tcpf_core.scenario import load_scenario, loads_scenario

BAD = sorted(Path("tests/data/bad_scenarios").glob("*.toml"))


def test_paper_scenario_loads() -> None:
    sc = load_scenario("scenarios/paper_5quad.toml")
    assert sc.vehicle_ids == (1, 2, 3, 4, 5)
    assert sc.mission.gains.a == 3.75 and sc.mission.gains.b == 4.82
    assert sc.mission.gains.epsilon_m_s == 12.0
    assert sc.mission.t_f_s == 19.86
    assert sc.network.T_s == Fraction(9, 100) and sc.network.delta_s == Fraction(3, 100)
    assert [s.duration_s for s in sc.schedule.slots] == [Fraction(3, 100)] * 3
    assert sc.schedule.slots[0].graph.edges == {(2, 1), (5, 4), (3, 5)}
    pace = sc.mission.pace_profile
    assert pace.rate(15.0) == 1.0 and pace.rate(15.3) == 0.9
    assert sc.gamma0(4) == (0.0, 1.0)
    # Vehicle 4 starts behind its desired position, the others ahead (the paper's initial errors).
    for v in sc.vehicles:
        assert (v.initial_offset_enu_m[1] < 0) == (v.id == 4)


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_bad_scenario_gives_its_message(path: Path) -> None:
    first = path.read_text().splitlines()[0]
    assert first.startswith("# expect: ")
    expected = first.removeprefix("# expect: ")
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(f"{path}: "), message
    assert expected in message, message


def test_corpus_is_large() -> None:
    assert len(BAD) >= 40


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read file"):
        load_scenario(tmp_path / "nope.toml")


def test_decimals_are_exact() -> None:
    text = Path("tests/data/bad_scenarios/unknown_graph.toml").read_text()
    text = text.replace('graph = "D3"', 'graph = "D2"').replace(
        "duration_s = 0.03", "duration_s = 0.1"
    )
    sc = loads_scenario(text, "inline")
    assert sc.schedule.period_s == Fraction(1, 5)  # 0.1 + 0.1 exactly, not 0.2000000001


@pytest.mark.parametrize("path", sorted(Path("scenarios").glob("*.toml")), ids=lambda p: p.name)
def test_committed_scenarios_round_trip_through_toml(path: Path) -> None:
    """Writing a scenario and reading it back gives the same scenario (exact decimals kept)."""
    import dataclasses

    from tcpf_core.config import to_toml

    if path.name.endswith(".plan.toml"):
        pytest.skip("a planner spec, not a scenario")
    sc = load_scenario(path)
    assert sc.to_toml() == sc.text  # unchanged: the file itself
    again = loads_scenario(to_toml(sc._file()), "regenerated")
    assert again._file() == sc._file()
    assert again.schedule == sc.schedule
    changed = dataclasses.replace(
        sc,
        mission=dataclasses.replace(sc.mission, gains=dataclasses.replace(sc.mission.gains, a=0.0)),
    )
    assert loads_scenario(changed.to_toml()).mission.gains.a == 0.0
