"""The fleet clock over real Zenoh sessions: the authority on a router session, as in
``tcpf-fleet router --clock-fleet``, and participants on client sessions of it.

Participants run in threads of the test process (each with its own session, so every phase and
acknowledgement crosses the router); every wait is bounded.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import pytest

from tcpf_core.ports import find_free_plan
from tcpf_core.transport.fleetclock.authority import ClockAuthority, ClockStopped
from tcpf_core.transport.fleetclock.participant import (
    ClockStall,
    FleetTime,
    ParticipantClock,
    TickClock,
    TickParticipant,
    UdpSource,
    query_clock,
)
from tcpf_core.transport.fleetclock.protocol import ParticipantId, Phase, PhaseKind
from tcpf_core.transport.zenoh_transport import FleetSession, ZenohSettings

FLEET = "fclock"
STEP_NS = 10_000_000


@dataclass
class Fleet:
    port: int
    sessions: list[FleetSession] = field(default_factory=list)

    def client(self) -> FleetSession:
        s = FleetSession(FLEET, ZenohSettings.loopback_client(self.port), receive=())
        self.sessions.append(s)
        return s


@pytest.fixture
def fleet() -> Iterator[Fleet]:
    port = find_free_plan(1, start=3000 + 300 * (time.time_ns() % 20)).zenoh(0)
    f = Fleet(port)
    router = FleetSession(FLEET, ZenohSettings.loopback_router(port), receive=())
    f.sessions.append(router)
    yield f
    for s in reversed(f.sessions):
        s.close()


class Runner:
    """The authority in a thread; its outcome (reason or exception) when joined."""

    def __init__(self, authority: ClockAuthority, max_ticks: int | None = None) -> None:
        self.authority = authority
        self.stop = threading.Event()
        self.result: str | BaseException | None = None
        self.thread = threading.Thread(target=self._run, args=(max_ticks,), daemon=True)
        self.thread.start()

    def _run(self, max_ticks: int | None) -> None:
        try:
            self.result = self.authority.run(self.stop.is_set, max_ticks=max_ticks)
        except BaseException as exc:
            self.result = exc

    def join(self, timeout_s: float = 60.0) -> str | BaseException | None:
        self.thread.join(timeout_s)
        assert not self.thread.is_alive(), "the authority did not end"
        return self.result


def authority(f: Fleet, expect: list[ParticipantId], **kw: object) -> ClockAuthority:
    router = f.sessions[0]
    return ClockAuthority(router, step_ns=STEP_NS, expect=expect, epoch_ns=0, **kw)  # type: ignore[arg-type]


def follow(
    p: TickParticipant,
    phases: list[Phase],
    *,
    work: Callable[[Phase], dict[str, int] | None] = lambda _p: None,
) -> threading.Thread:
    """A participant that waits for each phase, records it, 'works', acknowledges."""

    def loop() -> None:
        while (ph := p.next_phase(timeout_s=60.0)) is not None:
            phases.append(ph)
            sent = work(ph)
            p.ack(ph, sent)

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    return t


def test_phases_alternate_and_wait_for_every_acknowledgement(fleet: Fleet) -> None:
    v = ParticipantId("vehicle", "vehicle-1")
    a = ParticipantId("agent", "agent-1")
    pv = TickParticipant(fleet.client(), v, clock=TickClock())
    pa = TickParticipant(fleet.client(), a, clock=TickClock())
    seen_v: list[Phase] = []
    seen_a: list[Phase] = []
    slow = threading.Event()
    order: list[str] = []

    def vehicle_work(ph: Phase) -> None:
        order.append(f"V{ph.tick}")

    def agent_work(ph: Phase) -> None:
        if ph.tick == 3:
            slow.wait(0.3)  # the vehicle may not step tick 4 before this agent's ack
        order.append(f"A{ph.tick}")

    pv.join()
    pa.join()
    run = Runner(authority(fleet, [v, a]), max_ticks=10)
    tv = follow(pv, seen_v, work=vehicle_work)
    ta = follow(pa, seen_a, work=agent_work)
    assert run.join() == "the fleet clock ran its 10 ticks"
    tv.join(5)
    ta.join(5)
    assert [p.tick for p in seen_v] == list(range(10))
    assert [p.tick for p in seen_a] == list(range(10))
    assert all(p.kind is PhaseKind.VEHICLES for p in seen_v)
    assert order == [x for k in range(10) for x in (f"V{k}", f"A{k}")]
    # Fleet time: t_k in VEHICLES, t_{k+1} in AGENTS, from the epoch.
    assert [p.t_ns for p in seen_v[:3]] == [0, STEP_NS, 2 * STEP_NS]
    assert [p.t_ns for p in seen_a[:3]] == [STEP_NS, 2 * STEP_NS, 3 * STEP_NS]
    assert pv.clock is not None and pv.clock.monotonic() == pytest.approx(9 * STEP_NS * 1e-9)
    assert run.authority.stats.acks == 20


def test_the_ledger_sums_what_participants_sent_and_stalls_name_what_is_missing(
    fleet: Fleet,
) -> None:
    v = ParticipantId("vehicle", "vehicle-1")
    a = ParticipantId("agent", "agent-1")
    pv = TickParticipant(fleet.client(), v, clock=TickClock())
    pa = TickParticipant(fleet.client(), a, clock=TickClock(), stall_timeout_s=0.5)
    pv.join()
    pa.join()
    run = Runner(authority(fleet, [v, a], ack_timeout_s=5.0))
    received = {14540: 0}
    stalls: list[str] = []
    ledgers: list[dict[str, int]] = []

    def vehicle() -> None:
        sent = 0
        while (ph := pv.next_phase(timeout_s=20.0)) is not None:
            sent += 2  # "two datagrams" to the agent's port each tick
            pv.ack(ph, {"udp:14540": sent})

    def agent() -> None:
        udp = UdpSource(lambda: dict(received), lambda _t: None)
        while (ph := pa.next_phase(timeout_s=20.0)) is not None:
            ledgers.append(dict(ph.ledger))
            if ph.tick < 3:
                received[14540] += 2  # everything arrived
            try:
                pa.wait_delivered(ph, udp=udp)
            except ClockStall as exc:
                stalls.append(str(exc))
                run.stop.set()
                return
            pa.ack(ph)

    threads = [threading.Thread(target=f, daemon=True) for f in (vehicle, agent)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(20)
    run.stop.set()
    run.join()
    assert [led["udp:14540"] for led in ledgers[:4]] == [2, 4, 6, 8]
    assert len(stalls) == 1
    assert "agent 'agent-1'" in stalls[0] and "tick 3" in stalls[0]
    assert "udp:14540: 6 of 8" in stalls[0]


def test_a_participant_that_does_not_acknowledge_stops_the_fleet_named(fleet: Fleet) -> None:
    v = ParticipantId("vehicle", "vehicle-1")
    hung = ParticipantId("agent", "agent-7")
    pv = TickParticipant(fleet.client(), v, clock=TickClock())
    ph = TickParticipant(fleet.client(), hung, clock=TickClock())
    pv.join()
    ph.join()
    run = Runner(authority(fleet, [v, hung], ack_timeout_s=1.0))
    seen: list[Phase] = []
    t = follow(pv, seen)
    # agent-7 takes its first phase and never acknowledges it
    assert ph.next_phase(timeout_s=10.0) is not None
    out = run.join()
    assert isinstance(out, ClockStopped)
    assert "agent 'agent-7' did not acknowledge tick 0 (AGENTS" in str(out)
    assert "stopping the fleet" in str(out)
    t.join(5)
    assert not t.is_alive(), "the vehicle left its loop on the stop phase"
    assert [p.tick for p in seen] == [0]
    assert run.authority.stats.asked_again == 0  # 1 s: asked again only after a second


def test_a_participant_that_leaves_is_dropped_and_its_keys_re_based(fleet: Fleet) -> None:
    v = ParticipantId("vehicle", "vehicle-1")
    a1 = ParticipantId("agent", "agent-1")
    a2 = ParticipantId("agent", "agent-2")
    pv = TickParticipant(fleet.client(), v, clock=TickClock())
    p1 = TickParticipant(fleet.client(), a1, clock=TickClock())
    p2 = TickParticipant(fleet.client(), a2, clock=TickClock(), stall_timeout_s=20.0)
    for p in (pv, p1, p2):
        p.join()
    run = Runner(authority(fleet, [v, a1, a2], ack_timeout_s=30.0), max_ticks=40)
    seen_v: list[Phase] = []
    tv = follow(pv, seen_v)
    stalls: list[BaseException] = []
    got = {"z:1/coord": 0}

    def leaver() -> None:  # sends under z:1/coord, then dies having announced one too many
        n = 0
        while (ph := p1.next_phase(timeout_s=20.0)) is not None:
            n += 1
            got["z:1/coord"] = n if ph.tick < 5 else n - 1
            p1.ack(ph, {"z:1/coord": n})
            if ph.tick == 5:
                p1.leave()
                return

    def stayer() -> None:
        udp = UdpSource(lambda: {}, lambda _t: time.sleep(0.01))
        p2.session.consumes = lambda key: key == "z:1/coord"  # type: ignore[method-assign]
        p2.session.ledger_received = lambda: dict(got)  # type: ignore[method-assign]
        while (ph := p2.next_phase(timeout_s=20.0)) is not None:
            try:
                p2.wait_delivered(ph, zenoh=lambda _k: True, udp=udp)
            except ClockStall as exc:  # the departed's last announced sample never came
                stalls.append(exc)
                return
            p2.ack(ph)

    threads = [threading.Thread(target=f, daemon=True) for f in (leaver, stayer)]
    for t in threads:
        t.start()
    assert run.join() == "the fleet clock ran its 40 ticks"
    for t in (*threads, tv):
        t.join(5)
    assert stalls == []
    assert [p.tick for p in seen_v] == list(range(40))
    assert run.authority.stats.left == ["agent/agent-1"]


def test_speed_holds_the_clock_to_real_time_times_the_factor(fleet: Fleet) -> None:
    v = ParticipantId("vehicle", "vehicle-1")
    pv = TickParticipant(fleet.client(), v, clock=TickClock())
    pv.join()
    run = Runner(authority(fleet, [v], speed=2.0), max_ticks=40)
    seen: list[Phase] = []
    t0 = time.monotonic()
    t = follow(pv, seen)
    run.join()
    wall = time.monotonic() - t0
    t.join(5)
    assert len(seen) == 40
    # 40 ticks of 10 ms at 2x real time: no faster than 0.195 s (tick 39 starts at 0.195 s).
    assert wall >= 39 * 0.010 / 2.0


def test_a_ground_station_joins_mid_flight_on_every_tenth_tick(fleet: Fleet) -> None:
    v = ParticipantId("vehicle", "vehicle-1")
    pv = TickParticipant(fleet.client(), v, clock=TickClock())
    pv.join()
    run = Runner(authority(fleet, [v], ack_timeout_s=30.0))
    seen: list[Phase] = []
    follow(pv, seen)
    gs = fleet.client()
    info = query_clock(gs, 2.0)
    assert info is not None and info.mode == "sim" and info.step_ns == STEP_NS
    observer = FleetTime(gs, info)
    gcs = ParticipantClock(TickParticipant(gs, ParticipantId("gcs", "gcs-300")))
    try:
        t_join = gcs.monotonic()
        ticks: list[float] = []
        gcs.wait_until(lambda: len(ticks.append(gcs.monotonic()) or ticks) >= 4, 10.0)
        steps = [round((b - a) / (STEP_NS * 1e-9)) for a, b in itertools.pairwise(ticks)]
        assert steps == [10, 10, 10]  # a ground station follows every tenth tick
        assert ticks[0] >= t_join
        assert observer.monotonic() >= ticks[-1] - 1.5 * STEP_NS * 1e-9  # it follows too
        assert gcs.wait_until(lambda: False, 0.5) is False  # 0.5 s of fleet time passes
    finally:
        gcs.close()
    run.stop.set()
    run.join()
    assert "gcs/gcs-300" in run.authority.stats.joined


def test_no_clock_answers_on_a_wall_clock_fleet(fleet: Fleet) -> None:
    t0 = time.monotonic()
    assert query_clock(fleet.client(), 2.0) is None
    assert time.monotonic() - t0 < 1.5  # nobody serves the key: the query ends at once
