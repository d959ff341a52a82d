"""A real SITL fleet on loopback (simulator and agent processes, Zenoh router), reaped."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fleet_helpers import assert_all_down, launch

from tcpf_gcs.fleet.launcher import FleetLauncher

__all__ = ["assert_all_down", "launch"]


@pytest.fixture
def paper_fleet(tmp_path: Path) -> Iterator[FleetLauncher]:
    launcher = launch(Path("scenarios/paper_5quad.toml"), tmp_path / "run")
    try:
        launcher.up()
        yield launcher
    finally:
        launcher.down()
        assert_all_down(launcher)
