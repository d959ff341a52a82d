"""Bad input against a flying fleet: fuzzed MAVLink to an agent and to a vehicle, forged and
fuzzed Zenoh samples, forged commands. Nothing crashes, nothing is silently accepted, every
drop is counted, and the mission still converges.

One SITL flight of the paper fleet serves every test (:func:`fly_bad_input`, also what
``bench/bench_faults.py`` measures). The mission is commanded from the launcher's session;
while it runs the test

* from mission time ``ZENOH_AT_S`` (2 s): publishes, from a raw Zenoh session, ``ROUNDS``
  rounds of forgeries on ``tcpf/<fleet>/5/coord`` (agents 1 and 3 receive vehicle 5): a wrong
  fleet tag, a sender id that is not the key's, vehicle 5's own samples replayed byte for byte,
  a huge γ with vehicle 5's epoch and an old sequence number, a huge γ with an older epoch, a
  wrong protocol version, an unknown type, garbage, a truncated message, a Telemetry body on the
  coord key; and uplink MAVLink (a LAND) for vehicle 2 from a vehicle's sender id;
* sends commands to vehicle 2's agent: an ABORT from a vehicle's sender id, the launcher's own
  START replayed as an ABORT with an old sequence number, one with a wrong fleet tag, garbage;
* from ``MAVLINK_AT_S`` (5 s): sends ``MAVLINK_DATAGRAMS`` fuzzed datagrams to the MAVLink
  port of vehicle 2's agent (random bytes, truncated and bad-CRC frames, valid frames of other
  systems) and as many to each port of vehicle 4 (random bytes, truncated and bad-CRC frames,
  a LAND and a setpoint addressed to other systems or components).

Commands for vehicles that do not exist are tested in ``tests/gcs/test_fleet_cli.py``
(``tcpf-gcs`` answers UNKNOWN_VEHICLE per vehicle) and ``tests/transport/test_transport.py``.
"""

from __future__ import annotations

import csv
import json
import math
import random
import socket
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh
from fleet_helpers import assert_all_down, assert_replies_ok, launch, wait_until
from pymavlink.dialects.v20 import common as mav2

from tcpf_core.scenario import load_scenario
from tcpf_core.transport.wire import (
    AgentPhase,
    Command,
    Coord,
    Direction,
    DropReason,
    Header,
    LandedState,
    LinkState,
    MavlinkFrame,
    ReplyStatus,
    Telemetry,
    decode,
    encode,
    fleet_tag,
)
from tcpf_core.transport.zenoh_transport import ZenohSettings
from tcpf_gcs.fleet.launcher import FleetLauncher
from tcpf_gcs.gcs.fleet_view import FleetView

pytestmark = [pytest.mark.slow, pytest.mark.wallclock]

SCENARIO = Path("scenarios/paper_5quad.toml")
T_F_S = load_scenario(SCENARIO).mission.t_f_s
SOURCE = 5
"""The vehicle whose coord key is forged (agents 1 and 3 receive it)."""
COMMANDED = 2
"""The vehicle whose agent gets forged commands, forged uplink MAVLink and fuzzed MAVLink."""
FUZZED_VEHICLE = 4
ZENOH_AT_S = 2.0
MAVLINK_AT_S = 5.0
ROUNDS = 20
MAVLINK_DATAGRAMS = 300
SEED = 7

MAV_CMD_NAV_LAND = 21


# ------------------------------------------------------------------------------ what is sent


def _patched(payload: bytes, offset: int, value: int) -> bytes:
    return payload[:offset] + bytes([value]) + payload[offset + 1 :]


