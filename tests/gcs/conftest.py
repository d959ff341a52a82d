"""A SITL fleet per test module (the integration suite's launcher helpers), always reaped."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

# tests/ is on sys.path (pytest inserts the directory of the rootless tests/conftest.py), so the
# integration suite's helpers import the same way under `pytest` and `python -m pytest`.
from integration.conftest import assert_all_down, launch

from tcpf_gcs.fleet.launcher import FleetLauncher


@pytest.fixture(scope="module")
def module_fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FleetLauncher]:
    """The paper scenario's fleet, up for the whole module."""
    launcher = launch(Path("scenarios/paper_5quad.toml"), tmp_path_factory.mktemp("fleet") / "run")
    try:
        launcher.up()
        yield launcher
    finally:
        launcher.down()
        assert_all_down(launcher)
