"""The wire protocol without Zenoh: round trips, every decode error, fuzzing, keys, replays."""

from __future__ import annotations

import binascii
import math
import re
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tcpf_core.transport import wire
from tcpf_core.transport.wire import (
    HEADER_SIZE,
    MAX_PACE_KNOTS,
    MAX_TEXT_BYTES,
    AgentPhase,
    BadFieldError,
    BadMagicError,
    Command,
    CommandCode,
    Coord,
    Direction,
    DropReason,
    Event,
    EventLevel,
    Header,
    LandedState,
    LinkCounters,
    LinkState,
    MavlinkFrame,
    MsgType,
    Pace,
    ReplayGuard,
    Reply,
    ReplyStatus,
    Telemetry,
    TrailingBytesError,
    TruncatedError,
    UnknownTypeError,
    UnsupportedVersionError,
    WireError,
    decode,
    encode,
)

# --------------------------------------------------------------------------------------------
# Strategies

u32 = st.integers(0, 2**32 - 1)
any_float = st.floats(allow_infinity=False)  # NaN allowed ("unknown")
finite = st.floats(allow_nan=False, allow_infinity=False)
vehicle_id = st.integers(1, 255)

headers = st.builds(
    Header,
    fleet_tag=u32,
    sender_id=st.integers(1, 65535),
    epoch=st.integers(0, 2**64 - 1),
    seq=u32,
    mission_time_s=any_float,
)
coords = st.builds(Coord, gamma=finite, gamma_dot=finite)
link_counters = st.builds(
    LinkCounters,
    neighbour_id=vehicle_id,
    received=u32,
    dropped_by_schedule=u32,
    dropped_by_loss=u32,
    stale=u32,
)


@st.composite
def telemetries(draw: st.DrawFn) -> Telemetry:
    links = draw(st.lists(link_counters, max_size=20, unique_by=lambda k: k.neighbour_id))
    return Telemetry(
        link_state=draw(st.sampled_from(LinkState)),
        custom_mode=draw(u32),
        armed=draw(st.booleans()),
        landed_state=draw(st.sampled_from(LandedState)),
        battery_pct=draw(st.floats(0.0, 100.0, width=32) | st.just(math.nan)),
        position_enu_m=draw(st.tuples(any_float, any_float, any_float)),
        velocity_enu_m_s=draw(st.tuples(any_float, any_float, any_float)),
        gamma=draw(any_float),
        gamma_dot=draw(any_float),
        e_pf_m=draw(any_float),
        alpha_bar=draw(any_float),
        neighbours_used=tuple(sorted(draw(st.sets(vehicle_id, max_size=30)))),
        links=tuple(sorted(links, key=lambda k: k.neighbour_id)),
        phase=draw(st.sampled_from(AgentPhase)),
    )


mavlink_frames = st.builds(
    MavlinkFrame,
    vehicle_id=vehicle_id,
    direction=st.sampled_from(Direction),
    data=st.binary(min_size=1, max_size=300),
)
positive = st.floats(min_value=1e-9, allow_nan=False, allow_infinity=False)
commands = st.one_of(
    st.sampled_from(
        [
            Command(c)
            for c in CommandCode
            if c not in (CommandCode.TAKEOFF, CommandCode.START, CommandCode.PACE)
        ]
    ),
    st.builds(Command.takeoff, positive),
    st.builds(Command.start, st.integers(1, 2**63 - 1)),
    st.builds(Command.pace, positive, finite),
)
texts = st.text(max_size=200)
replies = st.builds(
    Reply,
    status=st.sampled_from(ReplyStatus),
    code=st.none() | st.sampled_from(CommandCode),
    message=texts,
)
events = st.builds(Event, level=st.sampled_from(EventLevel), text=texts)


