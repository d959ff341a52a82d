"""The agent's MAVLink link, against real ``tcpf-sim-vehicle`` processes over UDP on loopback.

Pure parts (mode names, command encodings, URLs, keys) are checked directly; the PX4
behaviour against the simulated PX4 (a separate process, real sockets); ArduPilot encodings
and the retry/IN_PROGRESS/reboot logic against :class:`ScriptedArduPilotPeer`, a few lines of
pymavlink in this file that answer as ArduCopter's documentation says it would (it is not
ArduPilot, which cannot run here).
"""

from __future__ import annotations

import hashlib
import math
import os
import random
import select
import socket
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"  # before pymavlink: MAVLink 2
from px4_reference import PX4_OFFBOARD_MESSAGES
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sim_vehicles.vehicle import PX4_SITL_HOME, SimVehicle
from tcpf_core.clock import SimClock, SystemClock
from tcpf_core.frames import FrameMap
from tcpf_core.ports import PortInUseError, PortPlan
from tcpf_core.setpoints import AttitudeTarget, PositionTarget
from tcpf_gcs.agent.link import CommandResult, Flavour, VehicleCommand
from tcpf_gcs.agent.mavlink_link import (
    LinkUrl,
    MavlinkCounters,
    MavlinkLink,
    MavlinkSettings,
    decode_ardupilot_mode,
    decode_px4_mode,
    encode_command,
    load_signing_key,
    offboard_message_names,
    offboard_url,
    parse_signing_key,
    px4_custom_mode,
)

SPEEDUP = "2"
NAN = math.nan
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED


# --------------------------------------------------------------------------- helpers


class Driver:
    """Polls a link (and an optional scripted peer) until a condition holds, with a bound.

    Waits on the link's socket with ``select`` (5 ms at most), i.e. polls at ≥ 100 Hz as an
    agent's runtime does; streams ``self.stream()`` as setpoints at 50 Hz when set.
    """

    def __init__(self, link: MavlinkLink, clock: SystemClock, peer: Any = None) -> None:
        self.link = link
        self.clock = clock
        self.peer = peer
        self.stream: Callable[[], PositionTarget | AttitudeTarget] | None = None
        self._next_sp = 0.0

    def step(self) -> None:
        select.select([self.link], [], [], 0.005)
        if self.peer is not None:
            self.peer.service()
        now = self.clock.monotonic()
        self.link.poll(now)
        if self.stream is not None and now >= self._next_sp:
            self._next_sp = now + 0.02
            self.link.send_setpoint(self.stream(), now)

    def until(self, cond: Callable[[], Any], timeout_s: float, what: str) -> Any:
        end = self.clock.monotonic() + timeout_s
        while self.clock.monotonic() < end:
            self.step()
            value = cond()
            if value:
                return value
        raise AssertionError(
            f"{what}: not within {timeout_s} s; state {self.link.state()}, "
            f"counters {self.link.counters}"
        )

    def command(
        self, command: VehicleCommand, argument: float = NAN, timeout_s: float = 5.0
    ) -> CommandResult:
        ticket = self.link.submit(command, argument)
        self.until(lambda: ticket.done, timeout_s, f"ticket {command.value}")
        assert ticket.result is not None
        return ticket.result

    def connected(self, timeout_s: float = 10.0) -> None:
        """Until state, origin, home and hover thrust are known."""

        def ready() -> bool:
            st = self.link.state()
            return (
                st is not None
                and st.ekf_origin is not None
                and st.home is not None
                and self.link.hover_thrust() is not None
            )

        self.until(ready, timeout_s, "connected")


def altitude_m(link: MavlinkLink) -> float:
    st = link.state()
    assert st is not None
    return -st.position_ned_m[2]


def yaw_rad(link: MavlinkLink) -> float:
    st = link.state()
    assert st is not None
    w, x, y, z = st.q_wxyz
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def sim_args(plan: PortPlan, instance: int, *extra: str) -> list[str]:
    return [
        "--instance",
        str(instance),
        "--port-offset",
        str(plan.offset),
        "--speedup",
        SPEEDUP,
        *extra,
    ]


def frame(msg: Any, sysid: int, compid: int, seq: int = 0) -> bytes:
    """A MAVLink 2 frame of ``msg`` from (sysid, compid)."""
    mav = mavlink.MAVLink(None, sysid, compid)
    mav.seq = seq
    return bytes(msg.pack(mav))


def clean_frame(make: Callable[[int], bytes]) -> bytes:
    """A frame with no magic byte after its first (so a damaged copy is dropped exactly once)."""
    for seq in range(256):
        f = make(seq)
        if b"\xfd" not in f[1:] and b"\xfe" not in f[1:]:
            return f
    raise AssertionError("no clean frame")


def read_tlog(path: Path) -> list[Any]:
    conn = mavutil.mavlink_connection(str(path))
    out = []
    try:
        while (m := conn.recv_match()) is not None:
            if m.get_type() != "BAD_DATA":
                out.append(m)
    finally:
        conn.close()
    return out


# --------------------------------------------------------------------------- pure helpers


def test_px4_mode_names_follow_px4_custom_mode() -> None:
    assert decode_px4_mode(px4_custom_mode(6)) == "OFFBOARD"
    assert decode_px4_mode(px4_custom_mode(3)) == "POSCTL"
    assert decode_px4_mode(px4_custom_mode(3, 1)) == "POSCTL.ORBIT"
    names = {sub: decode_px4_mode(px4_custom_mode(4, sub)) for sub in range(1, 7)}
    assert names == {
        1: "AUTO.READY",
        2: "AUTO.TAKEOFF",
        3: "AUTO.LOITER",
        4: "AUTO.MISSION",
        5: "AUTO.RTL",
        6: "AUTO.LAND",
    }
    assert decode_px4_mode(0x0304_0000) == "AUTO.LOITER"  # the word PX4 SITL sends in Hold
    assert decode_px4_mode(px4_custom_mode(4, 0)) == "PX4(4,0)"
    assert decode_px4_mode(px4_custom_mode(42)) == "PX4(42,0)"


