"""MAVLink 2 signing, and fuzzed input that must leave the vehicle flying (real UDP)."""

from __future__ import annotations

import math
import random
import socket
import struct
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mav_client import MavClient, mavlink
from pymavlink.dialects.v20 import common as mav2
from sim_process import random_plan

from sim_vehicles.mavlink_endpoint import MavlinkEndpoint, SigningConfig
from sim_vehicles.px4 import FlightMode
from sim_vehicles.vehicle import SimVehicle

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


def _encoder(
    sysid: int = 245, key: bytes | None = None, timestamp: int | None = None
) -> mav2.MAVLink:
    enc = mav2.MAVLink(None, sysid, 190)
    if key is not None:
        enc.signing.secret_key = key
        enc.signing.sign_outgoing = True
        enc.signing.link_id = 3
        enc.signing.timestamp = timestamp or int((time.time() - 1420070400) * 100_000)
    return enc


def _frame(enc: mav2.MAVLink, msg) -> bytes:
    buf = msg.pack(enc)
    enc.seq = (enc.seq + 1) % 256
    return buf


def test_signing_accepts_the_key_and_rejects_and_counts_the_rest(start_sim) -> None:
    plan = random_plan(1)
    proc = start_sim(  # 4x: the 1 Hz HEARTBEAT and 5 Hz SYS_STATUS sooner
        "--instance",
        "0",
        "--port-offset",
        str(plan.offset),
        "--signing-key",
        KEY.hex(),
        "--speedup",
        "4",
    )
    assert proc.ready[0].signing
    ports = proc.ports
    good = MavClient(ports.offboard_remote, signing_key=KEY)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.bind(("127.0.0.1", 0))
    raw.settimeout(0.3)
    try:
        hb = good.wait_heartbeat()
        assert hb._signed and hb._link_id == 0  # telemetry is signed, offboard link id 0
        assert hb.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED
        req = mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        assert good.command(*req) == ACCEPTED
        dest = ("127.0.0.1", ports.offboard_listen)

        def command_frame(enc, command: int = req[0]):
            return _frame(
                enc, mav2.MAVLink_command_long_message(1, 1, command, 0, req[1], 0, 0, 0, 0, 0, 0)
            )

        signed = _encoder(key=KEY)

        def next_ack() -> int:
            """The command of the next COMMAND_ACK this peer receives (bounded wait)."""
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                try:
                    data, _ = raw.recvfrom(65535)
                except TimeoutError:
                    continue
                for m in mav2.MAVLink(None, 245, 190).parse_buffer(data) or []:
                    if m.get_type() == "COMMAND_ACK":
                        return m.command
            raise AssertionError("no COMMAND_ACK within 10 s")

        def refused(frame: bytes) -> bool:
            """Send ``frame``, then a correctly signed probe (another command) from the same
            socket: the vehicle handles datagrams in order, so the first ACK back is the
            probe's exactly when ``frame`` got none."""
            raw.sendto(frame, dest)
            raw.sendto(command_frame(signed, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL), dest)
            return next_ack() == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL

        assert refused(command_frame(_encoder()))  # unsigned
        assert refused(command_frame(_encoder(key=OTHER_KEY)))  # wrong key
        frame = command_frame(signed)
        raw.sendto(frame, dest)  # the right key: answered, to this peer
        assert next_ack() == req[0]
        assert refused(frame)  # replayed (same timestamp)
        assert refused(command_frame(_encoder(key=KEY, timestamp=1000)))  # a new stream from 2015
        # Live counters: SYS_STATUS.errors_count1 = signature rejections.
        s = good.wait("SYS_STATUS", 5.0, lambda m: m.errors_count1 >= 4)
        assert s.errors_count1 == 4
    finally:
        good.close()
        raw.close()
    assert proc.stop() == 0
    counters = proc.stats()[1]
    assert counters["unsigned_rejected"] == 1
    assert counters["bad_signature"] == 3