def coord_forgeries(fleet: str, real: list[bytes], rng: random.Random) -> list[tuple[str, bytes]]:
    """One round of forged samples for ``<SOURCE>/coord``: ``(expected drop reason, payload)``.

    ``real`` are genuine samples of vehicle ``SOURCE`` captured earlier (their header gives its
    epoch and sequence numbers).
    """
    tag = fleet_tag(fleet)
    h = decode(real[-1]).header
    huge = Coord(1.0e6, 50.0)
    now_t = h.mission_time_s
    newest = encode(Header(tag, SOURCE, h.epoch, 2**32 - 1, now_t), huge)
    telemetry = Telemetry(
        LinkState.OK, 0, True, LandedState.IN_AIR, 50.0, (0.0,) * 3, (0.0,) * 3, 1e6, 1.0, 0, 0
    )
    return [
        ("wrong_fleet", _patched(newest, 4, newest[4] ^ 0xFF)),  # the fleet tag's first byte
        ("spoofed_sender", encode(Header(tag, 3, h.epoch, 2**32 - 1, now_t), huge)),
        ("replayed", rng.choice(real)),  # a genuine sample again, byte for byte
        ("replayed", encode(Header(tag, SOURCE, h.epoch, h.seq - 1, now_t), huge)),
        ("replayed", encode(Header(tag, SOURCE, h.epoch - 1, 2**32 - 1, now_t), huge)),
        ("wrong_version", _patched(newest, 2, 2)),
        ("unknown_type", _patched(newest, 3, 99)),
        ("malformed", b"\x00" + rng.randbytes(rng.randrange(0, 80))),
        ("malformed", newest[: rng.randrange(1, len(newest))]),
        ("foreign_key", encode(Header(tag, SOURCE, h.epoch, 2**32 - 1, now_t), telemetry)),
    ]


def _land_frame(target_system: int, target_component: int = 1, sysid: int = 255) -> bytes:
    enc = mav2.MAVLink(None, sysid, 190)
    msg = mav2.MAVLink_command_long_message(
        target_system, target_component, MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0
    )
    return msg.pack(enc)


def agent_fuzz(vid: int, rng: random.Random) -> tuple[str, bytes]:
    """A datagram for an agent's MAVLink port: ``(kind, bytes)``."""
    kind = rng.choice(("random", "truncated", "bad_crc", "foreign_system"))
    other = rng.choice([s for s in range(1, 256) if s != vid])
    enc = mav2.MAVLink(None, other, 1)
    frame = rng.choice(
        (
            mav2.MAVLink_heartbeat_message(2, 12, 0x81, 0x06040000, 4, 3),
            mav2.MAVLink_local_position_ned_message(1, 1e6, -1e6, 1e6, 99.0, 99.0, 99.0),
            mav2.MAVLink_command_ack_message(176, 0, 0, 0, vid, 191),
        )
    ).pack(enc)
    return kind, _mangle(kind, frame, rng)


def vehicle_fuzz(vid: int, rng: random.Random) -> tuple[str, bytes]:
    """A datagram for a vehicle's MAVLink ports: ``(kind, bytes)``."""
    kind = rng.choice(("random", "truncated", "bad_crc", "wrong_target"))
    enc = mav2.MAVLink(None, 255, 190)
    if rng.random() < 0.5:
        frame = _land_frame(rng.choice([s for s in range(1, 255) if s != vid]))
    else:
        sp = mav2.MAVLink_set_position_target_local_ned_message(
            0, vid, 99, 1, 0b110111111000, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0
        )  # for the right system but another component: must not fly the vehicle to 0, 0, 0
        frame = sp.pack(enc)
    return kind, _mangle(kind, frame, rng)


def _mangle(kind: str, frame: bytes, rng: random.Random) -> bytes:
    if kind == "random":
        return bytes([rng.randrange(0, 256) & 0x7F]) + rng.randbytes(rng.randrange(0, 300))
    if kind == "truncated":
        return frame[: rng.randrange(1, len(frame) - 2)]
    if kind == "bad_crc":
        return frame[:-1] + bytes([frame[-1] ^ 0x5A])
    return frame  # a valid frame, not for this receiver


# ------------------------------------------------------------------------------ the flight