@st.composite
def paces(draw: st.DrawFn) -> Pace:
    gaps = draw(st.lists(st.floats(0.0, 1e6), max_size=MAX_PACE_KNOTS - 1))
    ts = [0.0]
    for g in gaps:
        ts.append(ts[-1] + g)
    rates = draw(st.lists(positive, min_size=len(ts), max_size=len(ts)))
    changes = draw(u32)
    changed = 0 if changes == 0 else draw(st.integers(1, 2**63 - 1))
    return Pace(tuple(ts), tuple(rates), changes, changed)


bodies = st.one_of(coords, telemetries(), mavlink_frames, commands, replies, events, paces())


def same(a: object, b: object) -> bool:
    """Exact equality that treats NaN as equal to NaN (repr of floats is exact)."""
    return repr(a) == repr(b)


# --------------------------------------------------------------------------------------------
# Round trips


@given(headers, bodies)
def test_round_trip_restores_every_field(header: Header, body: wire.Body) -> None:
    payload = encode(header, body)
    env = decode(payload)
    assert same(env.header, header)
    assert same(env.body, body)
    assert type(env.body) is type(body)
    assert payload[3] == body.MSG_TYPE


@given(headers, coords)
def test_coord_payload_is_48_bytes_with_the_documented_layout(header: Header, body: Coord) -> None:
    payload = encode(header, body)
    assert len(payload) == 48
    # Independent reading of the byte table in docs/protocol.md.
    assert payload[0:2] == b"TF" and payload[2] == 1 and payload[3] == 1
    assert int.from_bytes(payload[4:8], "little") == header.fleet_tag
    assert int.from_bytes(payload[8:16], "little") == header.epoch
    assert int.from_bytes(payload[16:20], "little") == header.seq
    assert int.from_bytes(payload[20:22], "little") == header.sender_id
    assert payload[22:24] == b"\0\0"
    assert same(struct.unpack("<d", payload[24:32])[0], header.mission_time_s)
    assert struct.unpack("<dd", payload[32:48]) == (body.gamma, body.gamma_dot)


def test_telemetry_layout_matches_the_byte_table() -> None:
    t = Telemetry(
        LinkState.OK,
        0x0604_0000,
        True,
        LandedState.IN_AIR,
        75.5,
        (1.0, 2.0, 3.0),
        (4.0, 5.0, 6.0),
        7.0,
        0.9,
        0.25,
        -0.125,
        (2, 4),
        (LinkCounters(2, 10, 3, 2, 1), LinkCounters(4, 20, 0, 0, 0)),
    )
    p = encode(Header(1, 3, 2, 0, 0.0), t)
    b = p[HEADER_SIZE:]
    assert list(b[0:5]) == [1, 1, 2, 2, 2] and b[5:8] == b"\0\0\0"
    assert struct.unpack_from("<If", b, 8) == (0x0604_0000, 75.5)
    assert struct.unpack_from("<10d", b, 16) == (
        1.0,
        2.0,
        3.0,
        4.0,
        5.0,
        6.0,
        7.0,
        0.9,
        0.25,
        -0.125,
    )
    assert struct.unpack_from("<BIIII", b, 96) == (2, 10, 3, 2, 1)
    assert struct.unpack_from("<BIIII", b, 113) == (4, 20, 0, 0, 0)
    assert list(b[130:]) == [2, 4]
    assert len(p) == HEADER_SIZE + 96 + 2 * 17 + 2


@pytest.mark.parametrize(
    ("cmd", "args"),
    [
        (Command.arm(), b""),
        (Command.takeoff(12.5), struct.pack("<d", 12.5)),
        (Command.start(1_700_000_000_123_456_789), struct.pack("<q", 1_700_000_000_123_456_789)),
        (Command.pace(0.9, 15.3), struct.pack("<dd", 0.9, 15.3)),
    ],
)
def test_command_layouts(cmd: Command, args: bytes) -> None:
    p = encode(Header(1, 300, 2, 0, math.nan), cmd)
    assert p[HEADER_SIZE] == cmd.code
    assert p[HEADER_SIZE + 1 :] == args


