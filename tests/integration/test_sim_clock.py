"""A SITL fleet on the fleet clock (``tcpf-fleet up --clock sim``): real processes, real UDP
MAVLink and real Zenoh, advancing only on the clock's phases.

The paper mission itself, against lockstep, is in ``tests/proof/test_proof_paper_sitl.py``;
here the clock's own guarantees: a participant that hangs stops the fleet by name and role,
and the ground-station commands read the fleet's time, not the machine's.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from fleet_helpers import assert_all_down, launch, wait_until

from tcpf_core.transport.fleetclock.participant import FleetTime
from tcpf_gcs.cli.gcs_common import fleet_clock
from tcpf_gcs.fleet.launcher import ROUTER, FleetLauncher

pytestmark = pytest.mark.slow

PAPER = Path("scenarios/paper_5quad.toml")


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[FleetLauncher]:
    launcher = launch(PAPER, tmp_path / "run", clock="sim", processes=1, ack_timeout_s=2.0)
    try:
        launcher.up()
        yield launcher
    finally:
        for p in launcher.supervisor.processes.values():  # never leave one stopped
            if p.popen.poll() is None:
                os.kill(p.popen.pid, signal.SIGCONT)
        launcher.down()
        assert_all_down(launcher)


def _gcs(launcher: FleetLauncher, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "tcpf_gcs.cli",
            *args,
            "--fleet",
            launcher.fleet,
            "--port-offset",
            str(launcher.plan.offset),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_a_participant_that_hangs_stops_the_fleet_naming_it(fleet: FleetLauncher) -> None:
    agents = fleet.supervisor.processes["agents"]
    os.kill(agents.popen.pid, signal.SIGSTOP)
    router = fleet.supervisor.processes[ROUTER]
    wait_until(lambda: router.popen.poll() is not None, 30.0, "the fleet clock stopping")
    assert router.popen.returncode == 1
    log = router.log_path.read_text()
    assert "agent 'agents-1-5' did not acknowledge tick" in log, log[-2000:]
    assert "within 2 s: stopping the fleet" in log
    exits = fleet.poll()
    assert ROUTER in [e.name for e in exits]  # the launcher sees it (tcpf-fleet up then stops)


def test_ground_station_commands_read_the_fleets_time(fleet: FleetLauncher) -> None:
    clock = fleet_clock(fleet.session)
    assert isinstance(clock, FleetTime)
    assert clock.info.mode == "sim" and clock.info.speed is None
    assert clock.info.step_ns == 10_000_000
    t1 = clock.monotonic()
    wait_until(lambda: clock.monotonic() > t1 + 1.0, 30.0, "a second of fleet time")
    # START announces mission time 0 in the fleet's time: a second after the fleet's now.
    before = clock.wall_ns()
    out = _gcs(fleet, "start", "--at", "1", "--json")
    after = clock.wall_ns()
    t0 = json.loads(out.stdout)["t0_utc_ns"]  # (refused: the vehicles are not READY)
    assert before + 1e9 <= t0 <= after + 1e9
    status = _gcs(fleet, "status", "--json")
    assert status.returncode == 0, status.stderr
    doc = json.loads(status.stdout)
    assert {v["vehicle_id"] for v in doc["vehicles"]} == {1, 2, 3, 4, 5}
    assert all(v["alive"] for v in doc["vehicles"])