def _valid_frames(rng: random.Random) -> list[bytes]:
    """Frames that decode but carry garbage, for another system, or unknown ids."""
    enc = _encoder()
    nan, inf = math.nan, math.inf
    out = []
    for _ in range(30):
        pos = [rng.choice([nan, inf, -inf, 1e30, rng.uniform(-5, 5)]) for _ in range(3)]
        out.append(
            _frame(
                enc,
                mav2.MAVLink_set_position_target_local_ned_message(
                    0,
                    1,
                    1,
                    mavlink.MAV_FRAME_LOCAL_NED,
                    0b110111111000,
                    *pos,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                ),
            )
        )
        q = [rng.choice([nan, 5.0, 0.0]) for _ in range(4)]
        out.append(
            _frame(
                enc,
                mav2.MAVLink_set_attitude_target_message(
                    0, 1, 1, 0, q, 0, 0, 0, rng.choice([nan, 7.0, -1.0])
                ),
            )
        )
    out.append(
        _frame(
            enc,
            mav2.MAVLink_set_position_target_local_ned_message(
                0,
                1,
                1,
                mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                0b110111111000,
                1,
                1,
                -3,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            ),
        )
    )
    # Commands with garbage parameters are refused with an ACK, never executed.
    for cmd, params in (
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [nan] * 7),
        (mavlink.MAV_CMD_DO_SET_MODE, [nan] * 7),
        (mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, 0, 0, 0, inf]),
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [nan, nan, 0, 0, 0, 0, 0]),
        (mavlink.MAV_CMD_DO_REPOSITION, [-1, 1, 0, nan, 95.0, 0, 10]),
    ):
        out.append(_frame(enc, mav2.MAVLink_command_long_message(1, 1, cmd, 0, *params)))
    out.append(_frame(enc, mav2.MAVLink_param_set_message(1, 1, b"MPC_XY_P", nan, 9)))
    out.append(_frame(enc, mav2.MAVLink_param_set_message(1, 1, b"\xff\xfe\x00garbage", 1.0, 9)))
    # For another system: ignored and counted.
    out.append(
        _frame(
            enc,
            mav2.MAVLink_command_long_message(
                9, 1, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0
            ),
        )
    )
    out.append(
        _frame(
            enc,
            mav2.MAVLink_set_position_target_local_ned_message(
                0,
                9,
                1,
                mavlink.MAV_FRAME_LOCAL_NED,
                0b110111111000,
                0,
                0,
                -1,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            ),
        )
    )
    # Unknown message id (the CRC cannot be checked without its definition).
    payload = bytes(rng.randrange(256) for _ in range(20))
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 245, 190, 60000 & 0xFFFF, 0)
    out.append(hdr + payload + b"\x12\x34")
    return out


def test_fuzzed_input_leaves_the_vehicle_flying(start_sim) -> None:
    plan = random_plan(1)
    # Nothing streams from the test: 4x simulation time (the takeoff in a quarter).
    proc = start_sim("--instance", "0", "--port-offset", str(plan.offset), "--speedup", "4")
    c = MavClient(proc.ports.offboard_remote)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = random.Random(1234)
    try:
        c.wait_heartbeat()
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == ACCEPTED
        c.wait_mode(FlightMode.AUTO_LOITER, timeout_s=30)
        c.wait_altitude(2.5, 0.1)
        dest = ("127.0.0.1", proc.ports.offboard_listen)
        good = _valid_frames(rng)
        template = _frame(
            _encoder(),
            mav2.MAVLink_command_long_message(
                1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0
            ),
        )
        for k in range(600):
            kind = k % 6
            if kind == 0:  # random bytes
                data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
            elif kind == 1:  # random bytes that look like frame starts
                data = bytes([0xFD, rng.randrange(256), rng.randrange(4)]) + bytes(
                    rng.randrange(256) for _ in range(rng.randrange(0, 60))
                )
            elif kind == 2:  # truncated frame
                data = template[: rng.randrange(1, len(template))]
            elif kind == 3:  # bad CRC
                b = bytearray(template)
                b[-1] ^= 0x5A
                data = bytes(b)
            elif kind == 4:  # valid frames with garbage, several per datagram
                data = b"".join(rng.sample(good, 3))
            else:  # a MAVLink 1 frame with a wrong CRC, and garbage around a valid one
                data = (
                    bytes([0xFE, 5])
                    + bytes(rng.randrange(256) for _ in range(11))
                    + rng.choice(good)
                )
            raw.sendto(data, dest)
            if k % 50 == 49:
                c.wait("ATTITUDE")  # let the vehicle drain its socket (a bounded wait)
        for m in good:
            raw.sendto(m, dest)
        # Still flying, holding its position, in the same mode.
        for _ in range(3):
            hb = c.wait_heartbeat()
            assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            assert hb.custom_mode == FlightMode.AUTO_LOITER
        pos = [c.wait("LOCAL_POSITION_NED") for _ in range(50)]
        assert all(math.dist((m.x, m.y, m.z), (0.0, 0.0, -2.5)) < 0.15 for m in pos)
        assert all(math.isfinite(v) for m in pos for v in (m.x, m.y, m.z, m.vx, m.vy, m.vz))
        assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148) == ACCEPTED  # still answering
    finally:
        c.close()
        raw.close()
    assert proc.stop() == 0
    k = proc.stats()[1]
    for name in (
        "malformed",
        "truncated",
        "bad_crc",
        "unknown_message",
        "wrong_target",
        "invalid_setpoint",
        "unsupported_frame",
    ):
        assert k[name] > 0, name
    assert k["wrong_target"] >= 2
    assert k["invalid_setpoint"] >= 30
    assert k["handler_errors"] == 0
    assert k["params_rejected"] >= 2


