"""A real tcpf-sim-vehicle process over UDP on loopback, driven by pymavlink as PX4 SITL is."""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Iterator

import pytest
from mav_client import MavClient, mavlink
from sim_process import SimProcess, random_plan

from sim_vehicles.px4 import FlightMode, LandedState
from sim_vehicles.vehicle import PX4_SITL_HOME

SPEEDUP = "3"
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED


@pytest.fixture(scope="module")
def idle_vehicle() -> Iterator[tuple[SimProcess, MavClient]]:
    """One vehicle on the ground, shared by the tests that do not fly it."""
    plan = random_plan(1)
    proc = SimProcess(["--instance", "0", "--port-offset", str(plan.offset), "--speedup", SPEEDUP])
    client = MavClient(proc.ports.offboard_remote)
    try:
        client.wait_heartbeat()
        yield proc, client
    finally:
        client.close()
        proc.stop()


@pytest.fixture
def flying(start_sim) -> Iterator[tuple[SimProcess, MavClient]]:
    """A vehicle armed and hovering at the takeoff altitude, in AUTO.LOITER.

    COM_OF_LOSS_T is 3 s (1 s wall at speedup 3) so that a test thread streaming setpoints
    at 20 Hz on a loaded machine does not trip the failsafe by accident.
    """
    plan = random_plan(1)
    proc = start_sim(
        "--instance",
        "0",
        "--port-offset",
        str(plan.offset),
        "--speedup",
        SPEEDUP,
        "--param",
        "COM_OF_LOSS_T=3",
    )
    c = MavClient(proc.ports.offboard_remote)
    try:
        c.wait_heartbeat()
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == ACCEPTED
        c.wait_mode(FlightMode.AUTO_LOITER, timeout_s=30)
        c.wait_altitude(2.5, 0.2)
        yield proc, c
    finally:
        c.close()


def test_telemetry_is_mavlink2_from_sysid_1_with_px4_identity(idle_vehicle) -> None:
    _, c = idle_vehicle
    hb = c.wait_heartbeat()
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 framing
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.custom_mode == FlightMode.AUTO_LOITER
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    types = {
        "SYS_STATUS",
        "ATTITUDE",
        "ATTITUDE_QUATERNION",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
        "GPS_RAW_INT",
        "HOME_POSITION",
        "GPS_GLOBAL_ORIGIN",
        "EXTENDED_SYS_STATE",
        "BATTERY_STATUS",
        "HIGHRES_IMU",
        "SYSTEM_TIME",
    }
    seen: set[str] = set()
    deadline = time.monotonic() + 10.0
    while not types <= seen and time.monotonic() < deadline:
        m = c.recv(list(types), 1.0)
        if m is not None:
            assert m.get_msgbuf()[0] == 0xFD
            seen.add(m.get_type())
    assert types <= seen, types - seen


def _rate_hz(c: MavClient, msg_type: str, n: int = 40) -> float:
    """Mean stream rate in simulation time, from the messages' own time_boot_ms.

    Streams run on the physics grid (2.5 ms), so single intervals are multiples of a step;
    the mean over many is the configured rate.
    """
    stamps = [c.wait(msg_type, 10.0).time_boot_ms for _ in range(n)]
    return 1000.0 * (n - 1) / (stamps[-1] - stamps[0])


def test_stream_rates_are_px4s_and_set_message_interval_changes_them(idle_vehicle) -> None:
    _, c = idle_vehicle
    assert _rate_hz(c, "ATTITUDE") == pytest.approx(100.0, rel=0.05)
    assert _rate_hz(c, "LOCAL_POSITION_NED") == pytest.approx(30.0, rel=0.1)
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, 200_000) == ACCEPTED
    assert _rate_hz(c, "ATTITUDE", 6) == pytest.approx(5.0, rel=0.05)
    c.mav.command_long_send(1, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0, att, 0, 0, 0, 0, 0, 0)
    mi = c.wait("MESSAGE_INTERVAL", 5.0, lambda m: m.message_id == att)
    assert mi.interval_us == 200_000
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, -1) == ACCEPTED
    c.recv("COMMAND_ACK", 0.5)  # drain
    assert c.recv("ATTITUDE", 1.5) is None  # disabled
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0) == ACCEPTED  # default
    assert _rate_hz(c, "ATTITUDE") == pytest.approx(100.0, rel=0.05)
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == FAILED


