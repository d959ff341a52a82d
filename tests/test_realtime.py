"""Real-time scheduling (tcpf_core.realtime): threads under SCHED_FIFO, refusals that say why.

Policies are changed only in child processes (never in the pytest worker). Whether this machine
grants SCHED_FIFO at all is probed with the bare system call in a throwaway child; each test
checks the granted or the refused behaviour accordingly, and the refusal is also forced (no
privilege, RLIMIT_RTPRIO 0) so that its message is checked everywhere.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest
from fleet_helpers import DROP_SYS_NICE

from tcpf_core.realtime import ThreadPolicy, check_priority, thread_policies


def _child(code: str) -> dict[str, object]:
    """Run ``code`` in a fresh interpreter; the JSON object it prints last."""
    r = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def fifo_granted() -> bool:
    """Whether a process here may use SCHED_FIFO (the system call itself, in a child)."""
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))",
        ],
        capture_output=True,
        timeout=60,
    )
    return r.returncode == 0


def test_priorities_are_checked() -> None:
    assert check_priority(1) == 1
    assert check_priority(99) == 99
    for bad in (0, 100, -5):
        with pytest.raises(ValueError, match=r"SCHED_FIFO priority must be in 1\.\.99"):
            check_priority(bad)
    for bad in (True, 1.5, "50"):
        with pytest.raises(ValueError, match="an integer"):
            check_priority(bad)  # type: ignore[arg-type]


def test_thread_policies_list_every_thread_of_this_process() -> None:
    gate = threading.Event()
    t = threading.Thread(target=gate.wait, name="probe")
    t.start()
    try:
        by_tid = {p.tid: p for p in thread_policies()}
        assert os.getpid() in by_tid
        assert t.native_id in by_tid
        probe = by_tid[t.native_id]
        assert isinstance(probe, ThreadPolicy)
        assert probe.policy == os.sched_getscheduler(t.native_id)
        assert probe.priority == os.sched_getparam(t.native_id).sched_priority
        # CPython (before 3.14) does not name OS threads: the process's name.
        assert probe.name == Path(f"/proc/self/task/{t.native_id}/comm").read_text().strip()
    finally:
        gate.set()
        t.join()


def test_fifo_is_set_inherited_by_new_threads_and_restored(fifo_granted: bool) -> None:
    out = _child(
        """
        import json, os, threading
        from tcpf_core.realtime import RealtimeError, restore, set_thread_fifo, thread_policies

        def policies(**tids):
            by_tid = {p.tid: [p.policy_name, p.priority] for p in thread_policies()}
            return {name: by_tid[tid] for name, tid in tids.items()}

        gate = threading.Event()
        early = threading.Thread(target=gate.wait, name="early"); early.start()
        try:
            before = set_thread_fifo(20)
        except RealtimeError as exc:
            gate.set(); early.join()
            print(json.dumps({"refused": str(exc)})); raise SystemExit
        late = threading.Thread(target=gate.wait, name="late"); late.start()
        ids = dict(main=os.getpid(), early=early.native_id, late=late.native_id)
        during = policies(**ids)
        restore([before])
        after = policies(**ids)
        gate.set(); early.join(); late.join()
        print(json.dumps({"before": [before.tid == os.getpid(), before.policy_name,
                                     before.priority],
                          "during": during, "after": after}))
        """
    )
    if not fifo_granted:
        assert "CAP_SYS_NICE" in str(out["refused"])
        return
    assert out["before"] == [True, "SCHED_OTHER", 0]  # the calling thread, by its id
    during, after = out["during"], out["after"]
    assert during["main"] == ["SCHED_FIFO", 20]
    assert during["late"] == ["SCHED_FIFO", 20]  # created after: inherits
    assert during["early"] == ["SCHED_OTHER", 0]  # created before: untouched
    assert after["main"] == ["SCHED_OTHER", 0]
    assert after["late"] == ["SCHED_FIFO", 20]


def test_refusal_names_the_missing_privilege() -> None:
    out = _child(
        """
        import json, os, resource
        from tcpf_core.realtime import RealtimeError, set_thread_fifo

        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        if os.geteuid() == 0:  # drop root (and with it CAP_SYS_NICE)
            try:
                os.setgid(65534); os.setuid(65534)
            except PermissionError:
                print(json.dumps({"cannot_drop": True})); raise SystemExit
        try:
            set_thread_fifo(10)
        except RealtimeError as exc:
            print(json.dumps({"refused": str(exc)})); raise SystemExit
        print(json.dumps({"granted": True}))
        """
    )
    if out.get("cannot_drop") or out.get("granted"):
        pytest.skip("this container keeps CAP_SYS_NICE without root: no way to be refused")
    msg = str(out["refused"])
    assert msg.startswith("SCHED_FIFO priority 10 refused")
    for hint in ("CAP_SYS_NICE", "RLIMIT_RTPRIO of at least 10", "--rt-priority"):
        assert hint in msg


@pytest.mark.parametrize(
    "argv",
    [
        ["tcpf_gcs.agent.cli", "--scenario", "scenarios/paper_5quad.toml", "--vehicle", "1"],
        ["sim_vehicles.cli", "--instance", "0"],
        ["tcpf_gcs.fleet.cli", "up", "scenarios/paper_5quad.toml"],
        ["tcpf_gcs.fleet.cli", "router", "--listen", "tcp/127.0.0.1:0"],
    ],
)
def test_cli_rejects_a_priority_out_of_range(argv: list[str]) -> None:
    r = subprocess.run(
        [sys.executable, "-m", *argv, "--rt-priority", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "--rt-priority: SCHED_FIFO priority must be in 1..99, got 0" in r.stderr


@pytest.mark.parametrize(
    ("argv", "prog"),
    [
        (
            ["tcpf_gcs.agent.cli", "--scenario", "scenarios/paper_5quad.toml", "--vehicle", "1"],
            "tcpf-agent",
        ),
        (["sim_vehicles.cli", "--instance", "0"], "tcpf-sim-vehicle"),
    ],
)
def test_cli_refused_priority_exits_1_naming_it(argv: list[str], prog: str) -> None:
    """Without the privilege (CAP_SYS_NICE dropped, RLIMIT_RTPRIO 0) the command stops before
    it opens anything: exit status 1 and the refusal on stderr."""
    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        pytest.skip("needs root and setpriv to drop CAP_SYS_NICE")
    r = subprocess.run(
        [*DROP_SYS_NICE, sys.executable, "-m", *argv, "--rt-priority", "10"],
        capture_output=True,
        text=True,
        timeout=60,
        preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0)),
    )
    assert r.returncode == 1, r.stderr
    assert f"{prog}: error: SCHED_FIFO priority 10 refused" in r.stderr
