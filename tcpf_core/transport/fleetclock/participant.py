"""A participant of the fleet clock: it advances only on phases and acknowledges each one.

A :class:`TickParticipant` is what a simulator host, an agent host or a ground-station command
runs on ``--clock sim`` (the protocol: :mod:`tcpf_core.transport.fleetclock.protocol`). Its loop
is::

    while (phase := participant.next_phase(should_stop)) is not None:
        participant.wait_delivered(phase, ...)   # what was sent to it is all here
        ...                                       # the work of the phase
        participant.ack(phase, sent)              # cumulative counts of what it sent

:class:`TickClock` is the :class:`~tcpf_core.clock.Clock` of such a process: it reads the fleet
time the host last set from a phase, so that the agent, the link and the session run the
same code as on the wall clock. :class:`FleetTime` follows the phases without taking part
(``status``, ``monitor``, ``start``, ``pace``).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from functools import partial
from typing import Any

from tcpf_core.transport.fleetclock.protocol import (
    Ack,
    ClockInfo,
    ParticipantId,
    Phase,
    PhaseKind,
    ack_key,
    authority_key,
    decode_info,
    decode_phase,
    encode_ack,
    info_key,
    phase_key,
    token_key,
)

__all__ = [
    "ClockStall",
    "FleetClockGone",
    "FleetTime",
    "ParticipantClock",
    "ParticipantStats",
    "TickClock",
    "TickParticipant",
    "UdpSource",
    "query_clock",
]


class ClockStall(RuntimeError):
    """What was sent to this participant did not arrive within the bound (keys named)."""


@dataclass
class ParticipantStats:
    """Where a participant's wall time went (the fleet clock's overhead per participant)."""

    phases: int = 0
    """Phases acknowledged."""
    phase_wait_s: float = 0.0
    """Waiting for the next phase: the other participants' work and the protocol's latency."""
    delivery_wait_s: float = 0.0
    """Waiting for what the ledger says was sent to it (normally ~0: it is already there)."""
    ack_s: float = 0.0
    """Building and publishing acknowledgements."""

    def as_dict(self) -> dict[str, float]:
        """Field → value, and the per-phase means in ms."""
        n = max(self.phases, 1)
        return {
            "phases": self.phases,
            "phase_wait_s": self.phase_wait_s,
            "delivery_wait_s": self.delivery_wait_s,
            "ack_s": self.ack_s,
            "phase_wait_ms_mean": 1e3 * self.phase_wait_s / n,
            "delivery_wait_ms_mean": 1e3 * self.delivery_wait_s / n,
            "ack_ms_mean": 1e3 * self.ack_s / n,
        }


class TickClock:
    """The fleet time as its host last set it (a :class:`~tcpf_core.clock.Clock`).

    ``monotonic()`` counts seconds from the fleet clock's epoch (tick 0), ``wall_ns()`` is the
    fleet's UTC time. It stands still between phases: waiting on it is taking part in the
    clock (:class:`TickParticipant`), so :meth:`sleep_until` is an error.
    """

    def __init__(self, epoch_ns: int = 0, t_ns: int | None = None) -> None:
        self.epoch_ns = epoch_ns
        self.t_ns = epoch_ns if t_ns is None else t_ns

    def set(self, t_ns: int, epoch_ns: int | None = None) -> None:
        """Fleet time now (UTC ns), and the epoch if known."""
        if epoch_ns is not None:
            self.epoch_ns = epoch_ns
        self.t_ns = t_ns

    def monotonic(self) -> float:
        return (self.t_ns - self.epoch_ns) * 1e-9

    def wall_ns(self) -> int:
        return self.t_ns

    def sleep_until(self, t_monotonic_s: float) -> None:
        raise RuntimeError(
            "the fleet clock stands still while its participant waits: wait for phases "
            "(TickParticipant.next_phase), not on the clock"
        )


@dataclass(frozen=True)
class UdpSource:
    """The datagrams a participant receives on loopback UDP ports, and how to read them."""

    received: Callable[[], Mapping[int, int]]
    """Local port → datagrams received so far (counted as they are read)."""
    pump: Callable[[float], None]
    """Read what is pending, waiting up to the given wall seconds for something to arrive."""


class TickParticipant:
    """Takes part in the fleet clock of ``session``'s fleet as ``who``.

    Parameters
    ----------
    session
        The process's :class:`~tcpf_core.transport.zenoh_transport.FleetSession`. Its held delivery
        is
        switched on: data samples reach their handlers only at :meth:`deliver` (the host calls
        it at the start of its phase), in a fixed order.
    who
        Role and name (unique in the fleet).
    clock
        Set to each phase's fleet time by :meth:`next_phase` (None: the caller sets it).
    stall_timeout_s
        Wall-clock bound on waiting for what the ledger says was sent to this participant.
    """

    def __init__(
        self,
        session: Any,
        who: ParticipantId,
        *,
        clock: TickClock | None = None,
        stall_timeout_s: float = 10.0,
    ) -> None:
        self.session = session
        self.who = who
        self.clock = clock
        self.stall_timeout_s = stall_timeout_s
        prefix = session.prefix
        self._phase_key = phase_key(prefix, who.role)
        self._ack_key = ack_key(prefix, who)
        self._token_key = token_key(prefix, who)
        self._cond = threading.Condition()
        self._latest: Phase | None = None
        self._done = -1  # index of the newest phase acknowledged (or skipped)
        self._last_ack: tuple[int, bytes] | None = None
        self._authority = False
        self._authority_seen = False
        self._member = False  # counted by the authority (a phase named this participant)
        self._late_rebase: set[str] = set()  # keys re-based while the current phase is under way
        self._key_cache: dict[tuple[int, int], tuple[set[str], list[str], dict[str, int]]] = {}
        self._withdraw: Callable[[], None] | None = None
        self._offset: dict[str, int] = {}  # ledger key -> count forgiven (join, departures)
        self._rebased_at = -1
        self._acked_sent: dict[str, int] = {}
        self._consumes: dict[str, bool] = {}
        self.stats = ParticipantStats()
        session.hold_delivery(True)
        session.subscribe_clock(self._phase_key, self._on_phase)
        session.watch_clock_tokens(authority_key(prefix), self._on_authority)

    # ------------------------------------------------------------------ membership

    def join(self) -> None:
        """Declare this participant: it is counted from the next phase the authority issues."""
        if self._withdraw is None:
            self._withdraw = self.session.declare_clock_token(self._token_key)

    def leave(self) -> None:
        """Withdraw: the authority stops waiting for this participant."""
        if self._withdraw is not None:
            self._withdraw()
            self._withdraw = None
        with self._cond:
            self._member = False
        self.session.hold_delivery(False)

    def _on_authority(self, _key: str, alive: bool) -> None:
        with self._cond:
            self._authority = alive
            self._authority_seen |= alive
            self._cond.notify_all()

    def _on_phase(self, _key: str, payload: bytes) -> None:
        try:
            phase = decode_phase(payload)
        except ValueError:
            return
        again = None
        with self._cond:
            if not self._member and self.who.path in phase.joined and self._withdraw is not None:
                self._member = True
            if phase.index <= self._done:
                last = self._last_ack  # the authority asks again: the ack was not seen
                if last is not None and last[0] == phase.index:
                    again = last[1]
            elif self._latest is not None and phase.index == self._latest.index:
                if phase.rebase:  # amended: a participant left during this phase
                    self._late_rebase |= set(phase.rebase)
                    self._cond.notify_all()
            elif phase.stop or (
                self._member and (self._latest is None or phase.index > self._latest.index)
            ):
                self._latest = phase
                self._cond.notify_all()
        if again is not None:
            self.session.publish_clock(self._ack_key, again)

    # ------------------------------------------------------------------ phases

    def next_phase(
        self, should_stop: Callable[[], bool] = lambda: False, *, timeout_s: float | None = None
    ) -> Phase | None:
        """The next phase this participant takes part in (others are passed over), or None
        when ``should_stop()``, the clock stopped or its authority is gone, or ``timeout_s``
        of wall time passed. Sets :attr:`clock` to the phase's fleet time."""
        t_wait = time.monotonic()
        deadline = None if timeout_s is None else t_wait + timeout_s
        takes_part = self.who.takes_part
        with self._cond:
            while True:
                p = self._latest
                if p is not None and p.index > self._done:
                    if p.stop:
                        self._done = p.index
                        self.stats.phase_wait_s += time.monotonic() - t_wait
                        return None
                    if takes_part(p.tick, p.kind):
                        break
                    self._done = p.index  # not ours: nothing to do, nothing to acknowledge
                    self._late_rebase |= set(p.rebase)  # but a departure's keys count
                if should_stop() or (self._authority_seen and not self._authority):
                    self.stats.phase_wait_s += time.monotonic() - t_wait
                    return None
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0.0:
                    self.stats.phase_wait_s += time.monotonic() - t_wait
                    return None
                self._cond.wait(0.2 if left is None else min(left, 0.2))
        self.stats.phase_wait_s += time.monotonic() - t_wait
        if self.clock is not None:
            self.clock.set(p.t_ns, p.epoch_ns)
        return p

    def wait_first_phase(self, timeout_s: float) -> bool:
        """Wait (wall time) until a phase counts this participant and set :attr:`clock` to its
        fleet time, without taking it (:meth:`next_phase` returns it); False on timeout or a
        stop."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._latest is None or self._latest.index <= self._done:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return False
                self._cond.wait(min(left, 0.2))
            p = self._latest
        if p.stop:
            return False
        if self.clock is not None:
            self.clock.set(p.t_ns, p.epoch_ns)
        return True

    def _consumed(self, key: str) -> bool:
        c = self._consumes.get(key)
        if c is None:
            c = self._consumes[key] = self.session.consumes(key)
        return c

    def wait_delivered(
        self,
        phase: Phase,
        *,
        zenoh: Callable[[str], bool] | None = None,
        udp: UdpSource | None = None,
    ) -> None:
        """Wait until everything the ledger of ``phase`` says was sent to this participant
        has arrived: the Zenoh keys its session consumes for which ``zenoh(key)`` is true, and
        the datagrams to the ports ``udp`` reads (read by its pump while waiting).

        The first phase after joining, and the keys a departed participant sent under, are
        re-based: what was sent before cannot be waited for.

        Raises
        ------
        ClockStall
            After :attr:`stall_timeout_s` with something still missing (each key: received,
            expected).
        """
        t_wait = time.monotonic()
        ledger = phase.ledger
        if udp is not None:
            udp.pump(0.0)  # read what is there already (its senders are idle in this phase)
        zkeys, ukeys = self._keys_of(ledger, zenoh, udp)
        first = self._rebased_at < 0
        if first or phase.rebase:
            got = self._counts(zkeys, ukeys, udp)
            for k in zkeys + list(ukeys):
                if first or k in phase.rebase:
                    self._offset[k] = max(self._offset.get(k, 0), ledger[k] - got.get(k, 0))
            self._rebased_at = phase.index
        off = self._offset
        need = {k: ledger[k] - off.get(k, 0) for k in zkeys + list(ukeys)}
        zneed = {k: need[k] for k in zkeys}
        deadline = t_wait + self.stall_timeout_s
        while True:
            got = self._counts(zkeys, ukeys, udp)
            if self._late_rebase:
                with self._cond:
                    late, self._late_rebase = self._late_rebase, set()
                for k in late & set(need):
                    off[k] = max(off.get(k, 0), ledger[k] - got.get(k, 0))
                    need[k] = ledger[k] - off[k]
                    if k in zneed:
                        zneed[k] = need[k]
            missing = {k: (got.get(k, 0), n) for k, n in need.items() if got.get(k, 0) < n}
            if not missing:
                self.stats.delivery_wait_s += time.monotonic() - t_wait
                return
            left = deadline - time.monotonic()
            if left <= 0.0:
                detail = ", ".join(f"{k}: {g} of {n}" for k, (g, n) in sorted(missing.items()))
                raise ClockStall(
                    f"{self.who.describe()}: at tick {phase.tick} ({phase.kind.name}) what the "
                    f"ledger says was sent did not arrive within {self.stall_timeout_s:g} s "
                    f"({detail})"
                )
            if udp is not None and any(k in ukeys for k in missing):
                udp.pump(min(left, 0.05))
            else:
                self.session.wait_received(partial(_all_reached, zneed), min(left, 0.2))

    def _keys_of(
        self,
        ledger: Mapping[str, int],
        zenoh: Callable[[str], bool] | None,
        udp: UdpSource | None,
    ) -> tuple[list[str], dict[str, int]]:
        """The ledger keys this participant waits for (Zenoh keys; UDP key → port), cached
        while the ledger's keys and the filters stay the same (they do, tick after tick)."""
        sig = (id(zenoh), id(udp))
        hit = self._key_cache.get(sig)
        if hit is not None and hit[0] == ledger.keys():
            return hit[1], hit[2]
        zkeys = (
            [k for k in ledger if k.startswith("z:") and self._consumed(k) and zenoh(k)]
            if zenoh is not None
            else []
        )
        ukeys: dict[str, int] = {}
        if udp is not None:
            ports = udp.received()
            ukeys = {k: int(k[4:]) for k in ledger if k.startswith("udp:")}
            ukeys = {k: port for k, port in ukeys.items() if port in ports}
        self._key_cache[sig] = (set(ledger), zkeys, ukeys)
        return zkeys, ukeys

    def _counts(
        self, zkeys: Iterable[str], ukeys: Mapping[str, int], udp: UdpSource | None
    ) -> dict[str, int]:
        out: dict[str, int] = {}
        if zkeys:
            rx = self.session.ledger_received()
            out.update({k: rx.get(k, 0) for k in zkeys})
        if ukeys and udp is not None:
            ports = udp.received()
            out.update({k: ports.get(p, 0) for k, p in ukeys.items()})
        return out

    def deliver(self, phase: Phase | None = None) -> int:
        """Hand the held Zenoh samples to their handlers (the session's ``deliver_held``);
        how many. With ``phase``, of every key on its ledger only what the ledger counts."""
        if phase is None:
            return int(self.session.deliver_held())
        off = self._offset
        upto = {k: n - off.get(k, 0) for k, n in phase.ledger.items() if k.startswith("z:")}
        return int(self.session.deliver_held(upto))

    def ack(self, phase: Phase, sent: Mapping[str, int] | None = None) -> None:
        """This participant's work for ``phase`` is done: publish its acknowledgement with
        the counts its session sent, plus ``sent`` (its datagrams: ``udp:<port>``)."""
        t_ack = time.monotonic()
        counts = self.session.ledger_sent()
        if sent:
            counts.update(sent)
        prev = self._acked_sent
        delta = {k: n for k, n in counts.items() if prev.get(k) != n}
        self._acked_sent = counts
        payload = encode_ack(Ack(phase.tick, phase.kind, delta))
        with self._cond:
            self._done = phase.index
            self._last_ack = (phase.index, payload)
        self.session.publish_clock(self._ack_key, payload)
        st = self.stats
        st.phases += 1
        st.ack_s += time.monotonic() - t_ack