def test_mode_names_are_the_direct_links() -> None:
    from sim_vehicles.px4 import FlightMode
    from tcpf_gcs.lockstep.direct_link import DirectLink

    vehicle = SimVehicle(1)
    link = DirectLink(vehicle)
    seen = set()
    for mode in FlightMode:
        vehicle.set_mode(mode)  # any mode while disarmed
        link.poll(0.0)
        st = link.state()
        assert st is not None
        assert decode_px4_mode(st.custom_mode) == st.mode
        seen.add(st.mode)
    assert {"OFFBOARD", "AUTO.LOITER", "AUTO.TAKEOFF", "AUTO.LAND", "AUTO.RTL", "POSCTL"} <= seen


def test_ardupilot_copter_mode_names() -> None:
    assert decode_ardupilot_mode(4) == "GUIDED"
    assert decode_ardupilot_mode(17) == "BRAKE"
    assert decode_ardupilot_mode(5) == "LOITER"
    assert decode_ardupilot_mode(99) == "ARDUPILOT(99)"


def test_px4_command_encodings() -> None:
    px4 = Flavour.PX4
    (arm,) = encode_command(px4, VehicleCommand.ARM)
    assert (arm.command, arm.params[0]) == (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    (disarm,) = encode_command(px4, VehicleCommand.DISARM)
    assert disarm.params[:2] == (0.0, 0.0)  # never forced
    (takeoff,) = encode_command(px4, VehicleCommand.TAKEOFF, 3.0, home_alt_m=488.0)
    assert takeoff.command == mavlink.MAV_CMD_NAV_TAKEOFF
    assert takeoff.params[6] == 491.0  # AMSL (PX4 navigator: takeoff altitude AMSL)
    assert all(math.isnan(p) for p in takeoff.params[3:6])  # yaw, lat, lon: keep current
    (default,) = encode_command(px4, VehicleCommand.TAKEOFF)
    assert math.isnan(default.params[6])  # PX4's MIS_TAKEOFF_ALT
    (offboard,) = encode_command(px4, VehicleCommand.OFFBOARD)
    assert offboard.command == mavlink.MAV_CMD_DO_SET_MODE
    assert offboard.params[:3] == (1.0, 6.0, 0.0)
    (hold,) = encode_command(px4, VehicleCommand.HOLD)
    assert hold.params[:3] == (1.0, 4.0, 3.0)
    (land,) = encode_command(px4, VehicleCommand.LAND)
    assert land.command == mavlink.MAV_CMD_NAV_LAND
    (rtl,) = encode_command(px4, VehicleCommand.RTL)
    assert rtl.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
    with pytest.raises(ValueError, match="home position"):
        encode_command(px4, VehicleCommand.TAKEOFF, 3.0)
    for bad in (0.0, -1.0, math.inf):
        with pytest.raises(ValueError, match="positive"):
            encode_command(px4, VehicleCommand.TAKEOFF, bad, home_alt_m=0.0)


def test_ardupilot_command_encodings_use_guided_semantics() -> None:
    ap = Flavour.ARDUPILOT
    guided, takeoff = encode_command(ap, VehicleCommand.TAKEOFF, 5.0, custom_mode=0)
    assert guided.command == mavlink.MAV_CMD_DO_SET_MODE and guided.params[:2] == (1.0, 4.0)
    assert takeoff.command == mavlink.MAV_CMD_NAV_TAKEOFF
    assert takeoff.params[6] == 5.0  # above home, not AMSL
    (only,) = encode_command(ap, VehicleCommand.TAKEOFF, 5.0, custom_mode=4)  # already GUIDED
    assert only.command == mavlink.MAV_CMD_NAV_TAKEOFF
    with pytest.raises(ValueError, match="ArduPilot takeoff needs an altitude"):
        encode_command(ap, VehicleCommand.TAKEOFF)
    modes = {
        VehicleCommand.OFFBOARD: 4.0,  # GUIDED
        VehicleCommand.HOLD: 17.0,  # BRAKE (then LOITER, by the link)
        VehicleCommand.LAND: 9.0,
        VehicleCommand.RTL: 6.0,
    }
    for command, number in modes.items():
        (c,) = encode_command(ap, command)
        assert c.command == mavlink.MAV_CMD_DO_SET_MODE and c.params[:2] == (1.0, number)
    (arm,) = encode_command(ap, VehicleCommand.ARM)
    assert arm.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def test_urls_keys_and_settings() -> None:
    assert LinkUrl.parse("udpin://127.0.0.1:14541") == LinkUrl("udpin", "127.0.0.1", 14541)
    assert LinkUrl.parse("udpout://10.0.0.2:14580") == LinkUrl("udpout", "10.0.0.2", 14580)
    assert LinkUrl.parse("udpin:0.0.0.0:14540") == LinkUrl("udpin", "0.0.0.0", 14540)
    assert LinkUrl.parse("udp://:14540") == LinkUrl("udpin", "127.0.0.1", 14540)
    assert str(LinkUrl.parse("udpout:localhost:5")) == "udpout://localhost:5"
    for bad in ("tcp://1.2.3.4:5", "udpin://1.2.3.4", "udpout://h:0", "udpin://h:x", "serial"):
        with pytest.raises(ValueError, match="MAVLink link URL"):
            LinkUrl.parse(bad)
    assert offboard_url(PortPlan(offset=7).vehicle(2)) == "udpin://127.0.0.1:14549"
    key = bytes(range(32))
    assert parse_signing_key(key.hex().upper() + "\n") == key
    with pytest.raises(ValueError, match="32 bytes"):
        parse_signing_key("abcd")
    with pytest.raises(ValueError, match="hexadecimal"):
        parse_signing_key("zz" * 32)
    with pytest.raises(ValueError, match="cannot read"):
        load_signing_key("/nonexistent/key.hex")
    with pytest.raises(ValueError, match="32 bytes"):
        MavlinkSettings(signing_key=b"short")
    with pytest.raises(ValueError, match="command_timeout_s"):
        MavlinkSettings(command_timeout_s=0.0)
    assert offboard_message_names() <= PX4_OFFBOARD_MESSAGES


# --------------------------------------------------------------------------- no vehicle


def test_without_a_vehicle_commands_fail_at_once_and_bad_setpoints_are_refused() -> None:
    clock = SystemClock()
    with MavlinkLink("udpin://127.0.0.1:0", 3, clock=clock) as link:
        ticket = link.submit(VehicleCommand.ARM)
        link.poll(clock.monotonic())
        assert ticket.done and ticket.result is not None
        assert not ticket.result.ok and ticket.result.mav_result is None
        assert "vehicle 3" in ticket.result.message and "HEARTBEAT" in ticket.result.message
        assert link.state() is None and not link.link_ok(clock.monotonic())
        assert link.remote_address is None
        now = clock.monotonic()
        link.send_setpoint(PositionTarget(position_ned_m=(0.0, NAN, 0.0)), now)
        link.send_setpoint(PositionTarget(velocity_ned_m_s=(math.inf, 0.0, 0.0)), now)
        link.send_setpoint(AttitudeTarget(thrust=1.5, body_rates_rad_s=(0.0, 0.0, 0.0)), now)
        link.send_setpoint(AttitudeTarget(thrust=0.5, q_wxyz=(NAN, 0.0, 0.0, 0.0)), now)
        link.send_setpoint(PositionTarget(position_ned_m=(0.0, 0.0, -1.0)), now)  # finite
        c = link.counters
        assert c.setpoints_refused == 4
        assert c.setpoints_sent == 0 and c.tx_no_remote == 1  # nowhere to send it yet
        host, port = link.local_address
        assert host == "127.0.0.1"
        with pytest.raises(PortInUseError):
            MavlinkLink(f"udpin://127.0.0.1:{port}", 3, clock=clock)


_INT_RANGES = {
    "uint8_t": (0, 2**8),
    "int8_t": (-(2**7), 2**7),
    "uint16_t": (0, 2**16),
    "int16_t": (-(2**15), 2**15),
    "uint32_t": (0, 2**32),
    "int32_t": (-(2**31), 2**31),
    "uint64_t": (0, 2**64),
    "int64_t": (-(2**63), 2**63),
}
_FLOATS = (NAN, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 1e-40)


def random_message(rng: random.Random, cls: Any) -> Any:
    """An instance of pymavlink message class ``cls`` with hostile field values."""

    def value(ftype: str) -> Any:
        if ftype in ("float", "double"):
            return rng.choice(_FLOATS) if rng.random() < 0.5 else rng.uniform(-1e4, 1e4)
        lo, hi = _INT_RANGES[ftype]
        return rng.choice((lo, hi - 1, 0, 1, -1 if lo < 0 else 2, rng.randrange(lo, hi)))

    lengths = dict(zip(cls.ordered_fieldnames, cls.lengths, strict=True))
    args: list[Any] = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths[name]
        if ftype == "char":  # every char field used here holds at least 16
            args.append(bytes(rng.randrange(1, 256) for _ in range(rng.randint(0, 16))))
        elif n > 1:
            args.append([value(ftype) for _ in range(n)])
        else:
            args.append(value(ftype))
    return cls(*args)


def test_hostile_field_values_from_the_vehicle_never_break_the_link() -> None:
    """Well-formed frames of the vehicle's system with NaN, infinities and extreme integers."""
    rng = random.Random(3)
    clock = SystemClock()
    classes = [
        mavlink.MAVLink_heartbeat_message,
        mavlink.MAVLink_local_position_ned_message,
        mavlink.MAVLink_attitude_quaternion_message,
        mavlink.MAVLink_attitude_message,
        mavlink.MAVLink_extended_sys_state_message,
        mavlink.MAVLink_sys_status_message,
        mavlink.MAVLink_battery_status_message,
        mavlink.MAVLink_gps_global_origin_message,
        mavlink.MAVLink_home_position_message,
        mavlink.MAVLink_command_ack_message,
        mavlink.MAVLink_param_value_message,
        mavlink.MAVLink_statustext_message,
    ]
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.bind(("127.0.0.1", 0))
    with MavlinkLink("udpin://127.0.0.1:0", 4, clock=clock) as link:
        mav = mavlink.MAVLink(None, 4, 1)
        sent = 0
        # a valid PX4 identity first, so that every handler runs on what follows
        sender.sendto(bytes(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(mav)),
                      link.local_address)  # fmt: skip
        sent += 1

        def check_state() -> None:
            st = link.state()
            if st is None:
                return
            assert all(math.isfinite(v) for v in (*st.position_ned_m, *st.velocity_ned_m_s))
            assert abs(math.hypot(*st.q_wxyz) - 1.0) < 1e-9
            assert 0 <= st.landed_state <= 4
            assert math.isnan(st.battery_pct) or 0.0 <= st.battery_pct <= 100.0
            for g in (st.ekf_origin, st.home):
                assert g is None or (abs(g.lat_deg) <= 90.0 and abs(g.lon_deg) <= 180.0)
            hover = link.hover_thrust()
            assert hover is None or 0.0 < hover < 1.0

        for k in range(1500):
            mav.seq = k % 256
            try:
                data = bytes(random_message(rng, rng.choice(classes)).pack(mav))
            except (struct.error, OverflowError, ValueError):
                continue  # pymavlink itself cannot pack this value
            sender.sendto(data, link.local_address)
            sent += 1
            if k % 50 == 0:
                link.submit(rng.choice(list(VehicleCommand)), rng.choice((NAN, 3.0, -1.0)))
            select.select([link], [], [], 0.01)
            link.poll(clock.monotonic())
            check_state()
        end = clock.monotonic() + 5.0
        while link.counters.rx_datagrams < sent and clock.monotonic() < end:
            select.select([link], [], [], 0.01)
            link.poll(clock.monotonic())
        sender.close()
        c = link.counters
        assert c.rx_datagrams == sent and c.handler_errors == 0
        assert c.invalid_telemetry > 0 and c.rx_frames == sent
        assert link.state() is not None  # some positions were finite
        check_state()


# --------------------------------------------------------------------------- PX4: a sim process


@pytest.fixture(scope="class")
def idle(start_shared_sim, shared_port_plan) -> Iterator[tuple[Any, MavlinkLink, Driver]]:
    """Instance 1 (sysid 2, spawned 5 m east of the PX4 SITL home) on the ground, connected."""
    plan = shared_port_plan
    proc = start_shared_sim(*sim_args(plan, 1))
    clock = SystemClock()
    link = MavlinkLink(offboard_url(plan.vehicle(1)), 2, clock=clock)
    drv = Driver(link, clock)
    try:
        drv.connected()
        yield proc, link, drv
    finally:
        link.close()


class TestIdleVehicle:
    """One vehicle on the ground, shared by the tests that do not fly it."""

    def test_connects_identifies_px4_and_fills_the_state(self, idle) -> None:
        _, link, drv = idle
        assert link.identified and link.flavour is Flavour.PX4
        assert link.autopilot_type == mavlink.MAV_AUTOPILOT_PX4
        st = link.state()
        assert st is not None
        assert not st.armed and st.mode == "AUTO.LOITER" and not st.in_offboard
        assert st.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        assert st.battery_pct == pytest.approx(100.0, abs=1.0)
        assert math.dist(st.position_ned_m, (0.0, 0.0, 0.0)) < 0.05
        assert abs(math.hypot(*st.q_wxyz) - 1.0) < 1e-4
        assert link.hover_thrust() == pytest.approx(SimVehicle(2).get_param("MPC_THR_HOVER"), 1e-6)
        # the vehicle's own origin: through it, LOCAL_NED lands at the spawn point of the scenario
        assert st.ekf_origin is not None and st.home is not None
        assert st.ekf_origin.alt_m == pytest.approx(PX4_SITL_HOME.alt_m, abs=1e-3)
        fm = link.frame_map(PX4_SITL_HOME)
        assert isinstance(fm, FrameMap)
        enu = fm.point_to_enu(st.position_ned_m)
        assert math.dist(enu, (5.0, 0.0, 0.0)) < 0.05
        assert link.link_ok(drv.clock.monotonic())
        assert link.counters.dropped == 0 and link.counters.handler_errors == 0

    def test_fuzzed_datagrams_are_dropped_and_counted_and_the_link_keeps_working(
        self, idle
    ) -> None:
        _, link, drv = idle
        rng = random.Random(5)
        vid = link.vehicle_id
        before = link.counters
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        fuzzer_port = sock.getsockname()[1]
        hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
        pos = mavlink.MAVLink_local_position_ned_message(1, 0.0, 0.0, -50.0, 0.0, 0.0, 0.0)
        sent = 0

        def send(data: bytes) -> None:
            nonlocal sent
            sock.sendto(data, link.local_address)
            sent += 1

        try:
            no_magic = [b for b in range(256) if b not in (0xFD, 0xFE)]
            for _ in range(20):  # garbage without a magic byte: one malformed run each
                send(bytes(rng.choice(no_magic) for _ in range(rng.randint(1, 200))))
            good = clean_frame(lambda s: frame(pos, vid, 1, s))
            for cut in (5, 11, len(good) - 1):  # truncated frames of the vehicle
                send(good[:cut])
            damaged = bytearray(good)
            damaged[-1] ^= 0xFF  # bad CRC
            send(bytes(damaged))
            send(clean_frame(lambda s: frame(hb, 42, 1, s)))  # another system
            send(clean_frame(lambda s: frame(pos, vid, link.component_id, s)))  # our own echo
            unknown = bytearray(clean_frame(lambda s: frame(pos, vid, 1, s)))
            unknown[7:10] = (0xABCDE).to_bytes(3, "little")  # a message id outside common
            send(bytes(unknown))
            bad_flags = bytearray(good)
            bad_flags[2] = 0x02  # an incompatibility flag nobody defines
            send(bytes(bad_flags))
            for _ in range(200):  # anything at all, magic bytes included
                send(bytes(rng.randrange(256) for _ in range(rng.randint(1, 300))))
            drv.until(
                lambda: link.counters.rx_datagrams - before.rx_datagrams >= sent, 5.0, "fuzz in"
            )
        finally:
            sock.close()
        after = link.counters
        assert after.malformed - before.malformed >= 21
        assert after.truncated - before.truncated >= 3
        assert after.bad_crc - before.bad_crc >= 1
        assert after.foreign_system - before.foreign_system >= 2
        assert after.unknown_message - before.unknown_message >= 1
        assert after.dropped - before.dropped >= sent  # each datagram dropped at least once
        assert after.handler_errors == 0
        st = link.state()
        assert st is not None and st.position_ned_m[2] > -1.0  # the spoof from nowhere was dropped
        assert link.remote_address is not None and link.remote_address[1] != fuzzer_port
        # and the link still works: fresh telemetry, a command acknowledged
        t = drv.clock.monotonic()
        drv.until(lambda: link.state().received_s > t, 2.0, "telemetry after the fuzz")
        result = drv.command(VehicleCommand.HOLD)
        assert result.ok, result.message

    def test_raw_frames_reach_callbacks_and_injected_frames_reach_the_vehicle(self, idle) -> None:
        _, link, drv = idle
        seen: list[bytes] = []
        remove = link.on_frame(seen.append)
        before = link.counters
        try:
            drv.until(lambda: len(seen) >= 50, 5.0, "frames to the callback")
            decoder = mavlink.MAVLink(None, 0, 0)
            for raw in seen[:50]:
                m = decoder.decode(bytearray(raw))  # each one a whole, valid frame, as received
                assert m.get_srcSystem() == link.vehicle_id
            # a ground station (sysid 255, compid 190) asks for AUTOPILOT_VERSION through the link
            gcs = mavlink.MAVLink(None, 255, 190)
            request = mavlink.MAVLink_command_long_message(
                link.vehicle_id, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0,
            )  # fmt: skip
            link.inject(bytes(request.pack(gcs)))
            link.inject(b"")  # refused

            def answered() -> bool:
                names = [decoder.decode(bytearray(raw)) for raw in seen[50:]]
                acks = [m for m in names if m.get_type() == "COMMAND_ACK"]
                version = [m for m in names if m.get_type() == "AUTOPILOT_VERSION"]
                return any(
                    a.target_system == 255 and a.target_component == 190 for a in acks
                ) and bool(version)

            drv.until(answered, 5.0, "the vehicle's answer to the injected request")
        finally:
            remove()
        after = link.counters
        assert after.injected_frames - before.injected_frames == 1
        assert after.injected_refused - before.injected_refused == 1
        assert after.acks_unmatched == before.acks_unmatched  # the GCS's ACK is not ours
        n = len(seen)
        drv.until(lambda: link.counters.rx_frames > after.rx_frames, 2.0, "more frames")
        assert len(seen) == n  # unregistered


def test_a_mission_flown_through_the_link(start_sim, port_plan, tmp_path) -> None:
    """Every command with its ticket result, position and body-rate streaming, tlog, PX4 set.

    The vehicle climbs and lands at 3 m/s after a 0.5 s takeoff ramp instead of PX4's 1.5 and
    0.7 m/s after 3 s (parameters within PX4's ranges): the link sees the same commands, modes
    and streams, in less time.
    """
    fast = ("MPC_TKO_SPEED=3.0", "MPC_TKO_RAMP_T=0.5", "MPC_LAND_SPEED=3.0")
    start_sim(*sim_args(port_plan, 0, *(a for p in fast for a in ("--param", p))))
    clock = SystemClock()
    tlog = tmp_path / "mavlink.tlog"
    link = MavlinkLink(
        offboard_url(port_plan.vehicle(0)), 1, clock=clock, settings=MavlinkSettings(tlog_path=tlog)
    )
    drv = Driver(link, clock)
    try:
        drv.connected()
        r = drv.command(VehicleCommand.ARM)
        assert r.ok and r.mav_result == mavlink.MAV_RESULT_ACCEPTED
        assert r.message == "vehicle 1: arm accepted"
        assert drv.command(VehicleCommand.TAKEOFF, 3.0).ok
        drv.until(lambda: link.state().mode == "AUTO.TAKEOFF", 2.0, "AUTO.TAKEOFF")
        drv.until(
            lambda: link.state().mode == "AUTO.LOITER" and abs(altitude_m(link) - 3.0) < 0.3,
            30.0,
            "hover at 3 m",
        )
        assert link.state().armed and link.state().landed_state == 2  # in air
        r = drv.command(VehicleCommand.DISARM)
        assert not r.ok and r.mav_result == TEMPORARILY_REJECTED, r.message
        assert "vehicle 1" in r.message and "TEMPORARILY_REJECTED" in r.message
        r = drv.command(VehicleCommand.OFFBOARD)
        assert not r.ok and r.mav_result == TEMPORARILY_REJECTED  # no setpoint stream yet

        # position setpoints: streamed first, then OFFBOARD is accepted and the vehicle flies
        target = (4.0, -2.0, -4.0)
        drv.stream = lambda: PositionTarget(position_ned_m=target, yaw_rad=0.0)
        drv.until(lambda: link.counters.setpoints_sent >= 25, 3.0, "setpoints streamed")
        r = drv.command(VehicleCommand.OFFBOARD)
        assert r.ok, r.message
        drv.until(lambda: link.state().in_offboard, 2.0, "OFFBOARD")
        assert link.state().mode == "OFFBOARD"
        drv.until(
            lambda: math.dist(link.state().position_ned_m, target) < 0.2, 30.0, "at the target"
        )

        # body rates + hover thrust: the vehicle yaws at the commanded rate, level
        hover = link.hover_thrust()
        assert hover is not None
        yaw0 = yaw_rad(link)
        drv.stream = lambda: AttitudeTarget(thrust=hover, body_rates_rad_s=(0.0, 0.0, 0.8))
        drv.until(lambda: abs(math.remainder(yaw_rad(link) - yaw0, math.tau)) > 0.8, 10.0, "yawed")
        assert link.state().in_offboard
        assert math.dist(link.state().position_ned_m, target) < 2.0

        drv.stream = None
        assert drv.command(VehicleCommand.HOLD).ok
        drv.until(lambda: link.state().mode == "AUTO.LOITER", 2.0, "Hold")
        assert drv.command(VehicleCommand.RTL).ok
        drv.until(lambda: link.state().mode == "AUTO.RTL", 2.0, "Return")
        assert drv.command(VehicleCommand.LAND).ok
        drv.until(lambda: link.state().mode == "AUTO.LAND", 2.0, "Land")
        drv.until(lambda: link.state().landed_state == 1, 40.0, "landed")
        r = drv.command(VehicleCommand.DISARM)
        assert r.ok, r.message
        drv.until(lambda: not link.state().armed, 5.0, "disarmed")
        c = link.counters
        assert c.dropped == 0 and c.command_timeouts == 0 and c.handler_errors == 0
        assert c.setpoints_refused == 0
    finally:
        link.close()

    msgs = read_tlog(tlog)
    ours = [m for m in msgs if m.get_srcSystem() == 1 and m.get_srcComponent() == 191]
    theirs = [m for m in msgs if m.get_srcComponent() == 1]
    assert len(ours) == c.tx_frames and len(theirs) == c.rx_frames
    sent_names = {m.get_type() for m in ours}
    assert sent_names <= PX4_OFFBOARD_MESSAGES, sent_names - PX4_OFFBOARD_MESSAGES
    assert {"SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET", "HEARTBEAT"} <= sent_names
    commands = {m.command for m in ours if m.get_type() == "COMMAND_LONG"}
    assert mavlink.MAV_CMD_SET_MESSAGE_INTERVAL in commands
    interval_acks = [
        m
        for m in theirs
        if m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    ]
    assert interval_acks and all(a.result == mavlink.MAV_RESULT_ACCEPTED for a in interval_acks)
    stamps = [m._timestamp for m in msgs]
    assert stamps == sorted(stamps) and abs(stamps[-1] - clock.wall_ns() / 1e9) < 60.0


def test_signing_accepted_with_the_key_and_rejected_without(start_sim, port_plan, tmp_path):
    key = bytes(random.Random(11).randrange(256) for _ in range(32))
    key_file = tmp_path / "key.hex"
    key_file.write_text(key.hex() + "\n")
    proc = start_sim(*sim_args(port_plan, 0, "--signing-key-file", str(key_file)))
    url = offboard_url(port_plan.vehicle(0))
    clock = SystemClock()

    # with the key: identified, commands accepted, every frame it sends is signed with it
    tlog = tmp_path / "signed.tlog"
    settings = MavlinkSettings(signing_key=load_signing_key(key_file), tlog_path=tlog)
    with MavlinkLink(url, 1, clock=clock, settings=settings) as link:
        drv = Driver(link, clock)
        seen: list[bytes] = []
        link.on_frame(seen.append)
        drv.connected()
        r = drv.command(VehicleCommand.DISARM)  # on the ground: accepted
        assert r.ok, r.message
        assert link.counters.dropped == 0
        # a replayed frame of the vehicle is refused
        before = link.counters.bad_signature
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.sendto(seen[0], link.local_address)
            drv.until(lambda: link.counters.bad_signature > before, 2.0, "replay refused")
        finally:
            sock.close()
    raw = tlog.read_bytes()
    own = []
    i = 0
    while i < len(raw):
        i += 8
        flen = 12 + raw[i + 1] + (13 if raw[i + 2] & 1 else 0)
        f = raw[i : i + flen]
        i += flen
        if f[5:7] == bytes((1, 191)):
            own.append(f)
    assert own and all(f[2] & 1 for f in own)  # MAVLINK_IFLAG_SIGNED
    assert all(hashlib.sha256(key + f[:-6]).digest()[:6] == f[-6:] for f in own)
    assert all(f[-13] == 0 for f in own)  # link id

    # without a key: the vehicle drops its unsigned frames, so commands time out
    with MavlinkLink(url, 1, clock=clock) as link:
        drv = Driver(link, clock)
        drv.until(lambda: link.identified, 5.0, "identified (signed frames are readable)")
        r = drv.command(VehicleCommand.DISARM)
        assert not r.ok and r.mav_result is None
        assert r.message == "vehicle 1: disarm failed: no COMMAND_ACK after 3 attempts (1.2 s)"
        assert link.counters.command_timeouts >= 1

    # with the wrong key: every frame of the vehicle refused
    wrong = MavlinkSettings(signing_key=bytes(32))
    with MavlinkLink(url, 1, clock=clock, settings=wrong) as link:
        drv = Driver(link, clock)
        drv.until(lambda: link.counters.bad_signature >= 20, 5.0, "bad signatures counted")
        assert link.state() is None and not link.identified and link.counters.rx_frames == 0

    assert proc.stop() == 0
    stats = proc.stats()[1]  # vehicle 1's endpoint counters
    assert stats["unsigned_rejected"] >= 3  # the three transmissions of the unsigned DISARM


def test_link_loss_and_vehicle_restart_are_detected_and_recovered(
    start_sim, port_plan, tmp_path
) -> None:
    proc = start_sim(*sim_args(port_plan, 0))
    clock = SystemClock()
    tlog = tmp_path / "loss.tlog"
    url = offboard_url(port_plan.vehicle(0))
    with MavlinkLink(url, 1, clock=clock, settings=MavlinkSettings(tlog_path=tlog)) as link:
        drv = Driver(link, clock)
        drv.connected()

        proc.suspend()
        try:
            drv.until(lambda: not link.link_ok(clock.monotonic(), 1.0), 5.0, "link loss seen")
            assert link.state() is not None  # the last state is kept
        finally:
            proc.resume()
        drv.until(lambda: link.link_ok(clock.monotonic(), 1.0), 5.0, "link back")
        assert link.counters.reconnects == 1 and link.counters.reboots == 0

        # the vehicle restarts on the same ports: time_boot_ms goes back, origin asked again
        drv.until(lambda: link.vehicle_time_boot_s > 3.0, 10.0, "3 s of vehicle time")
        assert proc.stop() == 0
        start_sim(*sim_args(port_plan, 0))
        drv.until(lambda: link.counters.reboots == 1, 10.0, "reboot detected")
        drv.connected()
        assert link.vehicle_time_boot_s < 3.0
        assert link.link_ok(clock.monotonic())
        assert link.counters.handler_errors == 0
    # the connect sequence ran at connect, after the loss and after the restart
    first_tries = [
        m
        for m in read_tlog(tlog)
        if m.get_type() == "COMMAND_LONG"
        and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        and m.param1 == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
        and m.confirmation == 0
    ]
    assert len(first_tries) >= 3


# --------------------------------------------------------------------------- ArduPilot semantics


class ScriptedArduPilotPeer:
    """A UDP peer answering as ArduCopter documents: HEARTBEAT with ArduPilot's autopilot type
    and copter mode numbers, ACKs, GPS_GLOBAL_ORIGIN/HOME_POSITION on request, MOT_THST_HOVER.

    A test double for what cannot run here (ArduPilot itself); ``script`` decides per received
    command whether to ignore it, answer IN_PROGRESS first, or refuse it.
    """

    def __init__(self, sysid: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, sysid, 1)
        self.decoder = mavlink.MAVLink(None, 0, 0)
        self.custom_mode = 0  # STABILIZE
        self.armed = False
        self._boot_t0 = time.monotonic() - 100.0  # up for 100 s
        self._next_telemetry = 0.0
        self._next_heartbeat = 0.0
        self.link_addr: tuple[str, int] | None = None
        self.commands: list[Any] = []
        self.ignore: dict[int, int] = {}  # command id -> transmissions to ignore
        self.in_progress: set[int] = set()
        self.refuse: set[int] = set()

    def reboot(self, up_for_s: float = 0.0) -> None:
        """Restart the vehicle clock (as if it had booted ``up_for_s`` ago)."""
        self._boot_t0 = time.monotonic() - up_for_s

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: Any) -> None:
        if self.link_addr is not None:
            self.sock.sendto(bytes(msg.pack(self.mav)), self.link_addr)
            self.mav.seq = (self.mav.seq + 1) % 256

    def service(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            self.link_addr = addr
            for m in self.decoder.parse_buffer(data) or []:
                self.handle(m)
        now = time.monotonic()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 0.2
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (128 if self.armed else 0)
            self.send(mavlink.MAVLink_heartbeat_message(2, 3, base, self.custom_mode, 4, 3))
        if now >= self._next_telemetry:
            self._next_telemetry = now + 0.02
            boot_ms = int((now - self._boot_t0) * 1000)
            self.send(mavlink.MAVLink_local_position_ned_message(boot_ms, 1.0, 2.0, -3.0, 0, 0, 0))

    def handle(self, m: Any) -> None:
        t = m.get_type()
        if t == "PARAM_REQUEST_READ" and m.param_id == "MOT_THST_HOVER":
            self.send(mavlink.MAVLink_param_value_message(b"MOT_THST_HOVER", 0.35, 9, 1, 0))
        if t != "COMMAND_LONG":
            return
        self.commands.append(m)
        if self.ignore.get(m.command, 0) > 0:
            self.ignore[m.command] -= 1
            return
        src = (m.get_srcSystem(), m.get_srcComponent())
        if m.command in self.in_progress:
            self.in_progress.discard(m.command)
            self.send(mavlink.MAVLink_command_ack_message(m.command, 5, 50, 0, *src))
        # an ACK for another station, same command id: must not complete the link's ticket
        self.send(mavlink.MAVLink_command_ack_message(m.command, 4, 0, 0, 255, 190))
        if m.command in self.refuse:
            self.send(mavlink.MAVLink_command_ack_message(m.command, 2, 0, 0, *src))
            return
        if m.command == mavlink.MAV_CMD_DO_SET_MODE:
            self.custom_mode = int(m.param2)
        elif m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = m.param1 == 1.0
        elif m.command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            if int(m.param1) == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
                self.send(mavlink.MAVLink_gps_global_origin_message(-353632620, 1491652370, 584000))
            elif int(m.param1) == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
                self.send(
                    mavlink.MAVLink_home_position_message(
                        -353632620, 1491652370, 584000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
                    )
                )
        self.send(mavlink.MAVLink_command_ack_message(m.command, 0, 0, 0, *src))


@pytest.fixture
def ardupilot() -> Iterator[tuple[ScriptedArduPilotPeer, MavlinkLink, Driver]]:
    peer = ScriptedArduPilotPeer(sysid=7)
    clock = SystemClock()
    link = MavlinkLink(f"udpout://127.0.0.1:{peer.port}", 7, clock=clock)
    try:
        yield peer, link, Driver(link, clock, peer)
    finally:
        link.close()
        peer.close()


def test_ardupilot_is_identified_and_flown_with_guided_semantics(ardupilot) -> None:
    peer, link, drv = ardupilot
    drv.connected(5.0)  # udpout: the peer learnt the link from its HEARTBEAT
    assert link.flavour is Flavour.ARDUPILOT and link.state().mode == "STABILIZE"
    assert link.hover_thrust() == pytest.approx(0.35)
    assert link.state().ekf_origin.lat_deg == pytest.approx(-35.363262)
    assert drv.command(VehicleCommand.ARM).ok
    drv.until(lambda: link.state().armed, 2.0, "armed")
    n = len(peer.commands)
    r = drv.command(VehicleCommand.TAKEOFF, 5.0)
    assert r.ok, r.message
    flight = (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_NAV_TAKEOFF)
    steps = [(m.command, m.param2, m.param7) for m in peer.commands[n:] if m.command in flight]
    assert steps == [
        (mavlink.MAV_CMD_DO_SET_MODE, 4.0, 0.0),
        (mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 5.0),
    ]
    drv.until(lambda: link.state().in_offboard and link.state().mode == "GUIDED", 2.0, "GUIDED")
    assert drv.command(VehicleCommand.OFFBOARD).ok  # GUIDED again
    assert drv.command(VehicleCommand.HOLD).ok
    # BRAKE, then (stopped) LOITER from the link itself
    drv.until(lambda: link.state().mode == "LOITER", 3.0, "BRAKE then LOITER")
    modes = [m.param2 for m in peer.commands if m.command == mavlink.MAV_CMD_DO_SET_MODE]
    assert modes[-2:] == [17.0, 5.0]
    assert drv.command(VehicleCommand.LAND).ok
    drv.until(lambda: link.state().mode == "LAND", 2.0, "LAND")
    assert drv.command(VehicleCommand.RTL).ok
    drv.until(lambda: link.state().mode == "RTL", 2.0, "RTL")
    peer.refuse.add(mavlink.MAV_CMD_NAV_TAKEOFF)
    r = drv.command(VehicleCommand.TAKEOFF, 5.0)  # leaves RTL for GUIDED, then is refused
    assert not r.ok and r.mav_result == mavlink.MAV_RESULT_DENIED
    assert r.message == "vehicle 7: takeoff DENIED at takeoff"
    r = drv.command(VehicleCommand.TAKEOFF)
    assert not r.ok and "needs an altitude" in r.message
    assert link.counters.acks_unmatched == 0


def test_retries_in_progress_and_timeouts(ardupilot) -> None:
    peer, link, drv = ardupilot
    drv.connected(5.0)
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    peer.ignore[arm] = 2  # the first two transmissions are lost
    n = len(peer.commands)
    assert drv.command(VehicleCommand.ARM).ok
    assert [m.confirmation for m in peer.commands[n:] if m.command == arm] == [0, 1, 2]
    assert link.counters.command_retries >= 2
    peer.in_progress.add(arm)
    n = len(peer.commands)
    assert drv.command(VehicleCommand.DISARM).ok  # IN_PROGRESS, then ACCEPTED
    assert len([m for m in peer.commands[n:] if m.command == arm]) == 1
    peer.ignore[arm] = 3
    timeouts = link.counters.command_timeouts
    r = drv.command(VehicleCommand.ARM)
    assert not r.ok and r.mav_result is None
    assert r.message == "vehicle 7: arm failed: no COMMAND_ACK after 3 attempts (1.2 s)"
    assert link.counters.command_timeouts == timeouts + 1


def test_reboot_clears_and_re_requests_the_origin(ardupilot) -> None:
    peer, link, drv = ardupilot
    drv.connected(5.0)
    requests = len([m for m in peer.commands if m.command == mavlink.MAV_CMD_REQUEST_MESSAGE])
    peer.reboot()
    drv.until(lambda: link.counters.reboots == 1, 2.0, "reboot")
    drv.connected(5.0)
    again = [m for m in peer.commands if m.command == mavlink.MAV_CMD_REQUEST_MESSAGE]
    assert len(again) >= requests + 2
    assert link.counters.reboots == 1


def test_a_restart_after_a_short_uptime_is_a_reboot(ardupilot) -> None:
    # Up for 1 s only: time_boot_ms steps back by less than reboot_backstep_s (2 s), but the
    # samples lag the vehicle clock the link tracks by the old uptime.
    peer, link, drv = ardupilot
    peer.reboot(up_for_s=1.0)
    drv.until(
        lambda: link.vehicle_time_boot_s is not None and link.vehicle_time_boot_s < 1.2,
        2.0,
        "new boot seen",
    )
    drv.connected(5.0)
    assert link.counters.reboots == 0
    up_s = link.vehicle_time_boot_s
    assert up_s is not None and up_s < link.settings.reboot_backstep_s
    peer.reboot()
    drv.until(lambda: link.counters.reboots == 1, 2.0, "reboot")
    drv.connected(5.0)
    drv.until(
        lambda: link.state() is not None and link.state().position_time_s is not None,
        2.0,
        "position",
    )
    st = link.state()
    assert st is not None
    # Positions read as fresh again (the offset was re-estimated on the new boot).
    assert drv.clock.monotonic() - st.position_time_s < 0.25
    assert link.counters.reboots == 1


def test_a_slow_vehicle_clock_does_not_age_its_positions() -> None:
    # Half a simulated hour of a vehicle whose clock runs 100 ppm slow, one sample a second: a
    # least-delay offset that never forgets would date the last position 0.18 s in the past.
    clock = SimClock()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
        peer.bind(("127.0.0.1", 0))
        peer.settimeout(5.0)
        with MavlinkLink(f"udpout://127.0.0.1:{peer.getsockname()[1]}", 7, clock=clock) as link:
            link.poll(0.0)  # its HEARTBEAT tells the peer where the link is
            _, addr = peer.recvfrom(65535)
            mav = mavlink.MAVLink(None, 7, 1)
            hb = mavlink.MAVLink_heartbeat_message(2, mavlink.MAV_AUTOPILOT_PX4, 1, 0, 4, 3)
            for k in range(1800):
                clock.t_s = float(k)
                boot_ms = int(k * (1.0 - 100e-6) * 1000)
                pos = mavlink.MAVLink_local_position_ned_message(boot_ms, 1.0, 2.0, -3.0, 0, 0, 0)
                peer.sendto(bytes(hb.pack(mav)) + bytes(pos.pack(mav)), addr)
                assert select.select([link], [], [], 5.0)[0]
                link.poll(clock.t_s)
                st = link.state()
                assert st is not None and st.position_time_s is not None
                assert clock.t_s - st.position_time_s < 0.01, k
            assert link.counters.reboots == 0 and link.counters.invalid_telemetry == 0


def _position_ages(samples: list[tuple[float, int]]) -> tuple[list[float], MavlinkCounters]:
    """Feed (link time, time_boot_ms) position samples to a link on a simulated clock; the
    age of each as the link dates it, and the link's counters."""
    clock = SimClock()
    ages = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
        peer.bind(("127.0.0.1", 0))
        peer.settimeout(5.0)
        with MavlinkLink(f"udpout://127.0.0.1:{peer.getsockname()[1]}", 7, clock=clock) as link:
            link.poll(0.0)  # its HEARTBEAT tells the peer where the link is
            _, addr = peer.recvfrom(65535)
            mav = mavlink.MAVLink(None, 7, 1)
            hb = mavlink.MAVLink_heartbeat_message(2, mavlink.MAV_AUTOPILOT_PX4, 1, 0, 4, 3)
            for t, boot_ms in samples:
                clock.t_s = t
                pos = mavlink.MAVLink_local_position_ned_message(boot_ms, 1.0, 2.0, -3.0, 0, 0, 0)
                peer.sendto(bytes(hb.pack(mav)) + bytes(pos.pack(mav)), addr)
                assert select.select([link], [], [], 5.0)[0]
                link.poll(t)
                st = link.state()
                assert st is not None
                ages.append(t - st.position_time_s)
            return ages, link.counters


def test_a_vehicle_clock_that_steps_back_is_followed_a_growing_backlog_is_not() -> None:
    # 50 Hz positions; at 4 s the vehicle's clock falls 0.4 s behind ours (a simulator that
    # lost real time) and then keeps pace: positions read 0.4 s old for about a second, then
    # fresh again. A delay that grows (time_boot advancing at half our rate) is never absorbed.
    step = [(k * 0.02, round(k * 20 - (400 if k >= 200 else 0))) for k in range(320)]
    ages, c = _position_ages(step)
    assert c.clock_steps == 1 and c.reboots == 0
    assert max(ages[:200]) < 0.01
    assert min(ages[200:240]) > 0.39  # the step, as it first looks: 0.4 s of delay
    assert max(ages[260:]) < 0.01  # followed within 1.2 s
    backlog = [(k * 0.02, round(k * 20 - (10 * (k - 100) if k >= 100 else 0))) for k in range(250)]
    ages, c = _position_ages(backlog)
    assert c.clock_steps == 0 and c.reboots == 0
    assert ages[-1] > 1.48  # 1.49 s behind after 2.98 s at half rate, and dated so


def test_tlog_has_the_mavproxy_format(ardupilot, tmp_path) -> None:
    peer, _, _ = ardupilot
    path = tmp_path / "x.tlog"
    clock = SystemClock()
    with MavlinkLink(
        f"udpout://127.0.0.1:{peer.port}", 7, clock=clock, settings=MavlinkSettings(tlog_path=path)
    ) as link:
        drv = Driver(link, clock, peer)
        drv.connected(5.0)
        c = link.counters
    raw = path.read_bytes()
    t_us = struct.unpack(">Q", raw[:8])[0]
    assert abs(t_us / 1e6 - clock.wall_ns() / 1e9) < 60.0
    assert raw[8] == 0xFD
    msgs = read_tlog(path)
    assert len(msgs) == c.tx_frames + c.rx_frames
    assert {m.get_type() for m in msgs} >= {"HEARTBEAT", "COMMAND_LONG", "LOCAL_POSITION_NED"}