def test_pace_layout_matches_the_byte_table() -> None:
    h = Header(7, 3, 11, 5, 1.25)
    p = Pace((0.0, 15.3, 15.3), (1.0, 1.0, 0.9), 2, 1_800_000_000_123_456_789)
    payload = encode(h, p)
    assert len(payload) == 48 + 16 * 3 and payload[3] == 7
    assert struct.unpack_from("<IB3sq", payload, 32) == (2, 3, b"\0\0\0", p.changed_utc_ns)
    assert struct.unpack_from("<6d", payload, 48) == (0.0, 1.0, 15.3, 1.0, 15.3, 0.9)
    assert decode(payload).body == p


def test_the_newer_pace_profile_is_the_later_change() -> None:
    scenario = Pace((0.0,), (1.0,))
    first = Pace((0.0, 4.0, 4.0), (1.0, 1.0, 0.9), 1, 1_000)
    later = Pace((0.0, 2.0, 2.0), (1.0, 1.0, 1.1), 1, 2_000)  # one change, accepted later
    assert first.newer_than(scenario) and later.newer_than(first)
    assert not first.newer_than(first) and not scenario.newer_than(later)


def test_reply_and_event_carry_utf8_text() -> None:
    p = encode(Header(1, 3, 2, 0, 0.0), Reply(ReplyStatus.REJECTED, CommandCode.ARM, "véhicule 3"))
    assert p[HEADER_SIZE : HEADER_SIZE + 2] == bytes([1, 1])
    assert p[HEADER_SIZE + 2 :].decode() == "véhicule 3"
    p = encode(Header(1, 3, 2, 0, 0.0), Reply(ReplyStatus.BAD_REQUEST, None, ""))
    assert p[HEADER_SIZE + 1] == 0 and decode(p).body.code is None
    p = encode(Header(1, 3, 2, 0, 0.0), Event(EventLevel.WARNING, "low battery"))
    assert p[HEADER_SIZE] == 30 and p[HEADER_SIZE + 1 :] == b"low battery"


# --------------------------------------------------------------------------------------------
# Every decode error

GOOD = encode(Header(7, 3, 11, 5, 1.25), Coord(2.0, 1.0))


def patched(payload: bytes, offset: int, fmt: str, value: object) -> bytes:
    out = bytearray(payload)
    struct.pack_into(fmt, out, offset, value)
    return bytes(out)


@pytest.mark.parametrize(
    ("payload", "error"),
    [
        (b"", TruncatedError),
        (b"TF", TruncatedError),
        (GOOD[:31], TruncatedError),
        (GOOD[:40], TruncatedError),
        (GOOD + b"\0", TrailingBytesError),
        (b"XF" + GOOD[2:], BadMagicError),
        (b"\x00\x00\x00", BadMagicError),
        (patched(GOOD, 2, "<B", 2), UnsupportedVersionError),
        (patched(GOOD, 2, "<B", 0), UnsupportedVersionError),
        (patched(GOOD, 3, "<B", 0), UnknownTypeError),
        (patched(GOOD, 3, "<B", 99), UnknownTypeError),
        (patched(GOOD, 20, "<H", 0), BadFieldError),  # sender id 0
        (patched(GOOD, 22, "<H", 1), BadFieldError),  # reserved flags
        (patched(GOOD, 24, "<d", math.inf), BadFieldError),  # mission time
        (patched(GOOD, 32, "<d", math.nan), BadFieldError),  # γ
        (patched(GOOD, 32, "<d", -math.inf), BadFieldError),
        (patched(GOOD, 40, "<d", math.inf), BadFieldError),  # γ̇
    ],
)
def test_decode_errors(payload: bytes, error: type[WireError]) -> None:
    with pytest.raises(error):
        decode(payload)


def test_unsupported_version_and_unknown_type_say_what_they_saw() -> None:
    with pytest.raises(UnsupportedVersionError) as v:
        decode(patched(GOOD, 2, "<B", 9))
    assert v.value.version == 9 and "9" in str(v.value)
    with pytest.raises(UnknownTypeError) as t:
        decode(patched(GOOD, 3, "<B", 42))
    assert t.value.type_code == 42


