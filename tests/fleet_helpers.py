"""Bring a real SITL fleet up on loopback for a test, and check it left nothing behind.

Importable from any test module as ``import fleet_helpers`` (``tests/`` is on ``sys.path``).
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from tcpf_core.ports import check_free, find_free_plan
from tcpf_gcs.fleet.launcher import FleetLauncher, FleetOptions

DROP_SYS_NICE = ("setpriv", "--bounding-set", "-sys_nice", "--inh-caps", "-sys_nice")
"""Prefix of a command run without CAP_SYS_NICE (with RLIMIT_RTPRIO 0: no real-time priority);
needs root and util-linux's ``setpriv``."""


def wait_until(cond: Callable[[], Any], timeout_s: float, what: str, poll_s: float = 0.02) -> Any:
    """Poll ``cond`` until it returns something truthy (returned), or fail the test after
    ``timeout_s`` naming ``what`` did not happen."""
    deadline = time.monotonic() + timeout_s
    while not (value := cond()):
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} did not happen within {timeout_s} s")
        time.sleep(poll_s)
    return value


def assert_replies_ok(replies: Mapping[int, Any]) -> None:
    """Every vehicle's reply to a fleet command succeeded (else: which ones, and why)."""
    bad = {v: r.message for v, r in replies.items() if not r.ok}
    assert not bad, bad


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


class FleetHands:
    """A test's hands on a running fleet, in the fleet's own time: on ``--clock sim`` the test
    takes part in the fleet clock (``ParticipantClock``: its waits are ticks of the fleet, so
    what it does happens at fleet times that do not depend on the machine's load), on the wall
    clock it polls in real time. Close it (``close()``) before the fleet comes down."""

    def __init__(self, launcher: FleetLauncher) -> None:
        from tcpf_gcs.cli.gcs_common import fleet_clock

        self.session = launcher.session
        self.clock = fleet_clock(launcher.session, participate=True)

    def until(self, cond: Callable[[], Any], timeout_s: float, what: str) -> None:
        """Let fleet time pass until ``cond()`` (fail the test after ``timeout_s`` of it)."""
        assert self.clock.wait_until(cond, timeout_s), f"{what} did not happen within {timeout_s} s"

    def command(self, ids: list[int], cmd: Any, timeout_s: float, *, ok: bool = True) -> Any:
        """Send ``cmd`` to ``ids`` and wait for the replies in fleet time (each must succeed,
        unless ``ok`` is False); the replies."""
        from tcpf_gcs.gcs.mission import fleet_command

        replies = fleet_command(self.session, self.clock, list(ids), cmd, timeout_s)
        if ok:
            assert_replies_ok(replies)
        return replies

    def wait_joining(self, who: str, timeout_s: float = 60.0) -> None:
        """On ``--clock sim``: wait, in wall time and without letting fleet time pass, until
        the clock has seen participant ``who`` (``role/name``: a process just (re)started);
        it is counted from the next phase, so its start-up costs the fleet no time."""
        from tcpf_core.transport.fleetclock.participant import query_clock

        def seen() -> bool:
            info = query_clock(self.session, 1.0)
            return info is not None and (who in info.joining or who in info.participants)

        wait_until(seen, timeout_s, f"the clock seeing {who}")

    def close(self) -> None:
        closing = getattr(self.clock, "close", None)
        if closing is not None:
            closing()
