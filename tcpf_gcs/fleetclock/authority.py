"""The fleet clock's authority: it issues phases and waits for every participant's ack.

:class:`ClockAuthority` is the process ``tcpf-fleet clock`` (a child of ``tcpf-fleet up
--clock sim``). It waits until every expected participant has joined (liveliness tokens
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
from dataclasses import dataclass, field
from typing import Any

from tcpf_gcs.fleetclock.protocol import (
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
    waiting_s: float = 0.0
    """Wall time spent waiting for acknowledgements."""
    pacing_s: float = 0.0
    """Wall time spent holding to ``speed``."""
    joined: list[str] = field(default_factory=list)
    left: list[str] = field(default_factory=list)

    @property
    def real_time_factor(self) -> float:
        """Fleet seconds per wall second over the run (NaN before tick 1)."""
        return float("nan") if self.wall_s <= 0 else self.fleet_s / self.wall_s


class ClockAuthority:
    """Issues the phases of a fleet's clock (see the module docstring).

    Parameters
    ----------
    session
        A :class:`~tcpf_gcs.zenoh_transport.FleetSession` of the fleet.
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
        self._phase_key = phase_key(prefix)
        self._cond = threading.Condition()
        self._alive: set[ParticipantId] = set()  # tokens seen now
        self._members: set[ParticipantId] = set()  # counted in the current phase
        self._pending: set[ParticipantId] = set()
        self._current: Phase | None = None
        self._sent: dict[ParticipantId, dict[str, int]] = {}
        self._ledger: dict[str, int] = {}
        self._rebase: set[str] = set()
        self._departed: list[ParticipantId] = []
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
        with self._cond:
            if alive:
                self._alive.add(who)
            else:
                self._alive.discard(who)
                if who in self._members:
                    self._members.discard(who)
                    self._pending.discard(who)
                    self._departed.append(who)
                    self._rebase |= set(self._sent.get(who, {}))
            self._cond.notify_all()

    def _on_ack(self, key: str, payload: bytes) -> None:
        who = parse_token_key(self._prefix, key)
        if who is None:
            return
        try:
            ack = decode_ack(payload)
        except ValueError:
            return
        with self._cond:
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
                    self._cond.notify_all()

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
        wall0 = self._wall()
        step_s = self.step_ns * 1e-9
        k = 0
        st = self.stats
        while True:
            if should_stop():
                return self._stop("the fleet clock was stopped")
            if max_ticks is not None and k >= max_ticks:
                return self._stop(f"the fleet clock ran its {max_ticks} ticks")
            if self.speed is not None:
                target = wall0 + k * step_s / self.speed
                now = self._wall()
                if target > now:
                    time.sleep(target - now)
                    st.pacing_s += target - now
            for kind in (PhaseKind.VEHICLES, PhaseKind.AGENTS):
                self._run_phase(k, kind)
            k += 1
            st.ticks = k
            st.fleet_s = k * step_s
            st.wall_s = self._wall() - wall0

    def _run_phase(self, k: int, kind: PhaseKind) -> None:
        t_ns = self.epoch_ns + (k + int(kind)) * self.step_ns
        with self._cond:
            joined = sorted(self._alive - self._members)
            for p in joined:
                self._members.add(p)
                self.stats.joined.append(p.path)
            for p in self._departed:
                self.stats.left.append(p.path)
            departed, self._departed = self._departed, []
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
            self._pending = {p for p in self._members if kind in p.phases}
        for p in joined:
            self._log(f"fleet clock: {p.describe()} joined at tick {k}")
        for p in departed:
            self._log(f"fleet clock: {p.describe()} left (its process ended) before tick {k}")
        payload = encode_phase(phase)
        self.session.publish_clock(self._phase_key, payload)
        self.stats.phases += 1
        t_start = self._wall()
        asked = t_start
        with self._cond:
            while self._pending:
                now = self._wall()
                if now - t_start > self.ack_timeout_s:
                    late = ", ".join(p.describe() for p in sorted(self._pending))
                    raise ClockStopped(
                        f"fleet clock: {late} did not acknowledge tick {k} ({kind.name}, fleet "
                        f"time {(t_ns - self.epoch_ns) * 1e-9:.2f} s) within "
                        f"{self.ack_timeout_s:g} s: stopping the fleet"
                    )
                if now - asked >= _ASK_AGAIN_S:
                    asked = now
                    self.stats.asked_again += 1
                    self._cond.release()
                    try:
                        self.session.publish_clock(self._phase_key, payload)
                    finally:
                        self._cond.acquire()
                    continue
                self._cond.wait(min(_ASK_AGAIN_S, 0.2))
        self.stats.waiting_s += self._wall() - t_start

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
            self.session.publish_clock(self._phase_key, encode_phase(phase))
        self._log(reason)
        return reason

    def close(self) -> None:
        """Withdraw the authority's token (participants leave their loops)."""
        self._withdraw()
