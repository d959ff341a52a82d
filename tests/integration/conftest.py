"""A real SITL fleet on loopback (simulator and agent processes, Zenoh router), reaped."""

from __future__ import annotations

import random
from collections.abc import Iterator
from pathlib import Path

import pytest

from tcpf_gcs.fleet.launcher import FleetLauncher, FleetOptions
from tcpf_gcs.ports import check_free, find_free_plan


def launch(scenario: Path, run_dir: Path, **options: object) -> FleetLauncher:
    n = 20
    plan = find_free_plan(n, start=2000 + random.randrange(0, 40) * 300, step=300)
    return FleetLauncher(scenario, run_dir, FleetOptions(port_offset=plan.offset, **options))


def assert_all_down(launcher: FleetLauncher) -> None:
    """No child left running and every port of the fleet free again."""
    assert launcher.supervisor.running() == []
    for p in launcher.supervisor.processes.values():
        assert p.popen.returncode is not None
    instances = [v - 1 for v in launcher.scenario.vehicle_ids]
    check_free(launcher.plan.udp_ports(instances), [(launcher.plan.zenoh(0), "zenoh")])


@pytest.fixture
def paper_fleet(tmp_path: Path) -> Iterator[FleetLauncher]:
    launcher = launch(Path("scenarios/paper_5quad.toml"), tmp_path / "run")
    try:
        launcher.up()
        yield launcher
    finally:
        launcher.down()
        assert_all_down(launcher)
