"""The tcpf-sim-vehicle process: shutdown, co-hosting, scenarios, options and errors."""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys

import pytest
from mav_client import MavClient, mavlink
from sim_process import random_plan

from sim_vehicles.vehicle import spawn_point_enu
from tcpf_core.frames import LocalProjection
from tcpf_core.ports import check_free
from tcpf_core.scenario import load_scenario


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_shuts_down_cleanly(start_sim, sig: int) -> None:
    plan = random_plan(1)
    proc = start_sim("--instance", "0", "--port-offset", str(plan.offset))
    c = MavClient(proc.ports.offboard_remote)
    try:
        assert c.wait("ATTITUDE").get_srcSystem() == 1  # streaming (100 Hz: no 1 Hz wait)
    finally:
        c.close()
    assert proc.stop(sig) == 0
    stats = proc.stats()
    assert set(stats) == {1}
    assert stats[1]["messages_out"] > 0
    loop = proc.loop_stats()
    assert loop["steps"] > 0 and loop["vehicles"] == 1
    assert loop["real_time_factor"] > 0
    check_free(plan.udp_ports([0]))  # the sockets were closed


def test_cohosted_vehicles_have_their_own_ports_sysids_and_homes(start_sim) -> None:
    plan = random_plan(3)
    proc = start_sim(  # at 5x: the 1 Hz HEARTBEAT and GPS_GLOBAL_ORIGIN come 5 times a second
        "--instance",
        "0",
        "--count",
        "3",
        "--port-offset",
        str(plan.offset),
        "--speedup",
        "5",
        n_ready=3,
    )
    assert [r.sysid for r in proc.ready] == [1, 2, 3]
    assert [r.ports for r in proc.ready] == [plan.vehicle(i) for i in range(3)]
    lons = []
    for r in proc.ready:
        c = MavClient(r.ports.offboard_remote)
        try:
            assert c.wait_heartbeat().get_srcSystem() == r.sysid
            lons.append(c.wait("GPS_GLOBAL_ORIGIN").longitude)
        finally:
            c.close()
    # Spawned 5 m apart towards the east: the origins differ in longitude.
    assert lons[0] < lons[1] < lons[2]
    assert proc.stop() == 0
    assert set(proc.stats()) == {1, 2, 3}


def test_scenario_sets_sysid_origin_and_spawn_point(start_sim) -> None:
    path = "scenarios/paper_5quad.toml"
    sc = load_scenario(path)
    plan = random_plan(2)
    proc = start_sim("--instance", "1", "--scenario", path, "--port-offset", str(plan.offset))
    assert proc.ready[0].sysid == 2 and proc.ports == plan.vehicle(1)
    c = MavClient(proc.ports.offboard_remote)
    try:
        o = c.wait("GPS_GLOBAL_ORIGIN")
    finally:
        c.close()
    want = LocalProjection(sc.mission.origin.geodetic).enu_to_geodetic(spawn_point_enu(sc, 2))
    assert o.latitude == round(want.lat_deg * 1e7)
    assert o.longitude == round(want.lon_deg * 1e7)
    assert o.altitude == round(want.alt_m * 1000)


def test_param_option_and_a_second_client_on_the_same_link(start_sim) -> None:
    plan = random_plan(1)
    proc = start_sim(  # at 4x: heartbeats every 0.25 s of wall time
        "--instance",
        "0",
        "--port-offset",
        str(plan.offset),
        "--param",
        "MIS_TAKEOFF_ALT=7.5",
        "--speedup",
        "4",
    )
    first = MavClient(proc.ports.offboard_remote)
    second = MavClient(proc.ports.offboard_listen, connect_to=True, sysid=246)
    try:
        first.wait_heartbeat()
        assert second.recv("HEARTBEAT", 0.6) is None  # unknown to the vehicle so far
        second.heartbeat()
        second.wait_heartbeat()  # now a peer of the link: it gets the streams too
        second.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
        v = second.wait("PARAM_VALUE", 5.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT")
        assert v.param_value == 7.5
        assert first.wait("ATTITUDE") is not None
    finally:
        first.close()
        second.close()


def _start_cli(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "sim_vehicles.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _finish(p: subprocess.Popen[str]) -> subprocess.CompletedProcess[str]:
    """Wait for (bounded) and reap a process of :func:`_start_cli`."""
    try:
        out, err = p.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def test_errors_exit_2_with_a_clear_message() -> None:
    plan = random_plan(1)
    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    held.bind(("127.0.0.1", plan.vehicle(0).offboard_listen))
    cases = [  # (arguments, expected in stderr); the processes run side by side
        (("--instance", "0", "--port-offset", str(plan.offset)), "already in use"),
        (("--instance", "0", "--signing-key", "abc"), "64 hexadecimal digits"),
        (("--instance", "9", "--scenario", "scenarios/paper_5quad.toml"), "no vehicle 10"),
        (("--instance", "0", "--param", "NO_SUCH=1"), "NO_SUCH"),
        (("--instance", "254", "--count", "2"), ""),
    ]
    procs: list[subprocess.Popen[str]] = []
    try:
        procs = [_start_cli(*args) for args, _ in cases]
        results = [_finish(p) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        held.close()
    for (args, text), r in zip(cases, results, strict=True):
        assert r.returncode == 2 and text in r.stderr, (args, r.stderr)


def test_signing_key_file(start_sim, tmp_path) -> None:
    key = bytes(range(32))
    f = tmp_path / "key.hex"
    f.write_text(key.hex() + "\n", encoding="ascii")
    plan = random_plan(1)
    proc = start_sim(
        "--instance", "0", "--port-offset", str(plan.offset), "--signing-key-file", str(f)
    )
    assert proc.ready[0].signing
    c = MavClient(proc.ports.offboard_remote, signing_key=key)
    try:
        assert c.wait_heartbeat()._signed
        assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148) == mavlink.MAV_RESULT_ACCEPTED
    finally:
        c.close()


def test_speedup_runs_faster_than_real_time(start_sim) -> None:
    plan = random_plan(1)
    proc = start_sim("--instance", "0", "--port-offset", str(plan.offset), "--speedup", "3")
    c = MavClient(proc.ports.offboard_remote)
    try:
        a = c.wait("ATTITUDE").time_boot_ms
        b = c.wait("ATTITUDE", cond=lambda m: m.time_boot_ms >= a + 1500).time_boot_ms
        assert b >= a + 1500
    finally:
        c.close()
    proc.stop()
    assert math.isclose(proc.loop_stats()["speedup"], 3.0)