@pytest.fixture(scope="module")
def in_process_endpoint():
    """An endpoint in this process, bound to loopback, around a hovering vehicle."""
    plan = random_plan(1)
    v = SimVehicle(1)
    v.reset_hovering((0.0, 0.0, -5.0))
    ep = MavlinkEndpoint(v, plan.vehicle(0), unix_clock=time.time, signing=SigningConfig(KEY))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        yield v, ep, tx, ("127.0.0.1", plan.vehicle(0).offboard_listen)
    finally:
        tx.close()
        ep.close()


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.binary(min_size=1, max_size=400))
def test_any_datagram_is_survived_and_counted(in_process_endpoint, data: bytes) -> None:
    v, ep, tx, dest = in_process_endpoint
    before = ep.counters
    tx.sendto(data, dest)
    deadline = time.monotonic() + 2.0
    while ep.counters.datagrams_in == before.datagrams_in and time.monotonic() < deadline:
        ep.poll()
    after = ep.counters
    assert after.datagrams_in == before.datagrams_in + 1
    assert after.handler_errors == 0
    # With a key set, nothing unsigned is acted on: every frame was dropped and counted.
    assert after.frames_in == before.frames_in
    assert after.dropped > before.dropped
    v.step()
    ep.send_due()
    assert all(math.isfinite(x) for x in v.flat_state)


@pytest.mark.parametrize("signed", [False, True])
def test_fast_framing_is_byte_identical_to_pymavlink(signed: bool) -> None:
    """The endpoint frames telemetry itself (for speed); pymavlink must produce the same bytes."""
    from sim_vehicles.mavlink_endpoint import _frame  # the private fast path under test

    plan = random_plan(1)
    v = SimVehicle(2)
    v.reset_hovering((1.0, -2.0, -5.0))
    v.run_for(0.3)
    signing = SigningConfig(KEY) if signed else None
    ep = MavlinkEndpoint(v, plan.vehicle(1), unix_clock=time.time, signing=signing)
    try:
        view = v.telemetry_view()
        for name, build in ep._builders.items():
            out = build(view)
            for link in ep.links:
                ref = mav2.MAVLink(None, 2, 1)
                ref.seq = link.mav.seq
                if signed:
                    s = ref.signing
                    s.secret_key, s.sign_outgoing = KEY, True
                    s.link_id, s.timestamp = link.mav.signing.link_id, link.mav.signing.timestamp
                want = out.cls(*out.args).pack(ref)
                assert _frame(link, out) == want, name
    finally:
        ep.close()


@pytest.mark.parametrize("signed", [False, True])
def test_streamed_frames_are_byte_identical_to_pymavlink(signed: bool) -> None:
    """The stream path frames inline: every queued frame re-packs identically in pymavlink."""
    plan = random_plan(1)
    v = SimVehicle(2)
    v.reset_hovering((1.0, -2.0, -5.0))
    signing = SigningConfig(KEY) if signed else None
    ep = MavlinkEndpoint(v, plan.vehicle(1), unix_clock=time.time, signing=signing)
    try:
        seen: set[str] = set()
        for _ in range(800):  # 2 s: every stream, including the 0.5 Hz ones
            v.step()
            for link in ep.links:
                link.out.clear()
                link.out_len = link.out_frames = 0
            ep.send_due(flush=False)
            for link in ep.links:
                for frame in link.out:
                    ref = mav2.MAVLink(None, 2, 1)
                    if signed:
                        s = ref.signing
                        s.secret_key, s.sign_outgoing = KEY, True
                        s.link_id = link.mav.signing.link_id
                        s.timestamp = int.from_bytes(frame[-12:-6], "little")
                    dec = mav2.MAVLink(None, 245, 190)
                    dec.robust_parsing = False
                    if signed:
                        dec.signing.secret_key = KEY
                    msg = dec.decode(bytearray(frame))
                    ref.seq = frame[4]
                    assert bytes(msg.pack(ref)) == frame, msg.get_type()
                    seen.add(msg.get_type())
        assert seen >= set(ep._builders) - {"AUTOPILOT_VERSION"}
    finally:
        ep.close()
