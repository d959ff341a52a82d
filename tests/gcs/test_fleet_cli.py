"""Every ``tcpf-gcs`` fleet command against a live SITL fleet on loopback, and the bridge.

One fleet (five simulator and five agent processes, the launcher's Zenoh router) serves the
whole module; the commands run in-process through ``tcpf_gcs.cli.main`` as Zenoh clients of
that router, the bridge as its own ``tcpf-gcs bridge`` process with a pymavlink client.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

os.environ["MAVLINK20"] = "1"  # this test's pymavlink client speaks MAVLink 2

import pytest
from mav_client import drain_mavlink
from pymavlink import mavutil

from tcpf_core.ports import find_free_plan
from tcpf_gcs.cli import main
from tcpf_gcs.fleet.launcher import FleetLauncher

pytestmark = [pytest.mark.slow, pytest.mark.wallclock]

IDS = [1, 2, 3, 4, 5]


def _gcs(capsys: pytest.CaptureFixture[str], fleet: FleetLauncher, *argv: str) -> tuple[int, str]:
    """Run ``tcpf-gcs ARGV --fleet paper --port-offset K``; (exit status, stdout + stderr)."""
    capsys.readouterr()
    rc = main([*argv, "--fleet", fleet.fleet, "--port-offset", str(fleet.plan.offset)])
    out = capsys.readouterr()
    return rc, out.out + out.err


def _json(capsys: pytest.CaptureFixture[str], fleet: FleetLauncher, *argv: str) -> Any:
    capsys.readouterr()
    rc = main([*argv, "--json", "--fleet", fleet.fleet, "--port-offset", str(fleet.plan.offset)])
    return rc, json.loads(capsys.readouterr().out)


def _status(capsys: pytest.CaptureFixture[str], fleet: FleetLauncher) -> dict[int, dict]:
    rc, doc = _json(capsys, fleet, "status")
    assert rc == 0, doc
    return {v["vehicle_id"]: v for v in doc["vehicles"]}


def _until(capsys: Any, fleet: FleetLauncher, cond: Any, timeout_s: float, what: str) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        st = _status(capsys, fleet)
        if cond(st):
            return st
        assert time.monotonic() < deadline, f"{what}: not after {timeout_s} s: {st}"
        time.sleep(0.3)


def _results(doc: dict) -> dict[int, str]:
    return {r["vehicle"]: r["status"] for r in doc["results"]}


# ------------------------------------------------------------------------------ read-only


def test_status_table_has_every_vehicle(module_fleet: FleetLauncher, capsys: Any) -> None:
    rc, text = _gcs(capsys, module_fleet, "status")
    assert rc == 0, text
    for v in IDS:
        assert f"│ {v:7d} │ OK " in text, text
    assert "AUTO.LOITER" in text and "disarmed" in text
    st = _status(capsys, module_fleet)
    assert sorted(st) == IDS
    assert all(r["alive"] and r["link"] == "OK" and r["phase"] == "IDLE" for r in st.values())
    rc, text = _gcs(capsys, module_fleet, "status", "--vehicle", "2", "--vehicle", "42")
    assert rc == 1 and "vehicle 42: UNKNOWN_VEHICLE" in text and "│       2 │ OK" in text


def test_bad_input_and_unreachable_fleets(module_fleet: FleetLauncher, capsys: Any) -> None:
    assert main(["arm", "--port-offset", str(module_fleet.plan.offset)]) == 2  # which fleet?
    assert "--fleet NAME or --scenario FILE" in capsys.readouterr().err
    assert _gcs(capsys, module_fleet, "takeoff", "-3")[0] == 2
    assert _gcs(capsys, module_fleet, "arm", "--vehicle", "0")[0] == 2
    assert _gcs(capsys, module_fleet, "pace", "0")[0] == 2
    rc = main(["status", "--fleet", "nosuchfleet", "--port-offset", str(module_fleet.plan.offset)])
    assert rc == 1 and "no agent is alive in fleet 'nosuchfleet'" in capsys.readouterr().err
    free = find_free_plan(1, start=module_fleet.plan.offset + 150, step=300)
    rc = main(["arm", "--fleet", "paper", "--port-offset", str(free.offset)])
    err = capsys.readouterr().err
    assert rc == 1 and "cannot reach fleet 'paper'" in err and "--port-offset" in err


def test_monitor_refreshes_at_5_hz_or_more(module_fleet: FleetLauncher, capsys: Any) -> None:
    rc, text = _gcs(capsys, module_fleet, "monitor", "--duration-s", "1.5", "--rate-hz", "10")
    assert rc == 0
    for v in IDS:
        assert f"│ {v:7d} │ OK " in text
    assert "rx / sched / loss / stale" in text
    line = text.rsplit("tcpf-gcs monitor:", 1)[1].splitlines()[0]  # "N refreshes in S s (R Hz)"
    refreshes = int(line.split()[0])
    hz = float(line.split("(")[1].split()[0])
    assert refreshes >= 12 and hz >= 5.0, line
    rc, doc_lines = _gcs(capsys, module_fleet, "monitor", "--duration-s", "0.6", "--json")
    docs = [json.loads(ln) for ln in doc_lines.splitlines() if ln.startswith("{")]
    assert rc == 0 and len(docs) >= 3
    assert all(len(d["vehicles"]) == 5 for d in docs[1:])


# ------------------------------------------------------------------------------ the bridge


class _Bridge:
    """A ``tcpf-gcs bridge`` process, its stdout read by a thread."""

    def __init__(self, fleet: FleetLauncher, port: int) -> None:
        argv = [sys.executable, "-m", "tcpf_gcs.cli", "bridge", "--fleet", fleet.fleet]
        argv += ["--port-offset", str(fleet.plan.offset), "--mavlink", f"udpout:127.0.0.1:{port}"]
        argv += ["--duration-s", "120", "--stats-every-s", "2"]
        self.proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.all: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.all.append(line)
            self.lines.put(line)

    def wait_line(self, prefix: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                line = self.lines.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                raise AssertionError(f"no {prefix!r} line; output: {''.join(self.all)}") from None
            if line.startswith(prefix):
                return line

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(10.0)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(5.0)


@pytest.fixture
def bridge(module_fleet: FleetLauncher) -> Iterator[tuple[_Bridge, Any]]:
    port = module_fleet.plan.bridge()  # free by the plan; not the vehicles' own GCS port
    client = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    b = None
    try:
        b = _Bridge(module_fleet, port)
        b.wait_line("tcpf-gcs bridge: ready", 20.0)
        yield b, client
    finally:
        if b is not None:
            b.stop()
        client.close()


def _recv(client: Any, kind: str, pred: Any, timeout_s: float) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = client.recv_match(type=kind, blocking=True, timeout=0.5)
        if m is not None and pred(m):
            return m
    raise AssertionError(f"no {kind} within {timeout_s} s")


def test_bridge_shows_the_fleet_and_routes_commands(
    module_fleet: FleetLauncher, bridge: tuple[_Bridge, Any], capsys: Any
) -> None:
    b, client = bridge
    seen: dict[int, Any] = {}
    deadline = time.monotonic() + 15.0
    while set(seen) != set(IDS) and time.monotonic() < deadline:
        m = client.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if m is not None and m.get_srcComponent() == 1:
            seen[m.get_srcSystem()] = m
    assert set(seen) == set(IDS), f"heartbeats of {sorted(seen)} only"
    assert all(m.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4 for m in seen.values())

    armed = mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    for arm, want in ((1, True), (0, False)):
        drain_mavlink(client)  # unread since the last command: its ACK would be dropped
        client.mav.command_long_send(3, 1, 400, 0, arm, 0, 0, 0, 0, 0, 0)
        ack = _recv(client, "COMMAND_ACK", lambda m: m.get_srcSystem() == 3, 5.0)
        assert (ack.command, ack.result) == (400, mavutil.mavlink.MAV_RESULT_ACCEPTED)
        assert ack.target_system == 255
        _recv(
            client,
            "HEARTBEAT",
            lambda m, w=want: (
                m.get_srcSystem() == 3
                and m.get_srcComponent() == 1
                and bool(m.base_mode & armed) == w
            ),
            5.0,
        )
        st = _until(capsys, module_fleet, lambda s, w=want: s[3]["armed"] is w, 5.0, "armed")
        assert all(st[v]["armed"] is False for v in (1, 2, 4, 5))  # only vehicle 3
    # A command for a system that is no vehicle of the fleet: dropped and counted.
    client.mav.command_long_send(77, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    line = b.wait_line("tcpf-gcs bridge: vehicles", 5.0)
    while " 1 unknown target" not in line:
        line = b.wait_line("tcpf-gcs bridge: vehicles", 5.0)
    assert "vehicles [1, 2, 3, 4, 5]" in line
    assert b.stop() == 0
    assert any(ln.startswith("tcpf-gcs bridge: stopped") for ln in b.all)


# ------------------------------------------------------------------------------ flying


def test_every_command_with_per_vehicle_results(module_fleet: FleetLauncher, capsys: Any) -> None:
    F = module_fleet
    rc, doc = _json(capsys, F, "arm")
    assert rc == 0 and _results(doc) == dict.fromkeys(IDS, "OK")
    rc, doc = _json(capsys, F, "disarm", "--vehicle", "4", "--vehicle", "9")
    assert rc == 1 and _results(doc) == {4: "OK", 9: "UNKNOWN_VEHICLE"} and doc["failed"] == [9]
    _until(capsys, F, lambda s: not s[4]["armed"] and s[5]["armed"], 5.0, "4 disarmed")
    rc, text = _gcs(capsys, F, "arm", "--vehicle", "4")
    assert rc == 0 and "vehicle   4  OK" in text

    rc, doc = _json(capsys, F, "takeoff", "5", "--wait", "--wait-timeout-s", "60")
    assert rc == 0, doc
    assert all(r["status"] == "OK" and r["done"] for r in doc["results"])
    rc, doc = _json(capsys, F, "prepare", "--wait", "--wait-timeout-s", "90")
    assert rc == 0, doc
    st = _status(capsys, F)
    assert all(r["phase"] == "READY" and r["mode"] == "OFFBOARD" for r in st.values())

    rc, doc = _json(capsys, F, "start", "--at", "1.5")
    assert rc == 0 and _results(doc) == dict.fromkeys(IDS, "OK") and doc["t0_utc_ns"] > 0
    rc, doc = _json(capsys, F, "start")  # a different mission time 0: refused
    assert rc == 1 and set(_results(doc).values()) == {"REJECTED"}
    rc, doc = _json(capsys, F, "pace", "1.1")
    assert rc == 0 and doc["at_mission_time_s"] >= 0.0
    assert all("γ̇_d = 1.1" in r["message"] for r in doc["results"])
    st = _until(
        capsys,
        F,
        lambda s: all(r["phase"] == "RUNNING" and r["mission_time_s"] > 1.0 for r in s.values()),
        10.0,
        "running",
    )
    rc, doc = _json(capsys, F, "pace", "1.0", "--at", "0.2")  # in the past
    assert rc == 1 and set(_results(doc).values()) == {"REJECTED"}
    assert all("in the past" in r["message"] for r in doc["results"])
    assert all(r["gamma"] > 0.5 and r["neighbours_used"] for r in st.values())

    rc, text = _gcs(capsys, F, "hold", "--vehicle", "1")
    assert rc == 0 and "vehicle   1  OK" in text
    rc, doc = _json(capsys, F, "rtl", "--vehicle", "2")
    assert rc == 0 and _results(doc) == {2: "OK"}
    rc, doc = _json(capsys, F, "abort", "--vehicle", "3", "--vehicle", "4", "--vehicle", "42")
    assert rc == 1 and _results(doc) == {3: "OK", 4: "OK", 42: "UNKNOWN_VEHICLE"}
    st = _until(
        capsys,
        F,
        lambda s: (
            s[1]["mode"] == "AUTO.LOITER"
            and s[2]["mode"] == "AUTO.RTL"
            and s[3]["mode"] == "AUTO.LAND"
            and s[5]["phase"] == "RUNNING"
        ),
        5.0,
        "handed over",
    )
    assert all(st[v]["phase"] == "HANDED_OVER" for v in (1, 2, 3, 4))
    rc, doc = _json(capsys, F, "land", "--wait", "--wait-timeout-s", "90")
    assert rc == 0, doc
    assert all(r["done"] for r in doc["results"])
    st = _status(capsys, F)
    assert all(r["landed"] == "ON_GROUND" for r in st.values())