def _body(msg_type: MsgType, raw: bytes) -> bytes:
    return (
        patched(encode(Header(7, 3, 11, 5, 1.25), Coord(0.0, 0.0))[:HEADER_SIZE], 3, "<B", msg_type)
        + raw
    )


PACE_OK = encode(Header(7, 3, 11, 5, 1.25), Pace((0.0, 4.0, 4.0), (1.0, 1.0, 0.9), 1, 99))
KNOTS = HEADER_SIZE + 16  # offset of the first knot of a Pace payload


TELEM_OK = encode(
    Header(7, 3, 11, 5, 1.25),
    Telemetry(
        LinkState.OK,
        0,
        False,
        LandedState.ON_GROUND,
        50.0,
        (0.0,) * 3,
        (0.0,) * 3,
        0.0,
        1.0,
        0.0,
        0.0,
        (1,),
        (LinkCounters(1, 1, 0, 0, 0),),
    ),
)


@pytest.mark.parametrize(
    ("payload", "field"),
    [
        (patched(TELEM_OK, HEADER_SIZE + 0, "<B", 3), "Telemetry.link_state"),
        (patched(TELEM_OK, HEADER_SIZE + 1, "<B", 2), "Telemetry.armed"),
        (patched(TELEM_OK, HEADER_SIZE + 2, "<B", 5), "Telemetry.landed_state"),
        (patched(TELEM_OK, HEADER_SIZE + 5, "<B", 6), "Telemetry.phase"),
        (patched(TELEM_OK, HEADER_SIZE + 6, "<B", 1), "Telemetry.latch"),
        (patched(TELEM_OK, HEADER_SIZE + 7, "<B", 1), "Telemetry.reserved"),
        (patched(TELEM_OK, HEADER_SIZE + 12, "<f", 100.5), "Telemetry.battery_pct"),
        (patched(TELEM_OK, HEADER_SIZE + 64, "<d", math.inf), "Telemetry.gamma"),
        (patched(TELEM_OK, HEADER_SIZE + 96, "<B", 0), "LinkCounters.neighbour_id"),
        (patched(TELEM_OK, len(TELEM_OK) - 1, "<B", 0), "Telemetry.neighbours_used[]"),
        (_body(MsgType.MAVLINK, bytes([0, 3, 0xFD])), "MavlinkFrame.direction"),
        (_body(MsgType.MAVLINK, bytes([1, 0, 0xFD])), "MavlinkFrame.vehicle_id"),
        (_body(MsgType.COMMAND, bytes([0])), "Command.code"),
        (_body(MsgType.COMMAND, bytes([3]) + struct.pack("<d", -1.0)), "Command.alt_m"),
        (_body(MsgType.COMMAND, bytes([3]) + struct.pack("<d", math.nan)), "Command.alt_m"),
        (_body(MsgType.COMMAND, bytes([5]) + struct.pack("<q", 0)), "Command.t0_utc_ns"),
        (_body(MsgType.COMMAND, bytes([6]) + struct.pack("<dd", 0.0, 1.0)), "Command.rate"),
        (
            _body(MsgType.COMMAND, bytes([6]) + struct.pack("<dd", 1.0, math.inf)),
            "Command.at_mission_time_s",
        ),
        (_body(MsgType.REPLY, bytes([77, 1])), "Reply.status"),
        (_body(MsgType.REPLY, bytes([0, 200])), "Reply.code"),
        (_body(MsgType.REPLY, bytes([0, 1, 0xFF, 0xFE])), "Reply.message"),
        (_body(MsgType.REPLY, bytes([0, 1]) + b"x" * (MAX_TEXT_BYTES + 1)), "Reply.message"),
        (_body(MsgType.EVENT, bytes([11]) + b"hi"), "Event.level"),
        (_body(MsgType.EVENT, bytes([20, 0xC3])), "Event.text"),
        (patched(PACE_OK, HEADER_SIZE + 4, "<B", 0), "Pace.knots_t_s"),  # no knot
        (patched(PACE_OK, HEADER_SIZE + 6, "<B", 1), "Pace.reserved"),
        (patched(PACE_OK, HEADER_SIZE + 8, "<q", 0), "Pace.changed_utc_ns"),  # 1 change
        (patched(PACE_OK, HEADER_SIZE + 8, "<q", -5), "Pace.changed_utc_ns"),
        (patched(PACE_OK, HEADER_SIZE + 0, "<I", 0), "Pace.changed_utc_ns"),  # 0 changes
        (patched(PACE_OK, KNOTS, "<d", 1.0), "Pace.knots_t_s"),  # first knot not at 0
        (patched(PACE_OK, KNOTS + 16, "<d", math.nan), "Pace.knots_t_s"),
        (patched(PACE_OK, KNOTS + 16, "<d", math.inf), "Pace.knots_t_s"),
        (patched(PACE_OK, KNOTS + 32, "<d", 3.0), "Pace.knots_t_s"),  # decreasing
        (patched(PACE_OK, KNOTS + 8, "<d", math.nan), "Pace.knots_rate"),
        (patched(PACE_OK, KNOTS + 40, "<d", 0.0), "Pace.knots_rate"),
        (patched(PACE_OK, KNOTS + 40, "<d", -0.9), "Pace.knots_rate"),
    ],
)
def test_bad_field_values_name_the_field(payload: bytes, field: str) -> None:
    with pytest.raises(BadFieldError) as err:
        decode(payload)
    assert err.value.field == field


