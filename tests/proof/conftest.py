"""The proof suite's flights: the paper mission and its variants, each flown once per session.

The variants come from ``bench/mission_cases.py`` — the module the mission benchmark uses — so
that the tests and ``make bench`` fly the same scenarios (the tests run the reduced set). It is
loaded from its file: ``bench`` is not an installed package and plain ``pytest`` does not put
the repository root on ``sys.path``.

Every lockstep flight writes a run directory and is analysed with the report
(:func:`tcpf_gcs.report.analyse`), so the tests check the numbers the report states.
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import pytest

from tcpf_core.scenario import Scenario, load_scenario
from tcpf_gcs.lockstep import LockstepResult, run_lockstep
from tcpf_gcs.report import Analysis, RunSummary, analyse

ROOT = Path(__file__).resolve().parents[2]


def _load_cases() -> ModuleType:
    name = "mission_cases"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / "mission_cases.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and pickling need the module registered
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def cases() -> ModuleType:
    """``bench/mission_cases.py``: the variants, :func:`fly_sitl`, :func:`predicted_fit`."""
    return _load_cases()


@dataclass(frozen=True, eq=False)
class Flown:
    """One lockstep flight of a scenario and its report analysis."""

    scenario: Scenario
    result: LockstepResult
    analysis: Analysis

    @property
    def summary(self) -> RunSummary:
        """The report's summary of the flight."""
        return self.analysis.summary


@pytest.fixture(scope="session")
def fly(
    tmp_path_factory: pytest.TempPathFactory, cases: ModuleType
) -> Callable[[str, str | None], Flown]:
    """``fly(name, text)``: write the variant (``None``: the paper's own file), fly it in the
    lockstep harness once per session, analyse its run directory."""
    base = tmp_path_factory.mktemp("proof")
    flown: dict[str, Flown] = {}

    def run(name: str, text: str | None) -> Flown:
        if name not in flown:
            if text is None:
                sc = load_scenario(cases.PAPER)
            else:
                sc = cases.write_variant(text, base / "scenarios", name)
            res = run_lockstep(sc, base / "runs" / name)
            flown[name] = Flown(sc, res, analyse(base / "runs" / name))
        return flown[name]

    return run


@pytest.fixture(scope="session")
def paper(fly: Callable[[str, str | None], Flown]) -> Flown:
    """The paper mission: ``scenarios/paper_5quad.toml`` itself."""
    return fly("paper", None)


@pytest.fixture(scope="session")
def uncoordinated(fly: Callable[[str, str | None], Flown], cases: ModuleType) -> Flown:
    """The same disturbance (initial offsets, trajectories, pace) with a = 0."""
    return fly("a0", cases.uncoordinated(cases.paper_text()))


@pytest.fixture(scope="session")
def split(fly: Callable[[str, str | None], Flown], cases: ModuleType) -> Flown:
    """The violating schedule: the groups {1, 2, 3} and {4, 5} never hear each other."""
    text, _removed = cases.split_groups(cases.paper_text())
    return fly("split", text)
