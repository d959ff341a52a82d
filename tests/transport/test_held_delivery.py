"""Held delivery (the fleet clock's participants): samples wait for ``deliver_held`` and are
handed over in a fixed order, bounded per key by the ledger's counts."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from tcpf_core.ports import find_free_plan
from tcpf_core.transport.wire import Coord, Pace
from tcpf_core.transport.zenoh_transport import FleetSession, ZenohSettings

FLEET = "held"


@pytest.fixture
def sessions() -> Iterator[tuple[FleetSession, FleetSession]]:
    port = find_free_plan(1, start=3150 + 300 * (time.time_ns() % 20)).zenoh(0)
    router = FleetSession(FLEET, ZenohSettings.loopback_router(port), receive=())
    sender = FleetSession(FLEET, ZenohSettings.loopback_client(port), receive=())
    receiver = FleetSession(
        FLEET, ZenohSettings.loopback_client(port), receive=("*/coord", "*/pace")
    )
    yield sender, receiver
    for s in (receiver, sender, router):
        s.close()


def _wait(pred: object, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():  # type: ignore[operator]
        assert time.monotonic() < deadline, "not within the bound"
        time.sleep(0.01)


def test_held_samples_wait_and_come_in_a_fixed_order_bounded_by_the_ledger(
    sessions: tuple[FleetSession, FleetSession],
) -> None:
    sender, receiver = sessions
    got: list[tuple[int, str, float]] = []
    receiver.on(Coord, lambda rx: got.append((rx.header.sender_id, "coord", rx.body.gamma)))
    receiver.on(Pace, lambda rx: got.append((rx.header.sender_id, "pace", rx.body.knots_rate[0])))
    receiver.hold_delivery(True)
    # Until the subscriptions are known to the router, probes are lost: publish until one comes.
    deadline = time.monotonic() + 10.0
    while not receiver.ledger_received().get("z:9/coord"):
        assert time.monotonic() < deadline, "the receiver never heard the sender"
        sender.publish(9, Coord(0.0, 1.0))
        time.sleep(0.02)
    receiver.deliver_held()
    got.clear()
    for i in range(3):  # vehicle 2 first, then 1: delivery sorts by sender
        sender.publish(2, Coord(10.0 + i, 1.0), mission_time_s=float(i))
        sender.publish(1, Coord(20.0 + i, 1.0), mission_time_s=float(i))
    sender.publish(1, Pace((0.0,), (0.9,), 1, 5), mission_time_s=0.0)
    _wait(lambda: receiver.ledger_received().get("z:1/coord", 0) == 3)
    _wait(lambda: receiver.ledger_received().get("z:1/pace", 0) == 1)
    _wait(lambda: receiver.ledger_received().get("z:2/coord", 0) == 3)
    assert got == []  # held
    sent = sender.ledger_sent()
    assert (sent["z:1/coord"], sent["z:2/coord"], sent["z:1/pace"]) == (3, 3, 1)
    # The ledger says 2 of vehicle 1's and 1 of vehicle 2's γ: the rest stays held.
    n = receiver.deliver_held({"z:1/coord": 2, "z:2/coord": 1})
    assert n == 4
    assert got == [(1, "coord", 20.0), (1, "coord", 21.0), (1, "pace", 0.9), (2, "coord", 10.0)]
    got.clear()
    assert receiver.deliver_held() == 3
    assert got == [(1, "coord", 22.0), (2, "coord", 11.0), (2, "coord", 12.0)]
    receiver.hold_delivery(False)
    sender.publish(2, Coord(99.0, 1.0), mission_time_s=9.0)
    _wait(lambda: got[-1] == (2, "coord", 99.0))  # delivered as it arrives again


def test_what_a_session_consumes(sessions: tuple[FleetSession, FleetSession]) -> None:
    _sender, receiver = sessions
    assert receiver.consumes("z:4/coord")
    assert receiver.consumes("z:4/pace")
    assert not receiver.consumes("z:4/telemetry")
    assert not receiver.consumes("udp:14540")
    assert receiver.consumes(f"z:reply/{receiver.ground_station_id}")
    assert not receiver.consumes("z:reply/1")
    assert not receiver.consumes("z:4/cmd")  # it serves no commands