@pytest.mark.parametrize(
    ("payload", "error"),
    [
        (TELEM_OK[:-1], TruncatedError),
        (TELEM_OK + b"\x07", TrailingBytesError),
        (_body(MsgType.MAVLINK, bytes([1, 3])), TruncatedError),  # no MAVLink bytes
        (_body(MsgType.COMMAND, b""), TruncatedError),
        (_body(MsgType.COMMAND, bytes([1, 0])), TrailingBytesError),  # ARM has no argument
        (_body(MsgType.COMMAND, bytes([3, 0, 0])), TruncatedError),
        (_body(MsgType.COMMAND, bytes([6]) + b"\0" * 17), TrailingBytesError),
        (_body(MsgType.REPLY, bytes([0])), TruncatedError),
        (_body(MsgType.EVENT, b""), TruncatedError),
        (PACE_OK[:-8], TruncatedError),
        (PACE_OK[: HEADER_SIZE + 10], TruncatedError),
        (PACE_OK + b"\0" * 16, TrailingBytesError),  # one knot more than n_knots says
        (patched(PACE_OK, HEADER_SIZE + 4, "<B", 255), TruncatedError),  # 255 knots claimed
    ],
)
def test_body_length_errors(payload: bytes, error: type[WireError]) -> None:
    with pytest.raises(error):
        decode(payload)


TELEM_FIELDS: dict[str, object] = dict(
    link_state=LinkState.OK,
    custom_mode=0,
    armed=False,
    landed_state=LandedState.ON_GROUND,
    battery_pct=math.nan,
    position_enu_m=(0.0,) * 3,
    velocity_enu_m_s=(0.0,) * 3,
    gamma=0.0,
    gamma_dot=1.0,
    e_pf_m=0.0,
    alpha_bar=0.0,
)


def test_telemetry_lists_must_be_strictly_increasing() -> None:
    base = TELEM_FIELDS
    with pytest.raises(BadFieldError, match="neighbours_used"):
        Telemetry(**base, neighbours_used=(3, 3))
    with pytest.raises(BadFieldError, match="links"):
        Telemetry(**base, links=(LinkCounters(4, 0, 0, 0, 0), LinkCounters(2, 0, 0, 0, 0)))
    # The same problem coming off the wire: swap the two neighbour ids of a valid payload.
    good = encode(Header(1, 2, 3, 4, 0.0), Telemetry(**base, neighbours_used=(2, 5)))
    with pytest.raises(BadFieldError):
        decode(good[:-2] + bytes([5, 2]))


