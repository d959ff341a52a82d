"""The fleet clock's wire protocol: round trips, malformed input named, roles and strides."""

from __future__ import annotations

import pytest

from tcpf_core.transport.fleetclock.protocol import (
    PHASES_OF_ROLE,
    STRIDE_OF_ROLE,
    Ack,
    ClockInfo,
    ParticipantId,
    Phase,
    PhaseKind,
    ack_key,
    decode_ack,
    decode_info,
    decode_phase,
    encode_ack,
    encode_info,
    encode_phase,
    parse_token_key,
    participant_name,
    phase_key,
    roles_in,
    token_key,
)

PREFIX = "tcpf/f"


def test_phase_round_trip() -> None:
    p = Phase(
        tick=12,
        kind=PhaseKind.AGENTS,
        t_ns=1_800_000_000_130_000_000,
        step_ns=10_000_000,
        epoch_ns=1_800_000_000_000_000_000,
        ledger={"udp:14580": 7, "z:3/coord": 12},
        rebase=("z:2/coord",),
        stop="",
        joined=("gcs/gcs-300",),
    )
    assert decode_phase(encode_phase(p)) == p
    assert p.index == 25
    stop = Phase(1, PhaseKind.VEHICLES, 0, 1, stop="agent 'a' hung")
    assert decode_phase(encode_phase(stop)).stop == "agent 'a' hung"


def test_ack_and_info_round_trip() -> None:
    a = Ack(3, PhaseKind.VEHICLES, {"udp:14540": 9})
    assert decode_ack(encode_ack(a)) == a
    i = ClockInfo("sim", None, 10_000_000, 5, 77, ("agent/agent-1", "vehicle/vehicle-1"))
    assert decode_info(encode_info(i)) == i
    assert decode_info(encode_info(ClockInfo("sim", 2.5, 1, 0, 0))).speed == 2.5


@pytest.mark.parametrize(
    ("payload", "named"),
    [
        (b"not json", "malformed clock phase"),
        (b"[1, 2]", "not an object"),
        (b'{"k": "1", "p": 0, "t": 0, "dt": 1, "e": 0}', "'k' must be an integer"),
        (b'{"k": 1, "p": 7, "t": 0, "dt": 1, "e": 0}', "unknown phase 7"),
        (b'{"k": 1, "p": 0, "t": 0, "dt": 1, "e": 0, "l": {"a": -1}}', "'l' must map"),
        (b'{"k": 1, "p": 0, "t": 0, "dt": 1, "e": 0, "l": {"a": true}}', "'l' must map"),
        (b'{"k": 1, "p": 0, "t": 0, "dt": 1, "e": 0, "rb": "x"}', "'rb' must be a list"),
        (b'{"k": 1, "p": 0, "t": 0, "dt": 1, "e": 0, "stop": 3}', "'stop' must be text"),
    ],
)
def test_malformed_phases_are_refused_naming_the_field(payload: bytes, named: str) -> None:
    with pytest.raises(ValueError, match=named):
        decode_phase(payload)


def test_malformed_acks_and_infos_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown phase"):
        decode_ack(b'{"k": 1, "p": 2, "s": {}}')
    with pytest.raises(ValueError, match="'s' must map"):
        decode_ack(b'{"k": 1, "p": 0, "s": []}')
    with pytest.raises(ValueError, match="'speed'"):
        decode_info(b'{"mode": "sim", "speed": "fast", "dt": 1, "epoch": 0, "k": 0}')


def test_participants_are_named_and_validated() -> None:
    who = ParticipantId("agent", "agents-1-5")
    assert who.path == "agent/agents-1-5"
    assert who.describe() == "agent 'agents-1-5'"
    with pytest.raises(ValueError, match="role must be one of"):
        ParticipantId("pilot", "x")
    with pytest.raises(ValueError, match="letters, digits"):
        ParticipantId("gcs", "a/b")
    assert participant_name("vehicle", [3]) == "vehicle-3"
    assert participant_name("agent", [1, 2, 3]) == "agents-1-3"


def test_token_and_ack_keys_parse_back_and_foreign_keys_do_not() -> None:
    who = ParticipantId("vehicle", "vehicle-2")
    assert parse_token_key(PREFIX, token_key(PREFIX, who)) == who
    assert parse_token_key(PREFIX, ack_key(PREFIX, who)) == who
    assert parse_token_key(PREFIX, f"{PREFIX}/@clock/p/vehicle") is None
    assert parse_token_key(PREFIX, f"{PREFIX}/@clock/p/boss/x") is None
    assert parse_token_key("tcpf/other", token_key(PREFIX, who)) is None
    assert phase_key(PREFIX, "agent") == f"{PREFIX}/@clock/phase/agent"


def test_roles_take_part_in_their_phases_at_their_stride() -> None:
    assert STRIDE_OF_ROLE["gcs"] == 10
    v, a, g = (ParticipantId(r, "x") for r in ("vehicle", "agent", "gcs"))
    for k in range(30):
        assert v.takes_part(k, PhaseKind.VEHICLES) and not v.takes_part(k, PhaseKind.AGENTS)
        assert a.takes_part(k, PhaseKind.AGENTS) and not a.takes_part(k, PhaseKind.VEHICLES)
        assert g.takes_part(k, PhaseKind.VEHICLES) == (k % 10 == 0)
        assert not g.takes_part(k, PhaseKind.AGENTS)
        for kind in PhaseKind:
            expected = {r for r in PHASES_OF_ROLE if ParticipantId(r, "x").takes_part(k, kind)}
            assert set(roles_in(k, kind)) == expected
