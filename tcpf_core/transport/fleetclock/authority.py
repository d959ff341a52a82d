"""The fleet clock's authority: it issues phases and waits for every participant's ack.

:class:`ClockAuthority` runs in the fleet's router process (``tcpf-fleet router
--clock-fleet``, started by ``tcpf-fleet up --clock sim``), on the router's own session, so
that a phase reaches the participants and their acknowledgements come back across one router
hop. It waits until every expected participant has joined (liveliness tokens
``@clock/p/<role>/<name>``), then runs tick after tick: it publishes a phase with the delivery
ledger, waits until each participant counted in it has acknowledged (asking again every
second), adds what they report to the ledger, and goes on — with ``speed`` no faster than that
many fleet seconds per wall second.

Membership changes only between phases. A participant whose token goes (its process ended) is
dropped at once, its keys re-based in the next phase, and the fleet goes on as a real fleet
does when a companion computer dies. A participant that is alive but does not acknowledge
within ``ack_timeout_s`` is a fault of the simulation: the authority names it and its role,
publishes a final phase that stops every participant, and returns the reason — the fleet never
silently slows or diverges.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from tcpf_core.transport.fleetclock.protocol import (
    PHASES_OF_ROLE,
    ClockInfo,
    ParticipantId,
    Phase,
    PhaseKind,
    authority_key,
    clock_prefix,
    decode_ack,
    encode_info,
    encode_phase,
    info_key,
    parse_token_key,
    phase_key,
    roles_in,
)

__all__ = ["AuthorityStats", "ClockAuthority", "ClockStopped"]

_ASK_AGAIN_S = 1.0


class ClockStopped(RuntimeError):
    """The clock stopped because a participant failed (the message names it)."""


@dataclass
class AuthorityStats:
    """What the authority measured."""

    ticks: int = 0
    phases: int = 0
    acks: int = 0
    asked_again: int = 0
    wall_s: float = 0.0
    """Wall time from tick 0 to the end."""
    fleet_s: float = 0.0
    """Fleet time advanced, s."""
    pacing_s: float = 0.0
    """Wall time spent holding to ``speed``."""
    joined: list[str] = field(default_factory=list)
    left: list[str] = field(default_factory=list)

    @property
    def real_time_factor(self) -> float:
        """Fleet seconds per wall second over the run (NaN before tick 1)."""
        return float("nan") if self.wall_s <= 0 else self.fleet_s / self.wall_s

    def as_dict(self) -> dict[str, object]:
        """Field → value, with the real-time factor."""
        return {**asdict(self), "real_time_factor": self.real_time_factor}


class ClockAuthority:
    """Issues the phases of a fleet's clock (see the module docstring).

    Parameters
    ----------
    session
        A :class:`~tcpf_core.transport.zenoh_transport.FleetSession` of the fleet.
    step_ns
        Length of a tick (one agent period), ns.
    speed
        Fleet seconds per wall second at most; None: as fast as acknowledgements allow.
    expect
        Participants to wait for before tick 0.
    ack_timeout_s
        Wall-clock bound on one participant's acknowledgement of one phase.
    join_timeout_s
        Wall-clock bound on the expected participants joining.
    epoch_ns
        UTC ns of fleet time 0 (default: the wall clock at construction, to the ms).
    log
        Where to say what happens (joins, departures, the stop).
    """

    def __init__(
        self,
        session: Any,
        *,
        step_ns: int,
        speed: float | None = None,
        expect: Iterable[ParticipantId] = (),
        ack_timeout_s: float = 10.0,
        join_timeout_s: float = 60.0,
        epoch_ns: int | None = None,
        log: Callable[[str], None] = lambda _text: None,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        if step_ns <= 0:
            raise ValueError(f"step_ns must be > 0, got {step_ns}")
        if speed is not None and not speed > 0:
            raise ValueError(f"speed must be > 0 (or None: as fast as possible), got {speed}")
        self.session = session
        self.step_ns = step_ns
        self.speed = speed
        self.expect = frozenset(expect)
        self.ack_timeout_s = ack_timeout_s
        self.join_timeout_s = join_timeout_s
        self.epoch_ns = (time.time_ns() // 1_000_000) * 1_000_000 if epoch_ns is None else epoch_ns
        self._log = log
        self._wall = wall
        prefix = session.prefix
        self._prefix = prefix
        self._phase_keys = {r: phase_key(prefix, r) for r in PHASES_OF_ROLE}
        self._cond = threading.Condition()
        self._alive: set[ParticipantId] = set()  # tokens seen now
        self._members: set[ParticipantId] = set()  # counted in the current phase
        self._pending: set[ParticipantId] = set()
        self._current: Phase | None = None
        self._sent: dict[ParticipantId, dict[str, int]] = {}
        self._ledger: dict[str, int] = {}
        self._rebase: set[str] = set()
        self._departed: list[ParticipantId] = []
        self._next: tuple[int, PhaseKind] | None = None  # the phase to issue after the current
        self._payload: tuple[bytes, tuple[str, ...]] = (b"", ())  # current phase, its keys
        self._issued_at = self._asked_at = 0.0
        self._held_until: float | None = None  # paced: the next tick is issued at this time
        self._held_since = 0.0
        self._wall0 = 0.0
        self._max_ticks: int | None = None
        self._finished = False
        self._idle = False  # no participant left: the clock waits for one to join
        self.stats = AuthorityStats()
        self._withdraw = session.declare_clock_token(authority_key(prefix))
        session.watch_clock_tokens(f"{clock_prefix(prefix)}/p/*/*", self._on_token)
        session.subscribe_clock(f"{clock_prefix(prefix)}/ack/*/*", self._on_ack)
        session.serve_clock_info(info_key(prefix), self._info)

    # ------------------------------------------------------------------ callbacks

    def _on_token(self, key: str, alive: bool) -> None:
        who = parse_token_key(self._prefix, key)
        if who is None:
            return
        items: list[tuple[bytes, tuple[str, ...]]] = []
        with self._cond:
            if alive:
                self._alive.add(who)
                if self._idle:
                    self._idle = False
                    items += self._advance_locked()
            else:
                self._alive.discard(who)
                if who in self._members:
                    self._members.discard(who)
                    self._departed.append(who)
                    # Its counts stay in the ledger's sums; a new process of the same name
                    # counts from zero again.
                    keys = set(self._sent.pop(who, {}))
                    self._rebase |= keys
                    cur = self._current
                    if cur is not None and keys:
                        # Participants may be waiting, in the phase under way, for what it
                        # announced and never sent: tell them now (the same phase, re-based).
                        amended = replace(cur, rebase=tuple(sorted(keys | set(cur.rebase))))
                        self._current = amended
                        self._payload = (encode_phase(amended), tuple(self._phase_keys.values()))
                        items.append(self._payload)
                    if who in self._pending:
                        self._pending.discard(who)
                        if not self._pending and cur is not None:
                            items += self._advance_locked()
            self._cond.notify_all()
        self._publish(items)

    def _on_ack(self, key: str, payload: bytes) -> None:
        who = parse_token_key(self._prefix, key)
        if who is None:
            return
        try:
            ack = decode_ack(payload)
        except ValueError:
            return
        nxt: list[tuple[bytes, tuple[str, ...]]] = []
        with self._cond:
            if who not in self._members:
                return  # not counted (yet, or any more): what it reports is not waited for
            mine = self._sent.setdefault(who, {})
            ledger = self._ledger
            for k, n in ack.sent.items():
                old = mine.get(k, 0)
                if n > old:
                    mine[k] = n
                    ledger[k] = ledger.get(k, 0) + (n - old)
            cur = self._current
            if (
                cur is not None
                and ack.tick == cur.tick
                and ack.kind == cur.kind
                and who in self._pending
            ):
                self._pending.discard(who)
                self.stats.acks += 1
                if not self._pending:
                    # The next phase goes out from here, on the acknowledgement's own thread:
                    # waking the main thread for it would add a thread hop to every phase.
                    nxt = self._advance_locked()
                    self._cond.notify_all()
        self._publish(nxt)

    def _info(self) -> bytes:
        with self._cond:
            cur = self._current
            return encode_info(
                ClockInfo(
                    mode="sim",
                    speed=self.speed,
                    step_ns=self.step_ns,
                    epoch_ns=self.epoch_ns,
                    tick=cur.tick if cur is not None else 0,
                    participants=tuple(sorted(p.path for p in self._members)),
                    joining=tuple(sorted(p.path for p in self._alive - self._members)),
                )
            )

    # ------------------------------------------------------------------ the loop

    def wait_for_participants(self, should_stop: Callable[[], bool]) -> bool:
        """Wait until every expected participant has joined (False: stopped first).

        Raises
        ------
        ClockStopped
            When some have not joined within ``join_timeout_s`` (named).
        """
        deadline = self._wall() + self.join_timeout_s
        with self._cond:
            while not self.expect <= self._alive:
                if should_stop():
                    return False
                if self._wall() > deadline:
                    missing = ", ".join(p.describe() for p in sorted(self.expect - self._alive))
                    raise ClockStopped(
                        f"fleet clock: {missing} did not join within {self.join_timeout_s:g} s"
                    )
                self._cond.wait(0.1)
        return True

    def run(self, should_stop: Callable[[], bool], *, max_ticks: int | None = None) -> str:
        """Run the clock until ``should_stop()`` (or ``max_ticks``); the reason it stopped.

        Raises
        ------
        ClockStopped
            A participant did not acknowledge in time, or did not join (named); every
            participant has been told to stop.
        """
        try:
            if not self.wait_for_participants(should_stop):
                return self._stop("the fleet clock was stopped before tick 0")
            return self._loop(should_stop, max_ticks)
        except ClockStopped as exc:
            self._stop(str(exc))
            raise

    def _loop(self, should_stop: Callable[[], bool], max_ticks: int | None) -> str:
        """Issue tick 0, then watch: phases follow one another from the acknowledgements'
        callbacks (:meth:`_advance_locked`); this thread holds to ``speed``, asks again for
        late acknowledgements, and stops the clock on a timeout, ``max_ticks`` or a stop."""
        st = self.stats
        with self._cond:
            self._wall0 = self._wall()
            self._max_ticks = max_ticks
            self._next = (0, PhaseKind.VEHICLES)
            payload = self._advance_locked()
        self._publish(payload)
        while True:
            if should_stop():
                return self._stop("the fleet clock was stopped")
            payload: list[tuple[bytes, tuple[str, ...]]] = []
            with self._cond:
                cur = self._current
                now = self._wall()
                st.wall_s = now - self._wall0
                if self._finished:
                    break
                if self._held_until is not None:  # paced: the next tick waits for its time
                    if now >= self._held_until:
                        st.pacing_s += now - self._held_since
                        self._held_until = None
                        payload = self._advance_locked(pace=False)
                    else:
                        self._cond.wait(min(self._held_until - now, 0.2))
                        continue
                elif cur is not None and self._pending:
                    waited = now - self._issued_at
                    if waited > self.ack_timeout_s:
                        late = ", ".join(p.describe() for p in sorted(self._pending))
                        raise ClockStopped(
                            f"fleet clock: {late} did not acknowledge tick {cur.tick} "
                            f"({cur.kind.name}, fleet time "
                            f"{(cur.t_ns - self.epoch_ns) * 1e-9:.2f} s) within "
                            f"{self.ack_timeout_s:g} s: stopping the fleet"
                        )
                    if now - self._asked_at >= _ASK_AGAIN_S:
                        self._asked_at = now
                        st.asked_again += 1
                        payload = [self._payload]
                    else:
                        self._cond.wait(0.2)
                        continue
                else:
                    self._cond.wait(0.2)
                    continue
            self._publish(payload)
        return self._stop(f"the fleet clock ran its {max_ticks} ticks")

    def _advance_locked(self, *, pace: bool = True) -> list[tuple[bytes, tuple[str, ...]]]:
        """Issue the next phase (called with the lock held, once the current one is complete);
        what to publish: phases nobody takes part in are passed over, unless they carry news
        (a joiner, re-based keys), then published and passed over; empty when paced or done."""
        st = self.stats
        out: list[tuple[bytes, tuple[str, ...]]] = []
        while True:
            if self._next is None:
                return out
            if not self._alive:  # nobody left to take part: wait for a joiner
                self._idle = True
                return out
            k, kind = self._next
            if kind is PhaseKind.VEHICLES:
                st.ticks = k
                st.fleet_s = k * self.step_ns * 1e-9
                if self._max_ticks is not None and k >= self._max_ticks:
                    self._finished = True
                    self._cond.notify_all()
                    return out
                if pace and self.speed is not None:
                    target = self._wall0 + k * self.step_ns * 1e-9 / self.speed
                    now = self._wall()
                    if target > now:
                        self._held_until, self._held_since = target, now
                        self._cond.notify_all()
                        return out
            pace = True
            t_ns = self.epoch_ns + (k + int(kind)) * self.step_ns
            joined = sorted(self._alive - self._members)
            for p in joined:
                self._members.add(p)
                st.joined.append(p.path)
                self._log(f"fleet clock: {p.describe()} joined at tick {k}")
            for p in self._departed:
                st.left.append(p.path)
                self._log(f"fleet clock: {p.describe()} left (its process ended) before tick {k}")
            self._departed = []
            rebase, self._rebase = tuple(sorted(self._rebase)), set()
            phase = Phase(
                tick=k,
                kind=kind,
                t_ns=t_ns,
                step_ns=self.step_ns,
                epoch_ns=self.epoch_ns,
                ledger=dict(self._ledger),
                rebase=rebase,
                joined=tuple(p.path for p in joined),
            )
            self._current = phase
            self._pending = {p for p in self._members if p.takes_part(k, kind)}
            self._next = (
                (k, PhaseKind.AGENTS)
                if kind is PhaseKind.VEHICLES
                else (
                    k + 1,
                    PhaseKind.VEHICLES,
                )
            )
            # To the roles taking part; a joiner learns it counts, and everyone learns of a
            # departure's re-based keys, from this very phase.
            roles = set(roles_in(k, kind)) | {p.role for p in joined}
            if rebase:
                roles |= set(self._phase_keys)
            self._payload = (
                encode_phase(phase),
                tuple(self._phase_keys[r] for r in sorted(roles)),
            )
            self._issued_at = self._asked_at = self._wall()
            st.phases += 1
            if joined or rebase or self._pending:
                out.append(self._payload)
            if self._pending:
                return out

    def _publish(self, items: list[tuple[bytes, tuple[str, ...]]]) -> None:
        for payload, keys in items:
            for key in keys:
                self.session.publish_clock(key, payload)

    def _stop(self, reason: str) -> str:
        """Tell every participant to stop (a final phase with the reason)."""
        with self._cond:
            cur = self._current
            k = cur.tick + 1 if cur is not None else 0
            ledger = dict(self._ledger)
        phase = Phase(
            tick=k,
            kind=PhaseKind.VEHICLES,
            t_ns=self.epoch_ns + k * self.step_ns,
            step_ns=self.step_ns,
            epoch_ns=self.epoch_ns,
            ledger=ledger,
            stop=reason,
        )
        # A closing session cannot publish: the participants then see the authority's token go.
        with contextlib.suppress(Exception):
            self._publish([(encode_phase(phase), tuple(self._phase_keys.values()))])
        self._log(reason)
        return reason

    def close(self) -> None:
        """Withdraw the authority's token (participants leave their loops)."""
        self._withdraw()