@dataclass
class BadInputFlight:
    """What :func:`fly_bad_input` sent and when (wall ns), and what the agents logged."""

    run_dir: Path
    t0_ns: int = 0
    zenoh_sent: dict[str, int] = field(default_factory=dict)
    """Forged coord samples by expected drop reason (each received by agents 1 and 3)."""
    uplink_sent: int = 0
    """Forged uplink MAVLink messages for vehicle 2 (from a vehicle's sender id)."""
    command_replies: dict[str, tuple[str, str]] = field(default_factory=dict)
    """Forged command → (reply status, message)."""
    agent_fuzz_sent: dict[str, int] = field(default_factory=dict)
    vehicle_fuzz_sent: dict[str, int] = field(default_factory=dict)
    """Per kind, to each of the two ports of the vehicle."""
    marks_ns: dict[str, int] = field(default_factory=dict)

    def mission_s(self, mark: str) -> float:
        return (self.marks_ns[mark] - self.t0_ns) / 1e9

    def rows(self, vid: int) -> list[dict[str, str]]:
        """The rows of a vehicle's ``flight.csv`` from mission time 0 on."""
        with (self.run_dir / "vehicles" / str(vid) / "flight.csv").open() as f:
            return [
                r
                for r in csv.DictReader(f)
                if r["t_mission_s"] != "nan" and float(r["t_mission_s"]) >= 0.0
            ]

    def summary(self, vid: int) -> dict[str, Any]:
        return json.loads((self.run_dir / "vehicles" / str(vid) / "summary.json").read_text())

    def sim_counters(self, vid: int) -> dict[str, int]:
        """The counters the simulator of ``vid`` printed when it stopped."""
        log = (self.run_dir / "processes" / f"vehicle_{vid}_simulator.log").read_text()
        [line] = [x for x in log.splitlines() if x.startswith("tcpf-sim-vehicle stats ")]
        return json.loads(line.split(" ", 2)[2])["counters"]

    def write(self) -> None:
        doc = {k: str(v) if isinstance(v, Path) else v for k, v in asdict(self).items()}
        (self.run_dir / "bad_input.json").write_text(json.dumps(doc, indent=2), encoding="utf-8")


def _forge_zenoh(L: FleetLauncher, raw: zenoh.Session, f: BadInputFlight, rng: random.Random):
    fleet = L.fleet
    key = f"tcpf/{fleet}/{SOURCE}/coord"
    real: list[bytes] = []
    sub = raw.declare_subscriber(key, lambda s: real.append(s.payload.to_bytes()))
    try:
        wait_until(lambda: len(real) >= 30, 10, f"30 genuine samples of vehicle {SOURCE}")
    finally:
        sub.undeclare()
    block = zenoh.CongestionControl.BLOCK
    tag = fleet_tag(fleet)
    h = decode(real[-1]).header
    for _ in range(ROUNDS):
        for reason, payload in coord_forgeries(fleet, real, rng):
            raw.put(key, payload, congestion_control=block)
            f.zenoh_sent[reason] = f.zenoh_sent.get(reason, 0) + 1
        land = MavlinkFrame(COMMANDED, Direction.UP, _land_frame(COMMANDED))
        raw.put(
            f"tcpf/{fleet}/{COMMANDED}/mavlink/up",
            encode(Header(tag, 3, h.epoch, 0, math.nan), land),
            congestion_control=block,
        )
        f.uplink_sent += 1
        time.sleep(0.05)  # pacing: 20 rounds over ~1 s, not a burst


def _forge_commands(L: FleetLauncher, raw: zenoh.Session, f: BadInputFlight) -> None:
    tag, gs = fleet_tag(L.fleet), L.session.ground_station_id
    key = f"tcpf/{L.fleet}/{COMMANDED}/cmd"
    abort = Command.abort()
    forged = {
        "abort from a vehicle's id": encode(Header(tag, 3, time.time_ns(), 0, 0.0), abort),
        "abort replaying the GCS's first sequence number": encode(
            Header(tag, gs, L.session.epoch, 0, 0.0), abort
        ),
        "abort with another fleet's tag": encode(
            Header(fleet_tag("other"), 999, time.time_ns(), 0, 0.0), abort
        ),
        "garbage": b"\x00 not a command",
    }
    for what, payload in forged.items():
        replies = [decode(r.ok.payload.to_bytes()) for r in raw.get(key, payload=payload)]
        assert len(replies) == 1, (what, replies)
        body = replies[0].body
        f.command_replies[what] = (body.status.name, body.message)


