"""The fleet clock's wire protocol: phases, acknowledgements, participants (pure, no I/O).

On ``--clock sim`` a fleet's time is a sequence of *ticks* of ``step_ns`` (one agent period,
10 ms for 100 Hz agents). The clock authority runs each tick ``k`` as two *phases*:

``VEHICLES`` (phase 0 of tick ``k``)
    Fleet time is ``t_k = epoch + k·step``. Simulated vehicles take the MAVLink their agents
    sent in the previous AGENTS phase, step their physics to ``t_{k+1}`` and send their
    telemetry. Ground stations (every tenth tick: :data:`STRIDE_OF_ROLE`) take the Zenoh
    messages the agents published (telemetry, events, command replies), decide and send
    their commands.
``AGENTS`` (phase 1 of tick ``k``)
    Fleet time is ``t_{k+1}``. Agents take the MAVLink their vehicles sent in the VEHICLES
    phase, the commands sent in it and their peers' γ and pace of the previous AGENTS phase,
    tick once, send their setpoints and publish γ and telemetry.

So nobody sends MAVLink or commands that another participant is reading at the same time, and
a tick of the fleet is a round of the lockstep harness (physics, then every agent, then
delivery). The agents' Zenoh samples do cross while their peers tick: each is held by its
receiving session and handed over by the ledger's count for its key (only what the ledger
says was sent by the previous AGENTS phase), in a fixed order.

**Delivery ledger.** Every acknowledgement carries the sender's cumulative count of what it
sent, per *ledger key*: ``udp:<port>`` for datagrams sent to a loopback UDP port, ``z:<key>``
for Zenoh messages on ``tcpf/<fleet>/<key>`` (publications, command queries) and
``z:reply/<ground station id>`` for command replies. The authority sums them over participants
and puts the totals in the next phase message; before a participant works on a phase it waits
until it has *received* at least that many on every key it consumes. What is sent during a
phase is therefore consumed, all of it, in the next phase of its consumer — whatever the
kernel, Zenoh's queues or the scheduler did meanwhile — and a datagram or sample that never
arrives stops the fleet with its key named instead of silently changing the flight.

Messages are compact JSON (a few hundred bytes at n = 5) on verbatim keys
``tcpf/<fleet>/@clock/...``, which the fleet's ``**`` data subscribers never match.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntEnum

__all__ = [
    "PHASES_OF_ROLE",
    "STRIDE_OF_ROLE",
    "Ack",
    "ClockInfo",
    "ParticipantId",
    "Phase",
    "PhaseKind",
    "ack_key",
    "authority_key",
    "clock_prefix",
    "decode_ack",
    "decode_info",
    "decode_phase",
    "encode_ack",
    "encode_info",
    "encode_phase",
    "info_key",
    "parse_token_key",
    "participant_name",
    "phase_key",
    "roles_in",
    "token_key",
    "udp_key",
]


class PhaseKind(IntEnum):
    """The two phases of a tick."""

    VEHICLES = 0
    AGENTS = 1


PHASES_OF_ROLE: dict[str, frozenset[PhaseKind]] = {
    "vehicle": frozenset({PhaseKind.VEHICLES}),
    "agent": frozenset({PhaseKind.AGENTS}),
    "gcs": frozenset({PhaseKind.VEHICLES}),
}
"""The phases each role acknowledges."""

STRIDE_OF_ROLE: dict[str, int] = {"vehicle": 1, "agent": 1, "gcs": 10}
"""Every how many ticks a role takes part: a ground station decides on telemetry that comes
at 10 Hz, so it follows the fleet every 10th tick (100 ms of fleet time at 100 Hz agents),
and a tick costs the fleet one participant less the nine others."""

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


@dataclass(frozen=True, order=True)
class ParticipantId:
    """Who takes part in the clock: a role and a name unique in the fleet (``vehicle-3``)."""

    role: str
    name: str

    def __post_init__(self) -> None:
        if self.role not in PHASES_OF_ROLE:
            raise ValueError(
                f"clock participant role must be one of {sorted(PHASES_OF_ROLE)}, got {self.role!r}"
            )
        if not _NAME.match(self.name):
            raise ValueError(
                f"clock participant name {self.name!r}: letters, digits, '_', '.', '-' only "
                "(at most 64, not starting with a punctuation mark)"
            )

    @property
    def phases(self) -> frozenset[PhaseKind]:
        """The kinds of phase this participant acknowledges."""
        return PHASES_OF_ROLE[self.role]

    def takes_part(self, tick: int, kind: PhaseKind) -> bool:
        """Whether this participant acknowledges the phase ``kind`` of tick ``tick``."""
        return kind in PHASES_OF_ROLE[self.role] and tick % STRIDE_OF_ROLE[self.role] == 0

    def describe(self) -> str:
        """``agent 'agent-3'``: for messages."""
        return f"{self.role} {self.name!r}"

    @property
    def path(self) -> str:
        """``role/name``."""
        return f"{self.role}/{self.name}"


def participant_name(role: str, vehicle_ids: list[int]) -> str:
    """The name of a simulator (``role = "vehicle"``) or agent process on the clock:
    ``vehicle-3``, or ``vehicles-1-5`` for the co-hosted vehicles 1 to 5."""
    if len(vehicle_ids) == 1:
        return f"{role}-{vehicle_ids[0]}"
    return f"{role}s-{vehicle_ids[0]}-{vehicle_ids[-1]}"


def clock_prefix(fleet_prefix: str) -> str:
    """``tcpf/<fleet>/@clock``: verbatim, so that ``tcpf/<fleet>/**`` never matches it."""
    return f"{fleet_prefix}/@clock"


def phase_key(fleet_prefix: str, role: str) -> str:
    """Where the authority publishes the phases ``role`` takes part in (and every stop): a
    participant is woken only by its own phases."""
    return f"{clock_prefix(fleet_prefix)}/phase/{role}"


def roles_in(tick: int, kind: PhaseKind) -> tuple[str, ...]:
    """The roles that take part in phase ``kind`` of tick ``tick``."""
    return tuple(
        r for r, kinds in PHASES_OF_ROLE.items() if kind in kinds and tick % STRIDE_OF_ROLE[r] == 0
    )


def ack_key(fleet_prefix: str, who: ParticipantId) -> str:
    """Where ``who`` acknowledges phases."""
    return f"{clock_prefix(fleet_prefix)}/ack/{who.role}/{who.name}"


def token_key(fleet_prefix: str, who: ParticipantId) -> str:
    """``who``'s liveliness token: it takes part while the token lives."""
    return f"{clock_prefix(fleet_prefix)}/p/{who.role}/{who.name}"


def authority_key(fleet_prefix: str) -> str:
    """The authority's liveliness token: participants leave their loops when it goes."""
    return f"{clock_prefix(fleet_prefix)}/authority"


def info_key(fleet_prefix: str) -> str:
    """The authority's queryable: what clock the fleet runs on, and where it is."""
    return f"{clock_prefix(fleet_prefix)}/info"


def parse_token_key(fleet_prefix: str, key: str) -> ParticipantId | None:
    """The participant of a token (or an ack) key, or None if it is not one."""
    for middle in ("p", "ack"):
        head = f"{clock_prefix(fleet_prefix)}/{middle}/"
        if key.startswith(head):
            parts = key[len(head) :].split("/")
            if len(parts) == 2:
                try:
                    return ParticipantId(parts[0], parts[1])
                except ValueError:
                    return None
    return None


def udp_key(port: int) -> str:
    """Ledger key of the datagrams sent to loopback UDP ``port``."""
    return f"udp:{port}"


@dataclass(frozen=True)
class Phase:
    """One phase of the fleet clock, as the authority publishes it."""

    tick: int
    """k: the tick this phase belongs to (0, 1, ...)."""
    kind: PhaseKind
    t_ns: int
    """Fleet time during the phase (UTC ns): t_k in VEHICLES, t_{k+1} in AGENTS."""
    step_ns: int
    """Length of a tick, ns (the vehicles' VEHICLES phase steps their physics by it)."""
    epoch_ns: int = 0
    """UTC ns of fleet time 0 (t_0): a participant's monotonic clock counts from it."""
    ledger: Mapping[str, int] = field(default_factory=dict)
    """Ledger key → everything the participants had sent under it by their last acks."""
    rebase: tuple[str, ...] = ()
    """Keys a departed participant sent under: received counts are re-based on them (what
    it sent after its last acknowledgement, or never flushed, is not waited for)."""
    stop: str = ""
    """Non-empty: the clock stops (the reason); participants leave their loops."""
    joined: tuple[str, ...] = ()
    """``role/name`` of the participants counted from this phase on (a participant that
    joins works from the first phase that names it)."""

    @property
    def index(self) -> int:
        """Position of the phase in the sequence of all phases (2k + kind)."""
        return 2 * self.tick + int(self.kind)


@dataclass(frozen=True)
class Ack:
    """A participant's acknowledgement of one phase: its work for it is done."""

    tick: int
    kind: PhaseKind
    sent: Mapping[str, int] = field(default_factory=dict)
    """Cumulative counts sent per ledger key (only the keys changed since the previous ack of
    the same participant need be present)."""


@dataclass(frozen=True)
class ClockInfo:
    """The authority's answer to an info query."""

    mode: str
    """``sim``."""
    speed: float | None
    """Fleet seconds per wall second it holds to; None: as fast as acknowledgements allow."""
    step_ns: int
    epoch_ns: int
    """UTC ns of fleet time 0 (tick 0)."""
    tick: int
    """The latest tick issued."""
    participants: tuple[str, ...] = ()
    """``role/name`` of every participant counted now."""
    joining: tuple[str, ...] = ()
    """``role/name`` of the participants seen (their tokens) but not counted yet: they are
    counted from the next phase."""


def _dumps(doc: dict[str, object]) -> bytes:
    return json.dumps(doc, separators=(",", ":")).encode()


def _loads(payload: bytes, what: str) -> dict[str, object]:
    try:
        doc = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"malformed clock {what}: {exc}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"malformed clock {what}: not an object")
    return doc


def _int(doc: Mapping[str, object], key: str, what: str) -> int:
    v = doc.get(key)
    if not isinstance(v, int) or isinstance(v, bool):
        raise ValueError(f"malformed clock {what}: {key!r} must be an integer, got {v!r}")
    return v


def _counts(doc: Mapping[str, object], key: str, what: str) -> dict[str, int]:
    v = doc.get(key, {})
    if not isinstance(v, dict) or not all(
        isinstance(k, str) and isinstance(n, int) and not isinstance(n, bool) and n >= 0
        for k, n in v.items()
    ):
        raise ValueError(f"malformed clock {what}: {key!r} must map keys to counts")
    return v


def encode_phase(p: Phase) -> bytes:
    """The wire form of a phase."""
    doc: dict[str, object] = {
        "k": p.tick,
        "p": int(p.kind),
        "t": p.t_ns,
        "dt": p.step_ns,
        "e": p.epoch_ns,
        "l": dict(p.ledger),
    }
    if p.rebase:
        doc["rb"] = list(p.rebase)
    if p.stop:
        doc["stop"] = p.stop
    if p.joined:
        doc["j"] = list(p.joined)
    return _dumps(doc)


def decode_phase(payload: bytes) -> Phase:
    """A phase from its wire form (ValueError naming what is wrong)."""
    doc = _loads(payload, "phase")
    kind = _int(doc, "p", "phase")
    if kind not in (0, 1):
        raise ValueError(f"malformed clock phase: unknown phase {kind}")
    rebase = doc.get("rb", [])
    joined = doc.get("j", [])
    stop = doc.get("stop", "")
    for name, v in (("rb", rebase), ("j", joined)):
        if not isinstance(v, list) or not all(isinstance(k, str) for k in v):
            raise ValueError(f"malformed clock phase: {name!r} must be a list of text")
    if not isinstance(stop, str):
        raise ValueError("malformed clock phase: 'stop' must be text")
    return Phase(
        tick=_int(doc, "k", "phase"),
        kind=PhaseKind(kind),
        t_ns=_int(doc, "t", "phase"),
        step_ns=_int(doc, "dt", "phase"),
        epoch_ns=_int(doc, "e", "phase"),
        ledger=_counts(doc, "l", "phase"),
        rebase=tuple(rebase),
        stop=stop,
        joined=tuple(joined),
    )


def encode_ack(a: Ack) -> bytes:
    """The wire form of an acknowledgement."""
    return _dumps({"k": a.tick, "p": int(a.kind), "s": dict(a.sent)})


def decode_ack(payload: bytes) -> Ack:
    """An acknowledgement from its wire form (ValueError naming what is wrong)."""
    doc = _loads(payload, "ack")
    kind = _int(doc, "p", "ack")
    if kind not in (0, 1):
        raise ValueError(f"malformed clock ack: unknown phase {kind}")
    return Ack(_int(doc, "k", "ack"), PhaseKind(kind), _counts(doc, "s", "ack"))


def encode_info(i: ClockInfo) -> bytes:
    """The wire form of the authority's info."""
    return _dumps(
        {
            "mode": i.mode,
            "speed": i.speed,
            "dt": i.step_ns,
            "epoch": i.epoch_ns,
            "k": i.tick,
            "who": list(i.participants),
            "joining": list(i.joining),
        }
    )


def decode_info(payload: bytes) -> ClockInfo:
    """The authority's info from its wire form (ValueError naming what is wrong)."""
    doc = _loads(payload, "info")
    speed = doc.get("speed")
    if speed is not None and not isinstance(speed, int | float):
        raise ValueError("malformed clock info: 'speed' must be a number or null")
    who = doc.get("who", [])
    joining = doc.get("joining", [])
    if not isinstance(who, list) or not isinstance(joining, list):
        raise ValueError("malformed clock info: 'who' and 'joining' must be lists")
    return ClockInfo(
        mode=str(doc.get("mode", "")),
        speed=float(speed) if speed is not None else None,
        step_ns=_int(doc, "dt", "info"),
        epoch_ns=_int(doc, "epoch", "info"),
        tick=_int(doc, "k", "info"),
        participants=tuple(str(w) for w in who),
        joining=tuple(str(w) for w in joining),
    )
