"""The bridge over real Zenoh sessions and real UDP, without a fleet; the agent-side relay."""

from __future__ import annotations

import os
import queue
import random
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

os.environ["MAVLINK20"] = "1"

import pytest
from pymavlink.dialects.v20 import common as mav2

from tcpf_core.ports import find_free_plan
from tcpf_core.transport.wire import MAX_MAVLINK_BYTES, Direction, MavlinkFrame
from tcpf_core.transport.zenoh_transport import FleetSession, ZenohSettings
from tcpf_gcs.agent.mavlink_relay import MavlinkRelay, RelayedLink, relay_receive_patterns
from tcpf_gcs.gcs.bridge import GroundStationUrl, MavlinkBridge

FLEET = "bridgetest"


def _gcs_frame(msg: Any) -> bytes:
    return msg.pack(mav2.MAVLink(None, 255, 190))


def _arm(target: int) -> bytes:
    return _gcs_frame(mav2.MAVLink_command_long_message(target, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))


def _until(cond: Any, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return bool(cond())


def test_ground_station_urls() -> None:
    assert GroundStationUrl.parse("udpout:127.0.0.1:14550") == GroundStationUrl(
        "udpout", "127.0.0.1", 14550
    )
    assert GroundStationUrl.parse("udpin://:14560") == GroundStationUrl("udpin", "127.0.0.1", 14560)
    assert GroundStationUrl.parse("udp:0.0.0.0:5").mode == "udpin"
    for bad in ("tcp:1.2.3.4:5", "udpout:127.0.0.1", "udpout:h:x", "udpin:h:70000", "nothing"):
        with pytest.raises(ValueError, match="MAVLink URL"):
            GroundStationUrl.parse(bad)


@dataclass
class _Fleet:
    """A router session standing in for the agents: vehicles 1..3 alive, uplink collected."""

    router: FleetSession
    bridge_session: FleetSession
    plan: Any
    up: queue.Queue[tuple[int, bytes]] = field(default_factory=queue.Queue)

    def down(self, vehicle: int, data: bytes) -> None:
        self.router.publish(vehicle, MavlinkFrame(vehicle, Direction.DOWN, data))

    def uplink(self, timeout_s: float = 3.0, skip_keepalive: bool = True) -> tuple[int, bytes]:
        deadline = time.monotonic() + timeout_s
        while True:
            v, data = self.up.get(timeout=max(0.01, deadline - time.monotonic()))
            if not (skip_keepalive and data[0] == 0xFD and data[5] == 250):
                return v, data


@pytest.fixture
def fleet() -> Iterator[_Fleet]:
    plan = find_free_plan(3, start=5000 + random.randrange(0, 40) * 300, step=300)
    router = FleetSession(FLEET, ZenohSettings.loopback_router(plan.zenoh(0)))
    bridge_session = None
    try:
        f = _Fleet(router, None, plan)  # type: ignore[arg-type]
        router.on(MavlinkFrame, lambda rx: f.up.put((rx.body.vehicle_id, rx.body.data)))
        for v in (1, 2, 3):
            router.declare_alive(v)
        bridge_session = FleetSession(
            FLEET, ZenohSettings.loopback_client(plan.zenoh(0)), receive=("*/mavlink/down",)
        )
        assert bridge_session.wait_alive({1, 2, 3}, 5.0)
        f.bridge_session = bridge_session
        yield f
    finally:
        if bridge_session is not None:
            bridge_session.close()
        router.close()


@pytest.fixture
def ground_station(fleet: _Fleet) -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", fleet.plan.bridge()))
    sock.settimeout(3.0)
    try:
        yield sock
    finally:
        sock.close()


def _running(bridge: MavlinkBridge) -> tuple[threading.Event, threading.Thread]:
    stop = threading.Event()
    t = threading.Thread(target=bridge.run, kwargs={"stop": stop}, daemon=True)
    t.start()
    return stop, t


def test_udpout_bridge_routes_both_ways(fleet: _Fleet, ground_station: socket.socket) -> None:
    bridge = MavlinkBridge(fleet.bridge_session, f"udpout:127.0.0.1:{fleet.plan.bridge()}")
    stop, thread = _running(bridge)
    try:
        # Keep-alive: the bridge's own HEARTBEAT reaches every vehicle alive (wakes the relays).
        seen: set[int] = set()
        deadline = time.monotonic() + 3.0
        while seen != {1, 2, 3} and time.monotonic() < deadline:
            v, data = fleet.uplink(skip_keepalive=False)
            msg = mav2.MAVLink(None).decode(bytearray(data))
            assert msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 250
            seen.add(v)
        assert seen == {1, 2, 3}

        # Downlink: a vehicle's bytes reach the ground station unchanged.
        hb2 = mav2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav2.MAVLink(None, 2, 1))
        fleet.down(2, hb2 + hb2)
        data, _ = ground_station.recvfrom(65535)
        assert data == hb2 + hb2

        # Uplink: routed by target system; broadcasts to all; unknown targets and junk dropped.
        hb = _gcs_frame(mav2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        ground_station.sendto(_arm(3) + hb + _arm(9) + b"junk", bridge.local_address)
        got: dict[int, bytes] = {}
        while len(got) < 3:
            v, data = fleet.uplink()
            got[v] = data
        assert got == {1: hb, 2: hb, 3: _arm(3) + hb}
        c = bridge.counters()
        assert (c.up_datagrams, c.up_frames, c.unknown_target, c.unparseable) == (1, 3, 1, 1)
        assert c.down_sent >= 1 and c.vehicles_seen == (2,) and c.keepalives >= 3
    finally:
        stop.set()
        thread.join(5.0)
        bridge.close()


def test_udpin_bridge_answers_the_ground_stations_it_heard(fleet: _Fleet) -> None:
    port = fleet.plan.vehicle(0).gcs_remote
    bridge = MavlinkBridge(fleet.bridge_session, f"udpin:127.0.0.1:{port}", vehicles=[1, 3])
    stop, thread = _running(bridge)
    gs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gs.bind(("127.0.0.1", 0))
    gs.settimeout(0.3)
    try:
        frame = _arm(1)
        fleet.down(1, frame)  # nobody to send it to yet
        assert _until(lambda: bridge.counters().down_no_ground_station >= 1)
        gs.sendto(_arm(2), ("127.0.0.1", port))  # vehicle 2 is not bridged: unknown target
        assert _until(lambda: bridge.counters().up_datagrams == 1)
        assert bridge.counters().unknown_target == 1
        fleet.down(2, frame)  # not bridged: not forwarded
        fleet.down(1, frame)
        data, _ = gs.recvfrom(65535)
        assert data == frame
        with pytest.raises(TimeoutError):
            gs.recvfrom(65535)
        assert bridge.counters().ground_stations == (f"127.0.0.1:{gs.getsockname()[1]}",)
    finally:
        gs.close()
        stop.set()
        thread.join(5.0)
        bridge.close()


# ------------------------------------------------------------------------------ agent relay


class _FakeLink:
    """The two MavlinkLink methods the relay uses, plus poll/close for RelayedLink."""

    vehicle_id = 4

    def __init__(self) -> None:
        self.callbacks: list[Any] = []
        self.injected: list[bytes] = []
        self.polls = 0
        self.closed = False
        self.url = "udpin://127.0.0.1:1"

    def on_frame(self, cb: Any) -> Any:
        self.callbacks.append(cb)
        return lambda: self.callbacks.remove(cb)

    def inject(self, data: bytes) -> None:
        self.injected.append(data)

    def poll(self, now_s: float) -> None:
        self.polls += 1

    def close(self) -> None:
        self.closed = True

    def feed(self, *frames: bytes) -> None:
        for f in frames:
            for cb in list(self.callbacks):
                cb(f)


class _FakeTransport:
    def __init__(self) -> None:
        self.handlers: list[Any] = []
        self.published: list[tuple[int, MavlinkFrame]] = []

    def on(self, kind: type, handler: Any) -> None:
        self.handlers.append(handler)

    def off(self, kind: type, handler: Any) -> None:
        self.handlers.remove(handler)

    def publish(self, sender_id: int, body: MavlinkFrame, **_: Any) -> None:
        self.published.append((sender_id, body))

    def deliver_up(self, vehicle: int, data: bytes) -> None:
        @dataclass
        class Rx:
            body: MavlinkFrame

        for h in list(self.handlers):
            h(Rx(MavlinkFrame(vehicle, Direction.UP, data)))


def test_relay_forwards_on_demand_in_batches() -> None:
    now = [100.0]
    link, transport = _FakeLink(), _FakeTransport()
    relay = MavlinkRelay(
        transport, link, clock=lambda: now[0], demand_timeout_s=5.0, flush_period_s=0.02
    )
    wrapped = relay.wrap()
    assert isinstance(wrapped, RelayedLink) and wrapped.url == link.url  # delegates the rest
    link.feed(b"a" * 10)
    wrapped.poll(now[0])
    assert transport.published == [] and relay.counters.down_skipped == 1  # no ground station

    transport.deliver_up(4, b"\xfdcommand")
    transport.deliver_up(5, b"\xfdnot mine")
    assert link.injected == [b"\xfdcommand"]
    wrapped.poll(now[0])  # demand seen: forwarding from now on
    link.feed(b"b" * 10, b"c" * 10)
    wrapped.poll(now[0])
    assert [(s, f.vehicle_id, f.direction, f.data) for s, f in transport.published] == [
        (4, 4, Direction.DOWN, b"b" * 10 + b"c" * 10)
    ]
    link.feed(b"d" * 10)
    now[0] += 0.01
    wrapped.poll(now[0])  # within the flush period: kept
    assert len(transport.published) == 1
    now[0] += 0.011
    wrapped.poll(now[0])
    assert transport.published[-1][1].data == b"d" * 10

    big = b"x" * 3000
    link.feed(big, big, big)  # 9000 bytes: split on frame boundaries below the limit
    now[0] += 0.05
    wrapped.poll(now[0])
    sizes = [len(f.data) for _, f in transport.published[2:]]
    assert sizes == [6000, 3000] and all(s <= MAX_MAVLINK_BYTES for s in sizes)

    now[0] += 5.1  # no uplink for longer than the demand timeout: idle again
    wrapped.poll(now[0])
    link.feed(b"e")
    wrapped.poll(now[0])
    assert relay.counters.active is False and len(transport.published) == 4
    c = relay.counters
    assert (c.up_messages, c.down_frames, c.down_messages) == (1, 6, 4)
    wrapped.close()
    assert link.closed and link.callbacks == [] and transport.handlers == []
    assert relay_receive_patterns([3, 1]) == ("1/mavlink/up", "3/mavlink/up")