def fly_bad_input(run_dir: Path) -> BadInputFlight:
    """The flight of the module docstring; the fleet is down (checked) when it returns."""
    L = launch(SCENARIO, run_dir)
    f = BadInputFlight(run_dir)
    rng = random.Random(SEED)
    raw: zenoh.Session | None = None
    socks: list[socket.socket] = []
    try:
        L.up()
        s, ids = L.session, list(L.scenario.vehicle_ids)
        view = FleetView(s, L.clock.monotonic, run_dir / "gcs" / "events.csv")
        assert_replies_ok(s.command(ids, Command.arm(), timeout_s=3.0))
        assert_replies_ok(s.command(ids, Command.takeoff(5.0), timeout_s=3.0))
        wait_until(
            lambda: all(
                v in (snap := view.snapshot())
                and snap[v].telemetry.landed_state == LandedState.IN_AIR
                and snap[v].telemetry.position_enu_m[2] > 4.0
                for v in ids
            ),
            60,
            "takeoff",
        )
        assert_replies_ok(s.command(ids, Command.prepare(), timeout_s=6.0))
        wait_until(
            lambda: all(
                v in (snap := view.snapshot()) and snap[v].telemetry.phase == AgentPhase.READY
                for v in ids
            ),
            90,
            "ready",
        )
        t0 = time.time_ns() + 1_000_000_000
        assert_replies_ok(s.command(ids, Command.start(t0), timeout_s=2.0))

        def until(mission_s: float) -> None:
            wait_until(lambda: time.time_ns() >= t0 + mission_s * 1e9, 30, f"t = {mission_s} s")

        raw = zenoh.open(ZenohSettings.loopback_client(L.plan.zenoh(0)).zenoh_config())
        until(ZENOH_AT_S)
        f.marks_ns["zenoh_start"] = time.time_ns()
        _forge_zenoh(L, raw, f, rng)
        _forge_commands(L, raw, f)
        f.marks_ns["zenoh_end"] = time.time_ns()

        until(MAVLINK_AT_S)
        f.marks_ns["mavlink_start"] = time.time_ns()
        agent_port = L.plan.vehicle(COMMANDED - 1).offboard_remote
        vp = L.plan.vehicle(FUZZED_VEHICLE - 1)
        for _ in range(3):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", 0))
            sock.setblocking(False)
            socks.append(sock)
        for _ in range(MAVLINK_DATAGRAMS):
            kind, data = agent_fuzz(COMMANDED, rng)
            socks[0].sendto(data, ("127.0.0.1", agent_port))
            f.agent_fuzz_sent[kind] = f.agent_fuzz_sent.get(kind, 0) + 1
            kind, data = vehicle_fuzz(FUZZED_VEHICLE, rng)
            socks[1].sendto(data, ("127.0.0.1", vp.offboard_listen))
            socks[2].sendto(data, ("127.0.0.1", vp.gcs_listen))
            f.vehicle_fuzz_sent[kind] = f.vehicle_fuzz_sent.get(kind, 0) + 1
            time.sleep(0.01)  # pacing: ~100 datagrams/s per port for ~3 s
        f.marks_ns["mavlink_end"] = time.time_ns()

        wait_until(
            lambda: all(
                v in (snap := view.snapshot()) and snap[v].telemetry.gamma >= T_F_S for v in ids
            ),
            60,
            "every γ at t_f",
        )
        view.close()
    finally:
        for sock in socks:
            sock.close()
        if raw is not None:
            raw.close()
        L.down()
        assert_all_down(L)
    f.t0_ns = f.summary(1)["t0_utc_ns"]
    f.write()
    return f


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> BadInputFlight:
    return fly_bad_input(tmp_path_factory.mktemp("bad_input") / "run")


def _listeners(vid: int) -> list[int]:
    sched = load_scenario(SCENARIO).schedule
    return sorted(v for v, nb in sched.in_neighbours.items() if vid in nb)


# ------------------------------------------------------------------------------ tests


CLEAN_STOP = ("tcpf-agent: stopped after", "tcpf-sim-vehicle loop", "tcpf-fleet: router stopped")
"""What each child prints last when it stops cleanly (agents, simulators, the router)."""


def test_nothing_crashed(flight: BadInputFlight) -> None:
    for log in (flight.run_dir / "processes").glob("*.log"):
        text = log.read_text()
        assert "Traceback" not in text, log.name
        assert any(s in text for s in CLEAN_STOP), log.name
    for v in range(1, 6):
        assert flight.summary(v)["transport"]["handler_errors"] == 0
        assert flight.summary(v)["mavlink"]["handler_errors"] == 0
        assert flight.sim_counters(v)["handler_errors"] == 0


