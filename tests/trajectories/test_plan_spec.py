"""Planner spec files: valid files parse with defaults; bad ones name file, key and problem."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from tcpf_core.config import ConfigError, field_docs
from tcpf_core.trajectories.spec import PlanSpec, SolverOptions, VehicleSpec, load_spec, loads_spec

GOOD = """
t_f_s = 19.86
d_safe_m = 10.0
v_max_m_s = 12.0
a_max_m_s2 = 4.0

[[vehicles]]
id = 1
start_enu_m = [0.0, 0.0, 20.0]
end_enu_m = [10.0, 150.0, 20.0]

[[vehicles]]
id = 2
start_enu_m = [20.0, 0.0, 20.0]
end_enu_m = [-10.0, 150.0, 20.0]
start_velocity_enu_m_s = [0.0, 1.5, 0.0]
"""


def test_a_valid_spec_parses_with_defaults() -> None:
    spec = loads_spec(GOOD, "good.toml")
    assert spec.t_f_s == 19.86 and spec.degree == 10 and spec.objective == "acceleration"
    assert spec.vehicle_ids == (1, 2)
    assert spec.vehicles[0].rest_to_rest and not spec.vehicles[1].rest_to_rest
    assert spec.vehicles[1].start_velocity_enu_m_s == (0.0, 1.5, 0.0)
    assert spec.z_min_m is None and spec.v_up_max_m_s is None and spec.v_down_max_m_s is None
    assert spec.solver == SolverOptions()


def test_the_committed_specs_parse() -> None:
    for name in ("paper_5quad", "scale_10", "scale_20"):
        spec = load_spec(f"scenarios/{name}.plan.toml")
        assert spec.d_safe_m == 10.0
    for n in (10, 20):  # flyable with PX4's vertical speed limits (scenarios/scale_*.toml)
        spec = load_spec(f"scenarios/scale_{n}.plan.toml")
        assert (spec.v_up_max_m_s, spec.v_down_max_m_s) == (2.5, 2.5)


@pytest.mark.parametrize(
    ("edit", "key", "problem"),
    [
        (("t_f_s = 19.86", "t_f_s = -1.0"), "t_f_s", "must be > 0"),
        (("d_safe_m = 10.0", "d_safe_m = 10.0\ncolour = 'red'"), "colour", "unknown key; allowed"),
        (("v_max_m_s = 12.0\n", ""), "v_max_m_s", "missing required key"),
        (("a_max_m_s2 = 4.0", "a_max_m_s2 = 'fast'"), "a_max_m_s2", "expected a number"),
        (("t_f_s = 19.86", "t_f_s = 19.86\ndegree = 2"), "degree", "must be in 3..30"),
        (("t_f_s = 19.86", "t_f_s = 19.86\nobjective = 'snap'"), "objective", "expected one of"),
        (("t_f_s = 19.86", "t_f_s = 19.86\nv_up_max_m_s = 0.0"), "v_up_max_m_s", "> 0"),
        (("t_f_s = 19.86", "t_f_s = 19.86\nv_down_max_m_s = -1.5"), "v_down_max_m_s", "> 0"),
        (("id = 2", "id = 1"), "vehicles[1].id", "duplicate vehicle id 1"),
        (("id = 2", "id = 300"), "vehicles[1].id", "must be in 1..255"),
        (
            ("end_enu_m = [10.0, 150.0, 20.0]", "end_enu_m = [10.0, 150.0]"),
            "vehicles[0].end_enu_m",
            "expected an array of 3 items",
        ),
        (
            ("start_velocity_enu_m_s = [0.0, 1.5, 0.0]", "start_velocity = [0.0, 1.5, 0.0]"),
            "vehicles[1].start_velocity",
            "unknown key",
        ),
        (
            ("t_f_s = 19.86", "t_f_s = 19.86\n[solver]\nsamples = 2"),
            "solver.samples",
            "must be in 8..4096",
        ),
        (
            ("t_f_s = 19.86", "t_f_s = 19.86\n[solver]\nmargin = 0.7"),
            "solver.margin",
            "must be in [0, 0.5)",
        ),
    ],
)
def test_bad_specs_name_file_key_and_problem(
    tmp_path: Path, edit: tuple[str, str], key: str, problem: str
) -> None:
    old, new = edit
    assert old in GOOD
    text = GOOD.replace(old, new, 1)
    if "[solver]" in new:  # tables must come after the top-level keys
        text = text.replace(new, old, 1) + new.split("\n", 1)[1] + "\n"
    path = tmp_path / "bad.plan.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_spec(path)
    err = info.value
    assert err.source == str(path)
    assert err.key == key
    assert problem in err.problem
    assert str(err).startswith(f"{path}: {key}: ")


def test_no_vehicles_and_syntax_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"x.toml: vehicles: no vehicles"):
        loads_spec(GOOD.split("[[vehicles]]")[0] + "vehicles = []\n", "x.toml")
    with pytest.raises(ConfigError, match=r"y.toml: not valid TOML"):
        loads_spec("t_f_s = = 3", "y.toml")
    with pytest.raises(ConfigError, match="cannot read file"):
        load_spec(tmp_path / "missing.toml")


def test_every_spec_key_is_documented() -> None:
    doc = Path("docs/trajectories.md").read_text(encoding="utf-8")
    for cls, prefix in ((PlanSpec, ""), (VehicleSpec, "vehicles."), (SolverOptions, "solver.")):
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            assert docs.get(f.name), f"{cls.__name__}.{f.name} has no attribute docstring"
            assert re.search(rf"`{re.escape(prefix + f.name)}`", doc), (
                f"docs/trajectories.md does not document `{prefix + f.name}`"
            )
