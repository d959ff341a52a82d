"""The bridge's minimal MAVLink framing, checked against pymavlink (the reference codec)."""

from __future__ import annotations

import os
import re
import struct

os.environ["MAVLINK20"] = "1"  # before pymavlink (a test may import it; tcpf_gcs.gcs may not)

import pytest
from pymavlink.dialects.v10 import common as mav1
from pymavlink.dialects.v20 import common as mav2

from tcpf_gcs.gcs.mavlink_frames import (
    TARGET_SYSTEM_OFFSETS,
    heartbeat_frame,
    pack_frames,
    route_datagram,
    split_frames,
    x25_crc,
)


def _offsets_from_pymavlink() -> dict[int, int]:
    out = {}
    for mid, cls in sorted(mav2.mavlink_map.items()):
        if "target_system" not in cls.fieldnames:
            continue
        tokens = re.findall(r"(\d*)([a-zA-Z?])", cls.unpacker.format[1:])
        assert len(tokens) == len(cls.ordered_fieldnames)
        off = 0
        for (count, code), name in zip(tokens, cls.ordered_fieldnames, strict=True):
            if name == "target_system":
                break
            off += struct.calcsize("<" + count + code)
        out[mid] = off
    return out


def test_target_offsets_match_the_dialect() -> None:
    assert _offsets_from_pymavlink() == TARGET_SYSTEM_OFFSETS, (
        "TARGET_SYSTEM_OFFSETS is stale: regenerate it from pymavlink (see this test)"
    )


def _gcs(signing_key: bytes | None = None) -> mav2.MAVLink:
    m = mav2.MAVLink(None, 255, 190)
    if signing_key is not None:
        m.signing.secret_key = signing_key
        m.signing.link_id = 1
        m.signing.sign_outgoing = True
        m.signing.timestamp = 1
    return m


def test_targets_of_v2_frames_including_truncated_and_signed() -> None:
    m = _gcs()
    arm3 = mav2.MAVLink_command_long_message(3, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m)
    plist0 = mav2.MAVLink_param_request_list_message(0, 0).pack(m)  # payload truncated to 1 byte
    hb = mav2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(m)
    sp5 = mav2.MAVLink_set_position_target_local_ned_message(
        0, 5, 1, 1, 0, 1, 2, 3, 0, 0, 0, 0, 0, 0, 0, 0
    ).pack(m)
    signed = mav2.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(
        _gcs(b"k" * 32)
    )
    assert len(plist0) == 12 + 1
    data = arm3 + plist0 + hb + sp5 + signed
    frames, skipped = split_frames(data)
    assert skipped == 0
    assert [(f.msgid, f.target_system, f.version) for f in frames] == [
        (76, 3, 2),
        (21, 0, 2),
        (0, 0, 2),
        (84, 5, 2),
        (76, 2, 2),
    ]
    assert frames[-1].length == len(signed)
    assert all(f.sysid == 255 and f.compid == 190 for f in frames)
    assert sum(f.length for f in frames) == len(data)


def test_v1_frames_and_garbage_are_delimited() -> None:
    m1 = mav1.MAVLink(None, 255, 190)
    v1 = mav1.MAVLink_command_long_message(4, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m1)
    v2 = mav2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(_gcs())
    data = b"\x00garbage" + v1 + b"\x01\x02" + v2 + v2[:7]  # cut short at the end
    frames, skipped = split_frames(data)
    assert [(f.version, f.target_system) for f in frames] == [(1, 4), (2, 1)]
    assert skipped == 3  # before v1, between, the truncated tail
    assert split_frames(b"") == ([], 0)
    assert split_frames(b"\xfd\x05") == ([], 1)


def test_route_datagram_by_target_with_broadcast_and_unknown() -> None:
    m = _gcs()
    to3 = mav2.MAVLink_command_long_message(3, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m)
    to9 = mav2.MAVLink_command_long_message(9, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m)
    hb = mav2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(m)
    r = route_datagram(hb + to3 + b"\x13" + to9, {1, 2, 3})
    assert r.frames == 3 and r.unknown_target == 1 and r.unparseable == 1
    assert r.per_vehicle == {1: (hb,), 2: (hb,), 3: (hb, to3)}


def test_heartbeat_frame_decodes_with_pymavlink() -> None:
    frame = heartbeat_frame(250, 240, 7)
    msg = mav2.MAVLink(None).decode(bytearray(frame))  # checks the CRC
    assert msg.get_type() == "HEARTBEAT"
    assert (msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq()) == (250, 240, 7)
    assert (msg.type, msg.autopilot, msg.system_status, msg.mavlink_version) == (6, 8, 4, 3)
    with pytest.raises(ValueError, match="sysid"):
        heartbeat_frame(256, 1, 0)


def test_x25_matches_pymavlink() -> None:
    data = bytes(range(200))
    assert x25_crc(data) == mav2.x25crc(data).crc


def test_pack_frames_cuts_only_between_frames() -> None:
    frames = [bytes([k]) * n for k, n in enumerate((3, 4, 5, 9, 1))]
    chunks = pack_frames(frames, 8)
    assert b"".join(chunks) == b"".join(frames)
    assert [len(c) for c in chunks] == [7, 5, 9, 1]
    assert pack_frames([], 8) == []