def test_gcs_link_streams_to_its_own_port_at_gcs_rates(idle_vehicle) -> None:
    proc, _ = idle_vehicle
    gcs = MavClient(proc.ports.gcs_remote)
    try:
        hb = gcs.wait_heartbeat()
        assert hb.get_srcSystem() == 1
        assert _rate_hz(gcs, "ATTITUDE") == pytest.approx(50.0, rel=0.05)
        assert gcs.recv("HIGHRES_IMU", 1.5) is None  # not streamed on a "normal" link
    finally:
        gcs.close()


def test_origin_home_and_position_are_the_spawn_point(idle_vehicle) -> None:
    _, c = idle_vehicle
    o = c.wait("GPS_GLOBAL_ORIGIN")
    h = c.wait("HOME_POSITION")
    g = c.wait("GLOBAL_POSITION_INT")
    for lat, lon in ((o.latitude, o.longitude), (h.latitude, h.longitude), (g.lat, g.lon)):
        assert lat == round(PX4_SITL_HOME.lat_deg * 1e7)
        assert lon == round(PX4_SITL_HOME.lon_deg * 1e7)
    assert o.altitude == h.altitude == round(PX4_SITL_HOME.alt_m * 1000)
    assert (h.x, h.y, h.z) == (0.0, 0.0, 0.0)
    assert abs(g.relative_alt) < 10
    ess = c.wait("EXTENDED_SYS_STATE")
    assert ess.landed_state == LandedState.ON_GROUND
    sys_status = c.wait("SYS_STATUS")
    assert sys_status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    assert sys_status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert c.wait("BATTERY_STATUS").battery_remaining == 100


def test_autopilot_version_and_request_message(idle_vehicle) -> None:
    _, c = idle_vehicle
    assert (
        c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        == ACCEPTED
    )
    av = c.wait("AUTOPILOT_VERSION")
    for bit in (
        mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
        mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
        mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
        mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
    ):
        assert av.capabilities & bit
    assert av.flight_sw_version >> 24 == 1
    assert (
        c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION) == ACCEPTED
    )
    c.wait("HOME_POSITION", 2.0)
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999) == DENIED
    assert c.command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == ACCEPTED