def _all_reached(need: Mapping[str, int], got: Mapping[str, int]) -> bool:
    return all(got.get(k, 0) >= n for k, n in need.items())


class FleetClockGone(RuntimeError):
    """The fleet clock stopped (its reason) or its authority is gone."""


class ParticipantClock:
    """A ground station's :class:`~tcpf_core.clock.WaitClock` on the fleet clock: waiting is
    taking part (``tcpf-gcs mission run`` on a ``--clock sim`` fleet).

    Between waits it *holds* the phase it is in (the fleet does not advance: what it decides
    and sends belongs to that phase); :meth:`wait_until` acknowledges it, takes the next
    VEHICLES phase with everything the agents published in the AGENTS phase before it, and
    evaluates the condition — once per tick of the fleet.
    """

    query_slack_s = 300.0
    """A command's Zenoh query may take this much longer in wall time than its timeout in
    fleet time (a loaded machine runs the fleet slower than real time)."""

    def __init__(self, participant: TickParticipant, *, join_timeout_s: float = 30.0) -> None:
        if participant.clock is None:
            participant.clock = TickClock()
        self.participant = participant
        self._tick_clock = participant.clock
        self._holding: Phase | None = None
        participant.join()
        self._take(join_timeout_s)

    def _take(self, timeout_s: float | None = None) -> None:
        p = self.participant
        phase = p.next_phase(timeout_s=timeout_s if timeout_s is not None else None)
        if phase is None:
            raise FleetClockGone(
                f"{p.who.describe()}: the fleet clock stopped or is gone (no next phase)"
            )
        p.wait_delivered(phase, zenoh=lambda _key: True)
        p.deliver(phase)
        self._holding = phase

    def monotonic(self) -> float:
        return self._tick_clock.monotonic()

    def wall_ns(self) -> int:
        return self._tick_clock.wall_ns()

    def sleep_until(self, t_monotonic_s: float) -> None:
        self.wait_until(lambda: False, t_monotonic_s - self.monotonic())

    def wait_until(self, done: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
        end = self.monotonic() + timeout_s
        while not done():
            if self.monotonic() >= end:
                return False
            self._advance()
        return True

    def sleep(self, duration_s: float) -> None:
        self.wait_until(lambda: False, duration_s)

    def _advance(self) -> None:
        held = self._holding
        if held is not None:
            self._holding = None
            self.participant.ack(held)
        self._take()

    def close(self) -> None:
        """Acknowledge the phase held and leave the clock (the fleet goes on without us)."""
        held, self._holding = self._holding, None
        try:
            if held is not None:
                self.participant.ack(held)
        finally:
            self.participant.leave()


class FleetTime:
    """The fleet's time, followed from the phases without taking part (a
    :class:`~tcpf_core.clock.Clock`): what ``status``, ``monitor``, ``start`` and ``pace`` read
    on ``--clock sim``. Before the first phase it reads the authority's info."""

    stuck_s = 30.0
    """Wall seconds without a phase after which a wait gives up (the clock stopped)."""

    def __init__(self, session: Any, info: ClockInfo) -> None:
        self.info = info
        self._t_ns = info.epoch_ns + info.tick * info.step_ns
        self._epoch_ns = info.epoch_ns
        self._cond = threading.Condition()
        session.subscribe_clock(phase_key(session.prefix, "vehicle"), self._on_phase)

    def _on_phase(self, _key: str, payload: bytes) -> None:
        try:
            p = decode_phase(payload)
        except ValueError:
            return
        with self._cond:
            if p.t_ns > self._t_ns:
                self._t_ns = p.t_ns
                self._cond.notify_all()

    def monotonic(self) -> float:
        with self._cond:
            return (self._t_ns - self._epoch_ns) * 1e-9

    def wall_ns(self) -> int:
        with self._cond:
            return self._t_ns

    def sleep_until(self, t_monotonic_s: float) -> None:
        """Wait until the fleet reaches ``t_monotonic_s`` (see :meth:`wait_until`)."""
        self.wait_until(lambda: False, t_monotonic_s - self.monotonic())

    def wait_until(self, done: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
        """Poll ``done()`` every ``poll_s`` of wall time until it holds (True) or the fleet's
        time has advanced ``timeout_s`` (False). A fleet clock that stops advancing (stopped,
        or no participant left) ends the wait after ``stuck_s`` of wall time."""
        end = self.monotonic() + timeout_s
        last, last_wall = self.wall_ns(), time.monotonic()
        while not done():
            if self.monotonic() >= end:
                return False
            time.sleep(poll_s)
            now = self.wall_ns()
            if now != last:
                last, last_wall = now, time.monotonic()
            elif time.monotonic() - last_wall > self.stuck_s:
                return False
        return True

    def sleep(self, duration_s: float) -> None:
        self.wait_until(lambda: False, duration_s)


def query_clock(session: Any, timeout_s: float = 1.0) -> ClockInfo | None:
    """The fleet clock's info, or None when the fleet runs on the wall clock (no authority
    answers)."""
    payload = session.query_clock_info(info_key(session.prefix), timeout_s)
    if payload is None:
        return None
    try:
        return decode_info(payload)
    except ValueError:
        return None


def phase_name(p: Phase) -> str:
    """``tick 12 AGENTS``: for messages."""
    return f"tick {p.tick} {PhaseKind(p.kind).name}"
