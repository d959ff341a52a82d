"""Shared fixtures: one real lockstep run of the paper mission."""

from __future__ import annotations

from pathlib import Path

import pytest

from tcpf_core.scenario import Scenario, load_scenario
from tcpf_gcs.lockstep import run_lockstep

PAPER_PATH = Path("scenarios/paper_5quad.toml")


@pytest.fixture(scope="session")
def paper() -> Scenario:
    return load_scenario(PAPER_PATH)


@pytest.fixture(scope="session")
def paper_run(tmp_path_factory: pytest.TempPathFactory, paper: Scenario) -> Path:
    """The whole paper mission flown once in the lockstep harness (~7 s)."""
    out = tmp_path_factory.mktemp("report") / "paper"
    run_lockstep(paper, out)
    return out