def test_commands_acks_on_the_ground(idle_vehicle) -> None:
    _, c = idle_vehicle
    cmd = mavlink
    assert c.command(cmd.MAV_CMD_DO_DIGICAM_CONTROL) == UNSUPPORTED
    assert c.command(cmd.MAV_CMD_COMPONENT_ARM_DISARM, 3) == UNSUPPORTED
    assert c.command(cmd.MAV_CMD_DO_FLIGHTTERMINATION, 1) == DENIED  # disarmed
    assert c.command(cmd.MAV_CMD_MISSION_START, 0, 0) == DENIED
    assert c.command(cmd.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == DENIED
    assert c.command(cmd.MAV_CMD_DO_REPOSITION, 0, 0, 0, math.nan, 0, 0, 0) == UNSUPPORTED
    assert c.set_mode(1) == TEMP_REJECTED  # MANUAL needs RC
    assert c.set_mode(4, 4) == TEMP_REJECTED  # AUTO.MISSION needs a mission
    assert c.set_mode(42) == UNSUPPORTED
    assert c.set_mode(4, 6) == ACCEPTED  # AUTO.LAND is selectable while disarmed ...
    assert c.command(cmd.MAV_CMD_COMPONENT_ARM_DISARM, 1) == TEMP_REJECTED  # ... not armable
    assert c.set_mode(4, 3) == ACCEPTED
    c.wait_mode(FlightMode.AUTO_LOITER)
    assert c.command(cmd.MAV_CMD_COMPONENT_ARM_DISARM, 0) == ACCEPTED  # already disarmed
    # A command for another system is not answered (and is counted).
    before = c.wait("SYS_STATUS").errors_count3
    assert c.command(cmd.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=7, timeout_s=1.0) is None
    assert c.wait("SYS_STATUS", cond=lambda m: m.errors_count3 > before).errors_count3 == before + 1
    # SET_MODE (the message) is acknowledged as DO_SET_MODE.
    c.mav.set_mode_send(1, cmd.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(FlightMode.POSCTL))
    ack = c.wait("COMMAND_ACK", 5.0, lambda m: m.command == cmd.MAV_CMD_DO_SET_MODE)
    assert ack.result == ACCEPTED and (ack.target_system, ack.target_component) == (245, 190)
    c.wait_mode(FlightMode.POSCTL)
    assert c.set_mode(4, 3) == ACCEPTED


def test_parameters_list_read_set(idle_vehicle) -> None:
    _, c = idle_vehicle
    c.mav.param_request_list_send(1, 1)
    first = c.wait("PARAM_VALUE")
    count = first.param_count
    got = {first.param_index: first}
    while len(got) < count:
        m = c.wait("PARAM_VALUE", 5.0)
        assert m.param_count == count
        got[m.param_index] = m
    names = [got[k].param_id for k in range(count)]
    assert names == sorted(names)
    assert {"MPC_XY_P", "MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "MAV_SYS_ID"} <= set(names)
    sysid = next(m for m in got.values() if m.param_id == "MAV_SYS_ID")
    assert sysid.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1  # bytewise
    c.mav.param_request_read_send(1, 1, b"MPC_XY_P", -1)
    assert c.wait("PARAM_VALUE", 5.0, lambda m: m.param_id == "MPC_XY_P").param_value == 1.5
    k = names.index("COM_OF_LOSS_T")
    c.mav.param_request_read_send(1, 1, b"", k)
    assert c.wait("PARAM_VALUE", 5.0, lambda m: m.param_index == k).param_id == "COM_OF_LOSS_T"
    v = c.param_set("MPC_XY_CRUISE", 7.5)
    assert v.param_value == 7.5
    v = c.param_set("COM_OBL_RC_ACT", 4, int_param=True)
    assert struct.unpack("<i", struct.pack("<f", v.param_value))[0] == 4
    v = c.param_set("MAV_SYS_ID", 9, int_param=True)  # read-only: unchanged value echoed
    assert struct.unpack("<i", struct.pack("<f", v.param_value))[0] == 1
    v = c.param_set("MPC_XY_P", 1e9)  # out of range: refused
    assert v.param_value == 1.5
    c.param_set("COM_OBL_RC_ACT", 0, int_param=True)
    c.param_set("MPC_XY_CRUISE", 5.0)


def test_mission_protocol_is_an_empty_list(idle_vehicle) -> None:
    _, c = idle_vehicle
    c.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    mc = c.wait("MISSION_COUNT")
    assert mc.count == 0 and (mc.target_system, mc.target_component) == (245, 190)
    c.mav.mission_count_send(1, 1, 3, mavlink.MAV_MISSION_TYPE_MISSION)
    assert c.wait("MISSION_ACK").type == mavlink.MAV_MISSION_NO_SPACE
    c.mav.mission_clear_all_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    assert c.wait("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED


def test_timesync_and_system_time(idle_vehicle) -> None:
    _, c = idle_vehicle
    c.mav.timesync_send(0, 123456789)
    ts = c.wait("TIMESYNC", 5.0, lambda m: m.ts1 == 123456789 and m.tc1 != 0)
    assert ts.tc1 > 0
    req = c.wait("TIMESYNC", 5.0, lambda m: m.tc1 == 0)  # the vehicle's own requests
    assert req.ts1 > 0
    st = c.wait("SYSTEM_TIME")
    assert abs(st.time_unix_usec / 1e6 - time.time()) < 5.0
    assert st.time_boot_ms > 0


def test_takeoff_hover_and_land_with_command_int(flying) -> None:
    _proc, c = flying
    hb = c.wait_heartbeat()
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert c.wait("EXTENDED_SYS_STATE").landed_state == LandedState.IN_AIR
    # Hover: hold within 0.1 m over a few seconds.
    alts = [c.wait("LOCAL_POSITION_NED").z for _ in range(60)]
    assert max(abs(z + 2.5) for z in alts) < 0.1
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == TEMP_REJECTED  # in the air
    r = c.command_int(
        mavlink.MAV_CMD_NAV_LAND,
        mavlink.MAV_FRAME_GLOBAL_INT,
        (0, 0, 0, math.nan),
        0x7FFFFFFF,
        0x7FFFFFFF,
        math.nan,
    )
    assert r == ACCEPTED
    c.wait("EXTENDED_SYS_STATE", 10.0, lambda m: m.landed_state == LandedState.LANDING)
    c.wait("EXTENDED_SYS_STATE", 30.0, lambda m: m.landed_state == LandedState.ON_GROUND)
    hb = c.wait("HEARTBEAT", 15.0, lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.custom_mode == FlightMode.AUTO_LOITER


def test_parameter_set_changes_takeoff_altitude(start_sim) -> None:
    plan = random_plan(1)
    # Nothing streams from the test here: 4x simulation time, the takeoff in a quarter.
    proc = start_sim("--instance", "0", "--port-offset", str(plan.offset), "--speedup", "4")
    c = MavClient(proc.ports.offboard_remote)
    try:
        c.wait_heartbeat()
        assert c.param_set("MIS_TAKEOFF_ALT", 4.0).param_value == 4.0
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == ACCEPTED
        c.wait_mode(FlightMode.AUTO_LOITER, timeout_s=30)
        c.wait_altitude(4.0, 0.15, timeout_s=20)
        assert c.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACCEPTED
        c.wait_mode(FlightMode.AUTO_RTL)
    finally:
        c.close()


class Streamer:
    """Streams a setpoint from a thread at ``rate_hz`` (wall clock) until stopped."""

    def __init__(self, client: MavClient, send, rate_hz: float = 20.0) -> None:
        self._send = send
        self._stop = threading.Event()
        self._sent = threading.Event()
        self._period = 1.0 / rate_hz
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.client = client

    def _run(self) -> None:
        while not self._stop.is_set():
            self._send(self.client.mav)
            self._sent.set()
            self._stop.wait(self._period)

    def __enter__(self) -> Streamer:
        """Start streaming; returns once the first setpoint is on the wire (a command sent
        after that reaches the vehicle after it, on the same socket)."""
        self._thread.start()
        assert self._sent.wait(5.0), "the streamer thread did not send"
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def _position_sp(n: float, e: float, d: float):
    mask = 0b110111111000  # position + yaw-rate ignored except position
    return lambda mav: mav.set_position_target_local_ned_send(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0
    )


def test_offboard_refused_without_stream_then_flies_and_fails_safe(flying) -> None:
    _proc, c = flying
    assert c.set_mode(6) == TEMP_REJECTED  # no setpoints yet
    c.wait("STATUSTEXT", 5.0, lambda m: "Offboard" in m.text)
    with Streamer(c, _position_sp(4.0, -2.0, -3.0)):
        c.wait("LOCAL_POSITION_NED", 5.0)  # the stream is running
        assert c.set_mode(6) == ACCEPTED
        c.wait_mode(FlightMode.OFFBOARD)
        c.wait(
            "LOCAL_POSITION_NED",
            20.0,
            lambda m: math.dist((m.x, m.y, m.z), (4.0, -2.0, -3.0)) < 0.1,
        )
    # The client stops streaming: after COM_OF_LOSS_T the vehicle holds where it is.
    c.wait("STATUSTEXT", 10.0, lambda m: "Failsafe" in m.text)
    hb = c.wait("HEARTBEAT", 5.0, lambda m: m.custom_mode == FlightMode.AUTO_LOITER)
    assert hb.system_status == mavlink.MAV_STATE_CRITICAL
    held = [c.wait("LOCAL_POSITION_NED") for _ in range(30)]
    assert all(math.dist((m.x, m.y, m.z), (4.0, -2.0, -3.0)) < 0.3 for m in held)
    assert c.wait_heartbeat().base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # still flying


def test_offboard_velocity_and_attitude_setpoints(flying) -> None:
    _proc, c = flying
    vel_mask = 0b110111000111

    def velocity(mav):
        mav.set_position_target_local_ned_send(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, vel_mask, 0, 0, 0, 0.0, 2.0, 0.0, 0, 0, 0, 0, 0
        )

    with Streamer(c, velocity):
        c.wait("LOCAL_POSITION_NED", 5.0)
        assert c.set_mode(6) == ACCEPTED
        m = c.wait("LOCAL_POSITION_NED", 20.0, lambda m: abs(m.vy - 2.0) < 0.05 and m.y > 3.0)
        assert abs(m.vx) < 0.1 and abs(m.z + 2.5) < 0.3
    hover = 0.52
    q = [math.cos(math.radians(5)), math.sin(math.radians(5)), 0.0, 0.0]  # 10° roll

    def attitude(mav):
        mav.set_attitude_target_send(0, 1, 1, 0b00000111, q, 0, 0, 0, hover)

    with Streamer(c, attitude):
        c.wait("LOCAL_POSITION_NED", 5.0)
        assert c.set_mode(6) == ACCEPTED
        a = c.wait("ATTITUDE", 10.0, lambda m: abs(math.degrees(m.roll) - 10.0) < 0.5)
        assert abs(a.pitch) < 0.02
        assert c.set_mode(4, 3) == ACCEPTED  # back to Hold before the vehicle goes too far
