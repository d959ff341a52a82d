"""FleetSession over real Zenoh sessions in separate processes on loopback.

The test process hosts the fleet's router (as a GCS would); agents are spawned processes that
are clients of it (the embedded default). Forged samples come from a raw Zenoh session.
"""

from __future__ import annotations

import json
import math
import random
import shutil
import struct
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from proc_sockets import tcp_listening
from transport_children import TAKEOFF_LIMIT_M, Child

from tcpf_core.config import ConfigError
from tcpf_core.ports import PortPlan, find_free_plan
from tcpf_core.transport.wire import (
    HEADER_SIZE,
    Command,
    CommandCode,
    Coord,
    Event,
    EventLevel,
    Header,
    MsgType,
    Pace,
    ReplyStatus,
    decode,
    encode,
    fleet_tag,
)
from tcpf_core.transport.zenoh_transport import (
    FleetSession,
    Received,
    TransportError,
    ZenohSettings,
)

FLEET = "ttest"
GCS_ID = 300


def wait_until(predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    """Poll ``predicate`` until it holds or ``timeout_s`` passes (a bounded wait)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


@pytest.fixture(scope="module")
def plan() -> PortPlan:
    # A random block, so that concurrent test runs on this host rarely race for one.
    return find_free_plan(0, n_zenoh=5, start=1000 + 300 * random.randrange(120))


@pytest.fixture(scope="module")
def router(plan: PortPlan) -> Iterator[FleetSession]:
    settings = ZenohSettings.embedded(plan.zenoh(0), rendezvous=True)
    with FleetSession(FLEET, settings, ground_station_id=GCS_ID) as session:
        yield session


@pytest.fixture(scope="module")
def agents(router: FleetSession, plan: PortPlan) -> Iterator[tuple[Child, Child]]:
    """Child A hosts vehicles 1 and 3 in one session, child B vehicle 2; both stream γ."""
    client = ZenohSettings.embedded(plan.zenoh(0), rendezvous=False)
    children: list[Child] = []
    try:
        for ids in ((1, 3), (2,)):
            child = Child(FLEET, client, ids)
            children.append(child)
            assert child.ready, child.error
        for child in children:
            child.call("stream", 100.0)
        assert router.wait_alive([1, 2, 3], 10.0)
        yield children[0], children[1]
    finally:
        for child in children:
            child.stop()


@pytest.fixture
def raw(plan: PortPlan, router: FleetSession) -> Iterator[zenoh.Session]:
    """A plain Zenoh client of the router: what a fuzzer or a spoofer would use."""
    session = zenoh.open(ZenohSettings.loopback_client(plan.zenoh(0)).zenoh_config())
    try:
        yield session
    finally:
        session.close()


# --------------------------------------------------------------------------------------------
# Publish / subscribe and liveliness


def test_gamma_flows_between_processes_through_the_router(agents, router) -> None:
    a, b = agents

    def enough(summary: dict[int, tuple[int, bool, bool]]) -> bool:
        return all(summary.get(v, (0,))[0] >= 50 for v in (1, 2, 3))

    def drops(counters: dict[str, object]) -> dict[str, object]:
        return {k: v for k, v in counters.items() if k not in ("accepted", "last_drop")}

    before = [drops(child.call("counters")) for child in (a, b)]
    for child, drops_before in zip((a, b), before, strict=True):
        summary = child.wait_for("coords", enough)
        for v in (1, 2, 3):
            _, in_order, values_ok = summary[v]
            assert in_order and values_ok, (v, summary[v])
        assert drops(child.call("counters")) == drops_before
    # The router's own wildcard subscriber saw every vehicle too.
    seen: set[int] = set()

    def handler(rx: Received[Coord]) -> None:
        seen.add(rx.header.sender_id)

    router.on(Coord, handler)
    try:
        assert wait_until(lambda: {1, 2, 3} <= seen)
    finally:
        router.off(Coord, handler)


def test_received_messages_carry_header_key_and_clock(agents, router) -> None:
    got: list[Received[Coord]] = []
    done = threading.Event()

    def grab(rx: Received[Coord]) -> None:
        if rx.header.sender_id == 2 and not done.is_set():
            got.append(rx)
            done.set()

    router.on(Coord, grab)
    try:
        before = time.monotonic()
        assert done.wait(10.0)
    finally:
        router.off(Coord, grab)
    rx = got[0]
    assert rx.key == f"tcpf/{FLEET}/2/coord"
    assert rx.header.fleet_tag == fleet_tag(FLEET)
    assert rx.header.epoch > 0 and rx.header.mission_time_s == 0.0
    assert rx.received_s >= before  # the session's clock is time.monotonic by default
    assert rx.body.gamma_dot == 1.0


def test_late_joiner_sees_who_is_already_alive(agents, plan) -> None:
    late = Child(FLEET, ZenohSettings.embedded(plan.zenoh(0), rendezvous=False))
    try:
        assert late.ready, late.error
        assert late.call("wait_alive", [1, 2, 3], 10.0)
        assert {1, 2, 3} <= set(late.call("alive"))
    finally:
        late.stop()


def test_killed_process_token_disappears(router, plan) -> None:
    left: list[int] = []
    router.on_leave(left.append)
    child = Child(FLEET, ZenohSettings.embedded(plan.zenoh(0), rendezvous=False), (5,))
    try:
        assert child.ready, child.error
        assert router.wait_alive([5], 10.0)
        child.kill()
        assert router.wait_gone([5], 10.0)
        assert 5 in left
        reply = router.command([5], Command.arm(), timeout_s=0.5)[5]
        assert reply.status is ReplyStatus.UNKNOWN_VEHICLE and "vehicle 5" in reply.message
    finally:
        child.stop()


def test_late_subscriber_join_callback_reports_current_members(agents, router) -> None:
    joined: list[int] = []
    router.on_join(joined.append)
    assert {1, 2, 3} <= set(joined)
    assert router.alive() >= {1, 2, 3}
    assert GCS_ID not in router.alive()


# --------------------------------------------------------------------------------------------
# Commands


def test_commands_reach_each_agent_and_each_gets_its_reply(agents, router) -> None:
    replies = router.command([1, 2, 3, 77], Command.arm(), timeout_s=3.0)
    assert set(replies) == {1, 2, 3, 77}
    for v in (1, 2, 3):
        assert replies[v].status is ReplyStatus.OK, replies[v]
        assert replies[v].code is CommandCode.ARM
        assert replies[v].message == f"vehicle {v}: ARM done by {v}"
    assert replies[77].status is ReplyStatus.UNKNOWN_VEHICLE
    assert "vehicle 77" in replies[77].message


def test_command_arguments_and_statuses(agents, router) -> None:
    r = router.command([2], Command.takeoff(TAKEOFF_LIMIT_M + 1))[2]
    assert r.status is ReplyStatus.REJECTED and "above the limit" in r.message
    r = router.command([2], Command.pace(0.9, 15.3))[2]
    assert r.ok and r.message == "vehicle 2: pace 0.9 at 15.3"
    r = router.command([2], Command.start(1_700_000_000_000_000_123))[2]
    assert r.ok and r.message.endswith("t0 1700000000000000123")
    r = router.command([3], Command.land())[3]  # the handler raises
    assert r.status is ReplyStatus.FAILED
    assert r.message.startswith("vehicle 3: LAND failed: RuntimeError: landing gear jammed")
    r = router.command([1], Command.hold())[1]  # answered later through a Future
    assert r.ok and r.message == "vehicle 1: holding"


def test_command_timeout_names_the_vehicle(agents, router) -> None:
    r = router.command([1, 2], Command.rtl(), timeout_s=0.3)  # the handler never answers
    for v in (1, 2):
        assert r[v].status is ReplyStatus.TIMEOUT
        assert r[v].message == f"vehicle {v}: no answer to RTL within 0.3 s"


def test_fleet_wide_command_reaches_every_alive_vehicle(agents, router) -> None:
    replies = router.command_all(Command.disarm())
    assert {1, 2, 3} <= set(replies)
    assert all(r.ok for v, r in replies.items() if v in (1, 2, 3))


def _query(raw: zenoh.Session, key: str, payload: bytes) -> list:
    return [decode(r.ok.payload.to_bytes()) for r in raw.get(key, payload=payload, timeout=3.0)]


def test_bad_command_requests_get_bad_request(agents, raw) -> None:
    a, _ = agents
    key = f"tcpf/{FLEET}/1/cmd"
    tag, epoch = fleet_tag(FLEET), time.time_ns()
    [garbage] = _query(raw, key, b"\x00not a command")
    assert garbage.body.status is ReplyStatus.BAD_REQUEST and garbage.header.sender_id == 1
    from_vehicle = encode(Header(tag, 2, epoch, 0, math.nan), Command.arm())
    [spoof] = _query(raw, key, from_vehicle)
    assert spoof.body.status is ReplyStatus.BAD_REQUEST and "ground stations" in spoof.body.message
    other_fleet = encode(Header(fleet_tag("other"), 999, epoch, 0, math.nan), Command.arm())
    [foreign] = _query(raw, key, other_fleet)
    assert foreign.body.status is ReplyStatus.BAD_REQUEST and "fleet tag" in foreign.body.message
    valid = encode(Header(tag, 999, epoch, 0, math.nan), Command.arm())
    [first] = _query(raw, key, valid)
    assert first.body.ok
    [again] = _query(raw, key, valid)  # the same bytes replayed
    assert again.body.status is ReplyStatus.BAD_REQUEST and "sequence 0" in again.body.message
    wildcard = _query(
        raw, f"tcpf/{FLEET}/*/cmd", encode(Header(tag, 999, epoch, 1, 0.0), Command.arm())
    )
    assert sorted(r.header.sender_id for r in wildcard) == [1, 2, 3]
    assert all(r.body.status is ReplyStatus.BAD_REQUEST for r in wildcard)
    counters = a.call("counters")
    assert counters["malformed"] >= 1 and counters["spoofed_sender"] >= 1
    assert counters["wrong_fleet"] >= 1 and counters["replayed"] >= 1
    assert counters["foreign_key"] >= 2  # the wildcard query, to vehicles 1 and 3


# --------------------------------------------------------------------------------------------
# Forged samples are dropped and counted


def _put_forged(
    router: Any,
    raw: Any,
    forged: list[tuple[str, bytes, str]],
    kind: type,
    epoch: int,
    *,
    delete: str = "",
) -> tuple[list[Received[Any]], Any, Any]:
    """Put every sample of ``forged`` with the raw session (and a DELETE of ``delete``), then an
    end marker from sender 9 in ``epoch``: on one link and priority, it arrives after all of
    them. The ``kind`` messages the router accepted from sender 9, its counters before and
    after."""
    tag, base = fleet_tag(FLEET), f"tcpf/{FLEET}"
    got: list[Received[Any]] = []
    marker = threading.Event()

    def on_kind(rx: Received[Any]) -> None:
        if rx.header.sender_id == 9:
            got.append(rx)

    def on_event(rx: Received[Event]) -> None:
        if rx.body.text == "end of forgeries":
            marker.set()

    router.on(kind, on_kind)
    router.on(Event, on_event)
    before = router.counters()
    try:
        for key, payload, _ in forged:
            raw.put(key, payload)
        if delete:
            raw.delete(delete)
        end = Event(EventLevel.INFO, "end of forgeries")
        raw.put(f"{base}/9/event", encode(Header(tag, 9, epoch, 0, 0.0), end))
        assert marker.wait(10.0)
    finally:
        router.off(kind, on_kind)
        router.off(Event, on_event)
    return got, before, router.counters()


def test_forged_samples_are_dropped_and_counted(router, raw) -> None:
    tag, epoch = fleet_tag(FLEET), time.time_ns()
    base = f"tcpf/{FLEET}"

    def coord(sender: int = 9, seq: int = 0, ep: int = epoch, t: int = tag) -> bytes:
        return encode(Header(t, sender, ep, seq, 0.5), Coord(float(seq), 1.0))

    def patched(payload: bytes, offset: int, value: int) -> bytes:
        return payload[:offset] + bytes([value]) + payload[offset + 1 :]

    nan_gamma = bytearray(coord(seq=50))
    nan_gamma[HEADER_SIZE : HEADER_SIZE + 8] = b"\x00\x00\x00\x00\x00\x00\xf8\x7f"
    forged = [
        (f"{base}/9/coord", coord(seq=0), "accepted"),
        (f"{base}/9/coord", coord(seq=0), "replayed"),  # duplicate
        (f"{base}/9/coord", coord(seq=1, ep=epoch - 1), "replayed"),  # a previous process
        (f"{base}/9/coord", coord(seq=0, ep=epoch + 1), "accepted"),  # the sender restarted
        (f"{base}/9/coord", coord(seq=1, t=fleet_tag("other")), "wrong_fleet"),
        (f"{base}/9/coord", coord(sender=8, seq=2), "spoofed_sender"),
        (f"{base}/9/coord", patched(coord(seq=3), 2, 2), "wrong_version"),
        (f"{base}/9/coord", patched(coord(seq=4), 3, 99), "unknown_type"),
        (f"{base}/9/coord", b"\xde\xad\xbe\xef garbage", "malformed"),
        (f"{base}/9/coord", coord(seq=5)[:40], "malformed"),
        (f"{base}/9/coord", bytes(nan_gamma), "malformed"),
        (f"{base}/09/coord", coord(seq=6), "foreign_key"),
        (f"{base}/9/chatter", coord(seq=7), "foreign_key"),
        (f"{base}/9/telemetry", coord(seq=8), "foreign_key"),
        (
            f"{base}/mission/event",
            encode(Header(tag, 9, epoch, 0, 0.0), Event(EventLevel.INFO, "x")),
            "spoofed_sender",
        ),
    ]
    # and a DELETE sample: not part of the protocol
    got, before, after = _put_forged(router, raw, forged, Coord, epoch, delete=f"{base}/9/coord")
    expected = {
        r: sum(1 for *_, why in forged if why == r)
        for r in (
            "replayed",
            "wrong_fleet",
            "spoofed_sender",
            "wrong_version",
            "unknown_type",
            "malformed",
            "foreign_key",
        )
    }
    expected["foreign_key"] += 1  # the DELETE
    for reason, n in expected.items():
        assert getattr(after, reason) - getattr(before, reason) == n, (reason, after)
    assert [(rx.header.epoch, rx.header.seq) for rx in got] == [(epoch, 0), (epoch + 1, 0)]
    assert after.handler_errors == before.handler_errors


def test_pace_profiles_flow_and_malformed_ones_are_dropped_and_counted(router, raw) -> None:
    tag, epoch = fleet_tag(FLEET), time.time_ns()
    base = f"tcpf/{FLEET}"
    good = Pace((0.0, 4.0, 4.0), (1.0, 1.0, 0.95), 1, epoch)

    def pace(seq: int, sender: int = 9) -> bytes:
        return encode(Header(tag, sender, epoch, seq, 5.0), good)

    def with_knot(payload: bytes, k: int, value: float) -> bytes:
        at = HEADER_SIZE + 16 + 8 * k
        return payload[:at] + struct.pack("<d", value) + payload[at + 8 :]

    forged = [
        (f"{base}/9/pace", pace(0), "accepted"),
        (f"{base}/9/pace", with_knot(pace(1), 0, 1.0), "malformed"),  # first knot not at 0
        (f"{base}/9/pace", with_knot(pace(2), 2, math.nan), "malformed"),  # NaN time
        (f"{base}/9/pace", with_knot(pace(3), 4, 3.0), "malformed"),  # decreasing times
        (f"{base}/9/pace", with_knot(pace(4), 5, math.inf), "malformed"),  # infinite rate
        (f"{base}/9/pace", pace(5) + b"\0" * 16, "malformed"),  # more knots than it says
        (f"{base}/9/pace", pace(6)[:-1], "malformed"),
        (f"{base}/9/pace", pace(7, sender=8), "spoofed_sender"),
        (f"{base}/9/coord", pace(8), "foreign_key"),
        (f"{base}/mission/pace", pace(9), "foreign_key"),
        (f"{base}/9/pace", pace(10), "accepted"),
    ]
    got, before, after = _put_forged(router, raw, forged, Pace, epoch)
    for reason in ("malformed", "spoofed_sender", "foreign_key", "replayed"):
        n = sum(1 for *_, why in forged if why == reason)
        assert getattr(after, reason) - getattr(before, reason) == n, (reason, after)
    assert [(rx.header.seq, rx.body) for rx in got] == [(0, good), (10, good)]
    assert after.handler_errors == before.handler_errors


def test_handler_errors_are_counted_not_propagated(agents, router) -> None:
    calls = threading.Event()

    def broken(rx: Received[Coord]) -> None:
        calls.set()
        raise ValueError("handler bug")

    before = router.counters().handler_errors
    router.on(Coord, broken)
    try:
        assert calls.wait(10.0)
        assert wait_until(lambda: router.counters().handler_errors > before)
    finally:
        router.off(Coord, broken)


# --------------------------------------------------------------------------------------------
# Configuration: JSON5 file, loopback-only listening, authentication


def test_a_users_json5_file_configures_the_session(router, plan, tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(
        "// A user's Zenoh configuration (JSON5: comments, unquoted keys, trailing commas)\n"
        "{\n"
        "  mode: 'client',\n"
        f"  connect: {{ endpoints: ['tcp/127.0.0.1:{plan.zenoh(0)}'], }},\n"
        "}\n"
    )
    # The base points at a port with no router: the child only connects if the file wins.
    settings = ZenohSettings.from_file(path, base=ZenohSettings.loopback_client(plan.zenoh(3)))
    assert settings.mode == "client" and settings.config_file == path
    child = Child(FLEET, settings, (7,))
    try:
        assert child.ready, child.error
        assert router.wait_alive([7], 10.0)
        assert router.command([7], Command.arm())[7].ok
    finally:
        child.stop()


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        (None, "does not exist"),
        ("{ mode: 'client', ", "not a valid Zenoh configuration"),
        ("{ mode: 'martian' }", "martian"),
        ("{ no_such_key: 1 }", "no_such_key"),
    ],
)
def test_a_bad_json5_file_is_a_clear_error_naming_it(tmp_path: Path, text, problem) -> None:
    path = tmp_path / "bad.json5"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ConfigError) as err:
        ZenohSettings.from_file(path)
    assert str(path) in str(err.value) and problem in str(err.value)
    assert ".cargo" not in str(err.value)


def test_default_sessions_listen_only_on_loopback(agents, plan) -> None:
    a, _ = agents
    router_child = Child(FLEET, ZenohSettings.embedded(plan.zenoh(1), rendezvous=True))
    peer_child = Child(FLEET, ZenohSettings.loopback_peer([plan.zenoh(1)]))
    try:
        assert router_child.ready and peer_child.ready
        router_sockets = tcp_listening(router_child.pid)
        assert router_sockets == {("127.0.0.1", plan.zenoh(1))}
        peer_sockets = tcp_listening(peer_child.pid)
        assert peer_sockets and all(addr == "127.0.0.1" for addr, _ in peer_sockets)
        assert tcp_listening(a.pid) == set()  # clients listen nowhere
    finally:
        router_child.stop()
        peer_child.stop()


def test_user_password_authentication(plan, tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    users.write_text("alice:s3cret\n")
    port = plan.zenoh(2)
    router_child = Child(FLEET, ZenohSettings.loopback_router(port, credentials_file=users), (1,))
    try:
        assert router_child.ready, router_child.error
        router_child.call("stream", 100.0)
        good = ZenohSettings.loopback_client(port, user="alice", password="s3cret")
        assert "s3cret" not in repr(good) and "s3cret" not in good.describe()
        with FleetSession(FLEET, good, ground_station_id=GCS_ID) as session:
            got = threading.Event()
            session.on(Coord, lambda rx: rx.header.sender_id == 1 and got.set())
            assert got.wait(10.0)
            assert session.command([1], Command.arm())[1].ok
        for intruder in (
            ZenohSettings.loopback_client(port),
            ZenohSettings.loopback_client(port, user="alice", password="guess"),
            ZenohSettings.loopback_client(port, user="mallory", password="s3cret"),
        ):
            with pytest.raises(TransportError, match="cannot open"):
                FleetSession(FLEET, intruder)
    finally:
        router_child.stop()


def _make_certificates(d: Path) -> None:
    """A CA, a server certificate for 127.0.0.1 and a client certificate (EC P-256)."""

    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True, timeout=30)

    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    run(
        "req",
        "-x509",
        *ec,
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "2",
        "-subj",
        "/CN=tcpf-test-ca",
    )
    (d / "san.ext").write_text("subjectAltName=IP:127.0.0.1\n")
    for name in ("server", "client"):
        run("req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}")
        run(
            "x509",
            "-req",
            "-in",
            f"{name}.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            f"{name}.pem",
            "-days",
            "2",
            "-extfile",
            "san.ext",
        )


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl to make certificates")
def test_mutual_tls_from_json5_files(plan, tmp_path: Path) -> None:
    _make_certificates(tmp_path)
    port = plan.zenoh(2)
    router_file = tmp_path / "router.json5"
    router_file.write_text(
        "{\n"
        f"  listen: {{ endpoints: ['tls/127.0.0.1:{port}'] }},\n"
        "  transport: { link: { tls: {\n"
        f"    listen_certificate: '{tmp_path}/server.pem',\n"
        f"    listen_private_key: '{tmp_path}/server.key',\n"
        f"    root_ca_certificate: '{tmp_path}/ca.pem',\n"
        "    enable_mtls: true,\n"
        "  } } },\n"
        "}\n"
    )
    client_file = tmp_path / "client.json5"
    client_file.write_text(
        "{\n"
        f"  mode: 'client', connect: {{ endpoints: ['tls/127.0.0.1:{port}'] }},\n"
        "  transport: { link: { tls: {\n"
        f"    root_ca_certificate: '{tmp_path}/ca.pem',\n"
        f"    connect_certificate: '{tmp_path}/client.pem',\n"
        f"    connect_private_key: '{tmp_path}/client.key',\n"
        "    enable_mtls: true,\n"
        "  } } },\n"
        "}\n"
    )
    router_settings = ZenohSettings.from_file(router_file, base=ZenohSettings.loopback_router(port))
    router_child = Child(FLEET, router_settings, (1,))
    try:
        assert router_child.ready, router_child.error
        assert tcp_listening(router_child.pid) == {("127.0.0.1", port)}
        router_child.call("stream", 100.0)
        with FleetSession(FLEET, ZenohSettings.from_file(client_file)) as session:
            got = threading.Event()
            session.on(Coord, lambda rx: rx.header.sender_id == 1 and got.set())
            assert got.wait(10.0)
            assert session.command([1], Command.arm())[1].ok
        no_certificate = tmp_path / "intruder.json5"
        no_certificate.write_text(
            f"{{ mode: 'client', connect: {{ endpoints: ['tls/127.0.0.1:{port}'] }},\n"
            f"  transport: {{ link: {{ tls: {{ root_ca_certificate: '{tmp_path}/ca.pem' }} }} }} }}"
        )
        for intruder in (
            ZenohSettings.from_file(no_certificate),
            ZenohSettings.loopback_client(port),  # plain TCP to a TLS listener
        ):
            with pytest.raises(TransportError, match="cannot open"):
                FleetSession(FLEET, intruder)
    finally:
        router_child.stop()


# --------------------------------------------------------------------------------------------
# Lifecycle and settings


def test_close_leaves_no_token_or_thread_behind(router, plan) -> None:
    child = Child(FLEET, ZenohSettings.embedded(plan.zenoh(0), rendezvous=False), (50,))
    try:
        assert child.ready, child.error
        child.call("stream", 100.0)
        assert router.wait_alive([50], 10.0)
        assert router.command([50], Command.arm())[50].ok
        report = child.call("close_report")
        assert report == {"closed": True, "threads": []}
        assert router.wait_gone([50], 10.0)
    finally:
        child.stop()


def test_clients_reconnect_when_the_router_restarts(plan) -> None:
    port = plan.zenoh(4)
    children = [Child(FLEET, ZenohSettings.loopback_router(port))]
    try:
        assert children[0].ready, children[0].error
        children.append(Child(FLEET, ZenohSettings.loopback_client(port), (8,)))
        assert children[1].ready, children[1].error
        children[1].call("stream", 100.0)
        with FleetSession(FLEET, ZenohSettings.loopback_client(port)) as session:
            seqs: list[int] = []
            session.on(Coord, lambda rx: seqs.append(rx.header.seq))
            assert wait_until(lambda: len(seqs) >= 10)
            children[0].kill()
            children[0] = Child(FLEET, ZenohSettings.loopback_router(port))  # same port
            assert children[0].ready, children[0].error
            mark = len(seqs)
            assert wait_until(lambda: len(seqs) >= mark + 10, timeout_s=20.0)
            assert seqs == sorted(set(seqs))  # the stream resumed, in order, no duplicates
            assert session.counters().replayed == 0
    finally:
        for child in children:
            child.stop()


def test_bad_handler_results_and_use_after_close(router, plan) -> None:
    session = FleetSession(FLEET, ZenohSettings.embedded(plan.zenoh(0), rendezvous=False))
    with session:
        # Serve commands before declaring alive: a GCS may command as soon as it sees the token.
        session.serve_commands(51, lambda rx: None)  # type: ignore[arg-type,return-value]
        session.declare_alive(51)
        with pytest.raises(ValueError, match="already"):
            session.declare_alive(51)
        assert router.wait_alive([51], 10.0)
        reply = router.command([51], Command.arm())[51]
        assert reply.status is ReplyStatus.FAILED and "expected a Reply" in reply.message
    assert session.closed
    session.close()  # idempotent
    assert router.wait_gone([51], 10.0)
    with pytest.raises(TransportError, match="closed"):
        session.publish_coord(51, 0.0, 1.0, math.nan)


def test_client_without_router_is_a_clear_error(plan) -> None:
    with pytest.raises(TransportError) as err:
        FleetSession(FLEET, ZenohSettings.loopback_client(plan.zenoh(3)))
    assert f"tcp/127.0.0.1:{plan.zenoh(3)}" in str(err.value)


def test_settings_build_the_expected_zenoh_config(tmp_path: Path) -> None:
    router = ZenohSettings.loopback_router(7000).zenoh_config()

    def get(cfg: zenoh.Config, key: str) -> object:
        return json.loads(cfg.get_json(key))

    assert get(router, "mode") == "router"
    assert get(router, "listen/endpoints") == ["tcp/127.0.0.1:7000"]
    assert get(router, "scouting/multicast/enabled") is False
    client = ZenohSettings.loopback_client(7000, user="u", password="p").zenoh_config()
    assert get(client, "connect/endpoints") == ["tcp/127.0.0.1:7000"]
    assert get(client, "listen/endpoints") == []
    assert get(client, "transport/auth/usrpwd/user") == "u"
    # A file that sets listen keeps it; a file silent on listen gets ours, never Zenoh's
    # all-interfaces default.
    loud = tmp_path / "loud.json5"
    loud.write_text("{ listen: { endpoints: ['tcp/127.0.0.1:7999'] } }")
    quiet = tmp_path / "quiet.json5"
    quiet.write_text("{ scouting: { multicast: { enabled: true } } }")
    base = ZenohSettings.loopback_router(7000)
    assert get(ZenohSettings.from_file(loud, base=base).zenoh_config(), "listen/endpoints") == [
        "tcp/127.0.0.1:7999"
    ]
    q = ZenohSettings.from_file(quiet, base=base)
    assert q.mode == "router"
    assert get(q.zenoh_config(), "listen/endpoints") == ["tcp/127.0.0.1:7000"]
    assert get(q.zenoh_config(), "scouting/multicast/enabled") is True  # the file wins


@pytest.mark.parametrize(
    "build",
    [
        lambda: ZenohSettings(mode="broker"),  # type: ignore[arg-type]
        lambda: ZenohSettings(mode="client", connect="tcp/127.0.0.1:1"),  # type: ignore
        lambda: ZenohSettings(mode="client", connect=("127.0.0.1:7447",)),
        lambda: ZenohSettings(mode="client", user="u"),
        lambda: ZenohSettings.loopback_client(0),
        lambda: ZenohSettings.loopback_client(70000),
        lambda: ZenohSettings(mode="client", connect_timeout_s=-1.0),
    ],
)
def test_invalid_settings(build) -> None:
    with pytest.raises(ValueError):
        build()


def test_publish_rules_are_enforced_at_the_sender(router) -> None:
    with pytest.raises(ValueError):
        router.publish(GCS_ID, Coord(0.0, 1.0))  # ground stations do not publish γ
    with pytest.raises(ValueError):
        router.publish(GCS_ID + 1, Event(EventLevel.INFO, "x"))  # not this session's id
    with pytest.raises(ValueError):
        router.on(Command, lambda rx: None)  # commands arrive through serve_commands
    assert MsgType.COORD == Coord.MSG_TYPE


def test_sequence_exhaustion_moves_the_process_to_a_new_epoch(router, plan) -> None:
    """After 2**32 messages of one stream the sender's epoch grows and its sequence restarts."""
    got: list[tuple[int, int]] = []

    def on_coord(rx: Received[Coord]) -> None:
        if rx.header.sender_id == 60:
            got.append((rx.header.epoch, rx.header.seq))

    router.on(Coord, on_coord)
    try:
        settings = ZenohSettings.embedded(plan.zenoh(0), rendezvous=False)
        with FleetSession(FLEET, settings, epoch=1_000) as session:
            session.publish_coord(60, 0.0, 1.0, math.nan)
            assert wait_until(lambda: len(got) == 1)
            session._stream(60, MsgType.COORD).seq = 2**32  # as if 2**32 - 1 had just gone out
            session.publish_coord(60, 0.0, 1.0, math.nan)
            assert wait_until(lambda: len(got) == 2)
            assert session.epoch == 1_001
    finally:
        router.off(Coord, on_coord)
    assert got == [(1_000, 0), (1_001, 0)]


def test_bad_receive_patterns_are_rejected_before_opening(plan) -> None:
    settings = ZenohSettings.loopback_client(plan.zenoh(3))  # nothing listens: never reached
    for pattern in ("a//b", "/x", "**/**/"):
        with pytest.raises(ValueError, match="receive pattern"):
            FleetSession(FLEET, settings, receive=(pattern,))