# --------------------------------------------------------------------------------------------
# Construction checks (a sender cannot build what a receiver would reject)


@pytest.mark.parametrize(
    "build",
    [
        lambda: Coord(math.inf, 0.0),
        lambda: Coord(0.0, math.nan),
        lambda: Header(2**32, 1, 0, 0, 0.0),
        lambda: Header(0, 0, 0, 0, 0.0),
        lambda: Header(0, 1, -1, 0, 0.0),
        lambda: Header(0, 1, 0, 2**32, 0.0),
        lambda: Header(0, 1, 0, 0, -math.inf),
        lambda: Command(CommandCode.TAKEOFF),
        lambda: Command(CommandCode.ARM, alt_m=3.0),
        lambda: Command.takeoff(0.0),
        lambda: Command.pace(-1.0, 0.0),
        lambda: Command.start(-5),
        lambda: MavlinkFrame(3, Direction.DOWN, b""),
        lambda: MavlinkFrame(3, Direction.DOWN, b"x" * (wire.MAX_MAVLINK_BYTES + 1)),
        lambda: Event(EventLevel.INFO, "x" * (MAX_TEXT_BYTES + 1)),
        lambda: Event(15, "x"),
        lambda: Reply(ReplyStatus.OK, None, "\ud800"),  # lone surrogate: not UTF-8
        lambda: Pace((), ()),
        lambda: Pace((0.0,) * (MAX_PACE_KNOTS + 1), (1.0,) * (MAX_PACE_KNOTS + 1)),
        lambda: Pace((0.0, 1.0), (1.0,)),
        lambda: Pace([0.0], [1.0]),  # type: ignore[arg-type]
        lambda: Pace((0.0, math.nan), (1.0, 1.0)),
        lambda: Pace((0.0,), (1.0,), changes=1),  # a change needs its instant
        lambda: Pace((0.0,), (1.0,), changes=-1, changed_utc_ns=5),
    ],
)
def test_invalid_messages_cannot_be_built(build) -> None:
    with pytest.raises(BadFieldError):
        build()


def test_encode_rejects_non_messages() -> None:
    with pytest.raises(TypeError):
        encode(Header(0, 1, 0, 0, 0.0), "γ")  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------
# Fuzzing: decode raises WireError or returns a message that re-encodes to an equal message


def _check_fuzzed(payload: bytes) -> None:
    try:
        env = decode(payload)
    except WireError:
        return
    again = decode(encode(env.header, env.body))
    assert same(again, env)


@settings(max_examples=400)
@given(st.binary(max_size=200))
def test_random_bytes_raise_only_wire_errors(payload: bytes) -> None:
    _check_fuzzed(payload)


@settings(max_examples=400)
@given(st.binary(max_size=40))
def test_random_bodies_after_a_valid_prefix_raise_only_wire_errors(raw: bytes) -> None:
    for msg_type in range(0, 8):
        _check_fuzzed(_body(msg_type, raw))  # type: ignore[arg-type]


@settings(max_examples=300)
@given(headers, bodies, st.data())
def test_mutated_valid_payloads_raise_only_wire_errors(header, body, data) -> None:
    payload = bytearray(encode(header, body))
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(payload) - 1))
        payload[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(payload) + 3))
    _check_fuzzed(bytes(payload[:cut]) + bytes(max(0, cut - len(payload))))


# --------------------------------------------------------------------------------------------
# Fleet tags, ids and keys


def test_fleet_tag_is_crc32_of_the_name() -> None:
    assert wire.fleet_tag("123456789") == 0xCBF43926  # the CRC-32 check value
    assert wire.fleet_tag("demo") == binascii.crc32(b"demo")
    assert wire.fleet_tag("demo") != wire.fleet_tag("demo2")


