"""Bring a real SITL fleet up on loopback for a test, and check it left nothing behind.

Importable from any test module as ``import fleet_helpers`` (``tests/`` is on ``sys.path``).
"""

from __future__ import annotations

import random
from pathlib import Path

from tcpf_gcs.fleet.launcher import FleetLauncher, FleetOptions
from tcpf_gcs.ports import check_free, find_free_plan


def launch(scenario: Path, run_dir: Path, **options: object) -> FleetLauncher:
    """A launcher on a free block of ports (20 vehicles' worth), not yet up."""
    plan = find_free_plan(20, start=2000 + random.randrange(0, 40) * 300, step=300)
    return FleetLauncher(scenario, run_dir, FleetOptions(port_offset=plan.offset, **options))


def assert_all_down(launcher: FleetLauncher) -> None:
    """No child left running and every port of the fleet free again."""
    assert launcher.supervisor.running() == []
    for p in launcher.supervisor.processes.values():
        assert p.popen.returncode is not None
    instances = [v - 1 for v in launcher.scenario.vehicle_ids]
    check_free(launcher.plan.udp_ports(instances), [(launcher.plan.zenoh(0), "zenoh")])