def test_the_mission_still_converges(flight: BadInputFlight) -> None:
    arrivals = {v: flight.summary(v)["arrival_mission_s"] for v in range(1, 6)}
    assert all(t is not None for t in arrivals.values()), arrivals
    assert max(arrivals.values()) - min(arrivals.values()) < 0.1, arrivals
    for v in range(1, 6):  # nobody handed over: no forged LAND or ABORT got through
        phases = {r["phase"] for r in flight.rows(v)}
        assert phases <= {"RUNNING", "ARRIVED"}, (v, phases)
        assert {r["mode"] for r in flight.rows(v)} == {"OFFBOARD"}, v


def test_forged_gamma_never_enters_the_coordination(flight: BadInputFlight) -> None:
    for v in range(1, 6):
        for r in flight.rows(v):
            t, g, gd = float(r["t_mission_s"]), float(r["gamma"]), float(r["gamma_dot"])
            assert abs(g - t) < 1.0 and 0.5 < gd < 1.5, (v, r["t_mission_s"], g, gd)


def test_every_forged_sample_is_dropped_and_counted(flight: BadInputFlight) -> None:
    assert _listeners(SOURCE) == [1, 3]
    sent = flight.zenoh_sent
    assert sum(sent.values()) == 10 * ROUNDS
    for v in range(1, 6):
        counters = flight.summary(v)["transport"]
        expected = dict(sent) if v in _listeners(SOURCE) else {}
        if v == COMMANDED:  # the forged commands and uplink MAVLink
            expected = {"spoofed_sender": flight.uplink_sent + 1, "replayed": 1}
            expected.update(wrong_fleet=1, malformed=1)
        for reason in (r.value for r in DropReason):
            assert counters[reason] == expected.get(reason, 0), (v, reason, counters)


def test_forged_commands_are_refused_with_the_reason(flight: BadInputFlight) -> None:
    replies = flight.command_replies
    assert {status for status, _ in replies.values()} == {ReplyStatus.BAD_REQUEST.name}
    assert "only ground stations" in replies["abort from a vehicle's id"][1]
    assert (
        "sequence 0 is not after" in replies["abort replaying the GCS's first sequence number"][1]
    )
    assert "fleet tag" in replies["abort with another fleet's tag"][1]
    assert all(m.startswith(f"vehicle {COMMANDED}: ") for _, m in replies.values())


def test_fuzzed_mavlink_to_an_agent_is_dropped_and_counted(flight: BadInputFlight) -> None:
    sent = flight.agent_fuzz_sent
    c = flight.summary(COMMANDED)["mavlink"]
    # (garbage that happens to hold 0xFD and an unknown message id passes pymavlink's decoder,
    # which has no CRC seed for it, and is then counted by its source system)
    assert c["foreign_system"] >= sent["foreign_system"]
    assert c["truncated"] >= sent["truncated"] and c["bad_crc"] >= sent["bad_crc"]
    drops = sum(c[k] for k in ("malformed", "truncated", "bad_crc", "unknown_message"))
    assert drops + c["foreign_system"] >= sum(sent.values())
    assert c["invalid_telemetry"] == 0 and c["reconnects"] == 0
    for v in range(1, 6):
        if v != COMMANDED:  # the fleet's own links drop nothing
            other = flight.summary(v)["mavlink"]
            assert all(other[k] == 0 for k in ("malformed", "truncated", "bad_crc")), v


def test_fuzzed_mavlink_to_a_vehicle_is_dropped_and_counted(flight: BadInputFlight) -> None:
    sent = flight.vehicle_fuzz_sent
    c = flight.sim_counters(FUZZED_VEHICLE)
    both = {k: 2 * n for k, n in sent.items()}  # the same datagrams to both of its ports
    assert c["wrong_target"] == both["wrong_target"]
    assert c["truncated"] >= both["truncated"] and c["bad_crc"] >= both["bad_crc"]
    drops = sum(c[k] for k in ("malformed", "truncated", "bad_crc", "unknown_message"))
    assert drops + c["wrong_target"] >= sum(both.values())
    assert c["commands_unsupported"] == 0
    for v in range(1, 6):
        if v != FUZZED_VEHICLE:
            other = flight.sim_counters(v)
            assert all(other[k] == 0 for k in ("malformed", "truncated", "wrong_target")), v