@pytest.mark.parametrize("name", ["", "a/b", "*", "a*", "-x", "x y", "a" * 65, "é", "a$b"])
def test_bad_fleet_names(name: str) -> None:
    with pytest.raises(ValueError, match="fleet name"):
        wire.check_fleet_name(name)


def test_data_keys_follow_the_layout() -> None:
    k = wire.data_key
    assert k("demo", 3, Coord(0.0, 1.0)) == "tcpf/demo/3/coord"
    tel = decode(TELEM_OK).body
    assert k("demo", 3, tel) == "tcpf/demo/3/telemetry"
    assert k("demo", 3, Event(EventLevel.INFO, "x")) == "tcpf/demo/3/event"
    assert k("demo", 3, Pace((0.0,), (1.0,))) == "tcpf/demo/3/pace"
    assert k("demo", 300, Event(EventLevel.INFO, "x")) == "tcpf/demo/mission/event"
    assert k("demo", 3, MavlinkFrame(3, Direction.DOWN, b"\xfd")) == "tcpf/demo/3/mavlink/down"
    assert k("demo", 300, MavlinkFrame(3, Direction.UP, b"\xfd")) == "tcpf/demo/3/mavlink/up"
    assert wire.command_key("demo", 3) == "tcpf/demo/3/cmd"
    assert wire.alive_key("demo", 3) == "tcpf/demo/3/alive"
    for sender, body in [
        (300, Coord(0.0, 1.0)),  # ground stations do not publish γ
        (4, MavlinkFrame(3, Direction.DOWN, b"\xfd")),  # another vehicle's downlink
        (3, MavlinkFrame(3, Direction.UP, b"\xfd")),  # uplink from a vehicle
        (300, Command.arm()),  # commands are queries
        (300, Pace((0.0,), (1.0,))),  # only vehicles fly a pace profile
    ]:
        with pytest.raises(ValueError):
            k("demo", sender, body)


@pytest.mark.parametrize(
    ("key", "parsed"),
    [
        ("tcpf/demo/3/coord", (3, "coord")),
        ("tcpf/demo/255/mavlink/up", (255, "mavlink/up")),
        ("tcpf/demo/mission/event", (None, "event")),
        ("tcpf/demo/3/pace", (3, "pace")),
        ("tcpf/demo/mission/pace", None),
        ("tcpf/demo/03/coord", None),
        ("tcpf/demo/0/coord", None),
        ("tcpf/demo/256/coord", None),
        ("tcpf/demo/+3/coord", None),
        ("tcpf/demo/3/coord/extra", None),
        ("tcpf/demo/3/gossip", None),
        ("tcpf/demo/mission/coord", None),
        ("tcpf/demo/3", None),
        ("tcpf/demox/3/coord", None),
        ("tcpf/other/3/coord", None),
    ],
)
def test_parse_data_key(key: str, parsed) -> None:
    assert wire.parse_data_key("tcpf/demo", key) == parsed


def test_route_rules() -> None:
    h = lambda sender: Header(0, sender, 0, 0, 0.0)  # noqa: E731
    rp = wire.route_problem
    assert rp(3, "coord", h(3), Coord(0.0, 1.0)) is None
    assert rp(3, "coord", h(4), Coord(0.0, 1.0))[0] is DropReason.SPOOFED_SENDER
    assert rp(3, "coord", h(3), Event(EventLevel.INFO, "x"))[0] is DropReason.FOREIGN_KEY
    assert rp(None, "event", h(300), Event(EventLevel.INFO, "x")) is None
    assert rp(None, "event", h(3), Event(EventLevel.INFO, "x"))[0] is DropReason.SPOOFED_SENDER
    up = MavlinkFrame(3, Direction.UP, b"\xfd")
    assert rp(3, "mavlink/up", h(300), up) is None
    assert rp(3, "mavlink/up", h(3), up)[0] is DropReason.SPOOFED_SENDER
    assert rp(4, "mavlink/up", h(300), up)[0] is DropReason.FOREIGN_KEY
    down = MavlinkFrame(3, Direction.DOWN, b"\xfd")
    assert rp(3, "mavlink/down", h(3), down) is None
    assert rp(3, "mavlink/down", h(3), up)[0] is DropReason.FOREIGN_KEY
    assert rp(3, "mavlink/down", h(300), down)[0] is DropReason.SPOOFED_SENDER
    pace = Pace((0.0,), (1.0,))
    assert rp(3, "pace", h(3), pace) is None
    assert rp(3, "pace", h(4), pace)[0] is DropReason.SPOOFED_SENDER
    assert rp(3, "coord", h(3), pace)[0] is DropReason.FOREIGN_KEY
    assert rp(3, "pace", h(3), Coord(0.0, 1.0))[0] is DropReason.FOREIGN_KEY


