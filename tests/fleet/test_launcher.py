"""The fleet launcher: up/down leaves nothing behind; crashes are reported by name."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fleet_helpers import DROP_SYS_NICE, assert_all_down, launch

from tcpf_core.ports import PortInUseError

PAPER = Path("scenarios/paper_5quad.toml")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is not alive for our purpose (it is reaped by its parent).
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def test_crashed_children_are_reported_by_name_and_restarted(tmp_path: Path) -> None:
    L = launch(PAPER, tmp_path / "run", restart=True)
    try:
        L.up()
        sim = L.supervisor.processes["vehicle 3 simulator"]
        agent = L.supervisor.processes["vehicle 5 agent"]
        old_sim, old_agent = sim.pid, agent.pid
        os.kill(old_sim, signal.SIGKILL)
        os.kill(old_agent, signal.SIGTERM)
        deadline = time.monotonic() + 10
        seen: list[str] = []
        while len(seen) < 2 and time.monotonic() < deadline:
            seen += [e.describe() for e in L.poll()]
            time.sleep(0.05)
        assert any(
            s.startswith(f"vehicle 3 simulator (pid {old_sim}) killed by SIGKILL") for s in seen
        ), seen
        assert any(s.startswith(f"vehicle 5 agent (pid {old_agent})") for s in seen), seen
        # Restarted under the same names, and the fleet becomes healthy again.
        assert L.supervisor.processes["vehicle 3 simulator"].pid != old_sim
        assert L.supervisor.processes["vehicle 5 agent"].pid != old_agent
        L.wait_healthy(30.0)
    finally:
        L.down()
        assert_all_down(L)


def test_taken_port_is_a_clear_error(tmp_path: Path) -> None:
    L = launch(PAPER, tmp_path / "run")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", L.plan.zenoh(0)))
        s.listen()
        with pytest.raises(PortInUseError, match=f"TCP port {L.plan.zenoh(0)} .fleet Zenoh router"):
            L.up()
    assert L.supervisor.processes == {}  # nothing was started


def test_cli_up_and_down_leave_no_process_and_no_port(tmp_path: Path) -> None:
    probe = launch(PAPER, tmp_path / "probe")  # only to pick a free port block
    offset = probe.plan.offset
    run_dir = tmp_path / "run"
    state_dir = tmp_path / "state"
    up = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tcpf_gcs.fleet.cli",
            "up",
            str(PAPER),
            "--port-offset",
            str(offset),
            "--run-dir",
            str(run_dir),
            "--state-dir",
            str(state_dir),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        lines = []
        deadline = time.monotonic() + 60
        assert up.stdout is not None
        while time.monotonic() < deadline:
            line = up.stdout.readline()
            lines.append(line)
            if "up in" in line or not line:
                break
        assert any("up in" in x for x in lines), "".join(lines)
        children = json.loads((run_dir / "run.json").read_text())["processes"]
        assert len(children) == 11 and all(_alive(pid) for pid in children.values())
        assert "zenoh router" in children  # 5 simulators, 5 agents and the router
        down = subprocess.run(
            [
                sys.executable,
                "-m",
                "tcpf_gcs.fleet.cli",
                "down",
                str(PAPER),
                "--state-dir",
                str(state_dir),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert down.returncode == 0, down.stderr
        assert up.wait(30) == 0
        assert not any(_alive(pid) for pid in children.values())
        probe_instances = [v - 1 for v in probe.scenario.vehicle_ids]
        from tcpf_core.ports import check_free

        check_free(probe.plan.udp_ports(probe_instances), [(probe.plan.zenoh(0), "zenoh")])
        assert not (state_dir / "paper.json").exists()
    finally:
        if up.poll() is None:
            up.send_signal(signal.SIGTERM)
            up.wait(30)


def test_rt_priority_runs_agents_simulators_and_router_under_fifo(tmp_path: Path) -> None:
    """``rt_priority``: every agent's loop and Zenoh threads and the router process at it, the
    simulators 10 below, the launcher itself time-shared; on a machine that refuses real-time
    priorities, a FleetError naming the router's refusal and nothing left running."""
    from tcpf_core.realtime import thread_policies
    from tcpf_gcs.fleet.launcher import ROUTER, FleetError

    L = launch(PAPER, tmp_path / "run", rt_priority=30, cohost_sims=True)
    try:
        try:
            L.up()
        except FleetError as exc:
            assert f"{ROUTER} exited" in str(exc)
            assert "SCHED_FIFO priority 30 refused" in str(exc)
            assert "CAP_SYS_NICE" in str(exc)
            assert L.supervisor.running() == []
            return
        zenoh_names = ("app-", "acc-", "net-", "rx-", "tx-")
        assert ROUTER in L.supervisor.processes
        for name, proc in L.supervisor.processes.items():
            threads = {p.tid: p for p in thread_policies(proc.pid)}
            sim = "simulator" in name
            main = threads[proc.pid]
            assert (main.policy_name, main.priority) == ("SCHED_FIFO", 20 if sim else 30), name
            zenoh = [p for p in threads.values() if p.name.startswith(zenoh_names)]
            assert sim != bool(zenoh), name  # the simulators have no Zenoh
            assert all((p.policy_name, p.priority) == ("SCHED_FIFO", 30) for p in zenoh), zenoh
        assert not any(p.is_fifo for p in thread_policies())  # the launcher's process
    finally:
        L.down()
        assert_all_down(L)


def test_rt_priority_refused_names_the_router_and_leaves_nothing(tmp_path: Path) -> None:
    """Without the privilege (CAP_SYS_NICE dropped, RLIMIT_RTPRIO 0), ``up`` fails at once with
    the router's refusal, and nothing is left running."""
    import shutil

    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        pytest.skip("needs root and setpriv to drop CAP_SYS_NICE (unprivileged: test above)")
    script = f"""
import resource, sys
sys.path.insert(0, "tests")
resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
from pathlib import Path
from fleet_helpers import launch
from tcpf_gcs.fleet.launcher import FleetError
L = launch(Path("{PAPER}"), Path("{tmp_path / "run"}"), rt_priority=30)
try:
    L.up()
    print("came up")
except FleetError as exc:
    print("FleetError:", exc)
finally:
    L.down()
print("running:", L.supervisor.running(), "started:", sorted(L.supervisor.processes))
"""
    r = subprocess.run(
        [*DROP_SYS_NICE, sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "FleetError: zenoh router exited with status 1 before it was ready" in out, out
    assert "SCHED_FIFO priority 30 refused (Operation not permitted)" in out
    assert "CAP_SYS_NICE" in out
    assert "running: [] started: ['zenoh router']" in out  # nothing else was started