# --------------------------------------------------------------------------------------------
# Replay rule


def test_replay_guard_examples() -> None:
    g = ReplayGuard()
    h = lambda epoch, seq, sender=3: Header(0, sender, epoch, seq, 0.0)  # noqa: E731
    assert g.admit(1, h(10, 5)) is None  # first message of a stream: any seq
    assert g.admit(1, h(10, 5)) is not None  # duplicate
    assert g.admit(1, h(10, 4)) is not None  # older
    assert g.admit(1, h(10, 9)) is None  # gap = loss, accepted
    assert g.admit(2, h(10, 0)) is None  # another message type is another stream
    assert g.admit(1, h(10, 0), channel=4) is None  # another key vehicle is another stream
    assert g.admit(1, h(10, 0, sender=4)) is None  # another sender is another stream
    assert g.admit(1, h(11, 0)) is None  # restart: newer epoch, sequence restarts
    assert "older" in g.admit(1, h(10, 100))  # a previous process's messages are replays
    g.forget(3)
    assert g.admit(1, h(10, 100)) is None


@given(st.lists(st.tuples(st.integers(0, 2), st.integers(0, 3), st.integers(0, 6)), max_size=60))
def test_replay_guard_accepts_exactly_the_lexicographic_records(events) -> None:
    """Oracle: a message is accepted iff (epoch, seq) exceeds every accepted one of its stream."""
    guard = ReplayGuard()
    best: dict[int, tuple[int, int]] = {}
    for stream, epoch, seq in events:
        accepted = guard.admit(1, Header(0, stream + 1, epoch, seq, 0.0)) is None
        expected = stream not in best or (epoch, seq) > best[stream]
        assert accepted == expected
        if expected:
            best[stream] = (epoch, seq)


def test_latch_round_trip_and_validation() -> None:
    from tcpf_core.transport.wire import Latch

    h = Header(1, 3, 5, 1, 7.25)
    latch = Latch(CommandCode.ABORT, 4242, 3, 1_800_000_000_000_000_000, 7.25)
    env = decode(encode(h, latch))
    assert env.body == latch and env.body.is_set
    assert env.body.describe() == "ABORT by ground station 4242 to vehicle 3 at mission time 7.25 s"
    released = Latch(CommandCode.RELEASE, 300, 1, 5)
    assert not released.is_set and "released" in released.describe()
    assert math.isnan(decode(encode(h, released)).body.mission_time_s)
    for bad, field in (
        (dict(code=CommandCode.ARM), "Latch.code"),
        (dict(by=7), "Latch.by"),
        (dict(vehicle_id=0), "Latch.vehicle_id"),
        (dict(since_utc_ns=0), "Latch.since_utc_ns"),
    ):
        args = dict(code=CommandCode.HOLD, by=300, vehicle_id=1, since_utc_ns=5) | bad
        with pytest.raises(BadFieldError, match=re.escape(field)):
            Latch(**args)  # type: ignore[arg-type]
    t = Telemetry(**{**TELEM_FIELDS, "latch": int(CommandCode.LAND)})
    assert decode(encode(h, t)).body.latch == CommandCode.LAND
    with pytest.raises(BadFieldError, match=r"Telemetry\.latch"):
        Telemetry(**{**TELEM_FIELDS, "latch": int(CommandCode.ARM)})
