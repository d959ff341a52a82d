"""Security of a whole SITL fleet: MAVLink 2 signing, Zenoh authentication, loopback only.

Two fleets of the paper scenario (one after the other), real processes. The first,
:func:`fly_secured`, is secured both ways at once (MAVLink signing and Zenoh user/password)
and flies the whole paper mission, commanded by an authenticated GCS session:

* **MAVLink 2 signing** (``FleetOptions(signing_key_file=...)``: every simulator and agent
  shares one key). While the mission runs the test, with
  pymavlink's MAVLink 2 dialect on plain UDP sockets, sends every vehicle unsigned and
  wrongly signed COMMAND_LONGs on both of its ports (force-disarm, DO_SET_MODE AUTO.LAND,
  NAV_LAND, REQUEST_MESSAGE) and sends every agent a spoofed HEARTBEAT of its vehicle claiming
  POSCTL (a mode change the agent did not ask for: accepted, it would hand the vehicle over).
  Nothing is answered, nothing changes (the flight logs show every vehicle armed in OFFBOARD,
  its agent RUNNING, until it arrives), and every refused frame is counted: live in the
  vehicle's SYS_STATUS ``errors_count1`` (the simulator's signature rejections), at the end in
  the simulators' ``tcpf-sim-vehicle stats`` lines and the agents' ``summary.json``. A command
  signed with the key, sent the same way, is answered (the channel works; silence is refusal).
* **Zenoh user/password** (``FleetOptions(zenoh_credentials_file=..., zenoh_user=...,
  zenoh_password_file=...)``). The eclipse-zenoh wheel supports both user/password
  (``transport/auth/usrpwd``, used here) and TLS, including mutual TLS (``tls/`` locators and
  ``transport/link/tls``; shown at the session level in ``tests/transport/test_transport.py``).
  Client sessions without credentials or with a wrong password cannot open; a session in peer
  mode opens (a peer retries its connections in the background) but receives no γ while an
  authenticated GCS receives hundreds, and its ARM gets no answer (the vehicles stay
  disarmed); ``tcpf-gcs status`` fails without credentials and works with them; the
  authenticated GCS flies the mission (arm → takeoff → prepare → start → arrival).
* **Loopback only** (the second fleet): ``tcpf-fleet up`` with default options (the CLI, as
  a user runs it); every inet socket of the launcher and of each of its eleven children, from
  ``/proc/<pid>/fd`` and ``/proc/<pid>/net/{tcp,tcp6,udp,udp6}``, is bound to 127.0.0.1.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"  # before pymavlink: MAVLink 2 and working signing

import pytest
from fleet_helpers import assert_all_down, launch, wait_until
from proc_sockets import TCP_LISTEN, InetSocket, inet_sockets
from pymavlink.dialects.v20 import common as mav2

from tcpf_core.ports import VehiclePorts, check_free, find_free_plan
from tcpf_core.transport.wire import AgentPhase, Command, Coord, ReplyStatus, Telemetry
from tcpf_core.transport.zenoh_transport import FleetSession, TransportError, ZenohSettings
from tcpf_gcs.agent.mavlink_link import decode_px4_mode
from tcpf_gcs.fleet.launcher import FleetLauncher
from tcpf_gcs.fleet.supervisor import Supervisor
from tcpf_gcs.gcs.fleet_view import FleetView
from tcpf_gcs.gcs.mission import run_mission

pytestmark = [pytest.mark.slow, pytest.mark.wallclock]

SCENARIO = Path("scenarios/paper_5quad.toml")
LOOPBACK = "127.0.0.1"
ATTACKER_SYSID, OPERATOR_SYSID = 245, 246
PX4_POSCTL = 3 << 16
PX4_AUTO_LAND = (4 << 16) | (6 << 24)
_SIGNING_EPOCH_S = 1420070400  # MAVLink signing timestamps count 10 µs from 2015-01-01


def _gcs_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "tcpf_gcs.cli", *args]


def _summary(run_dir: Path, vid: int) -> dict[str, Any]:
    return json.loads((run_dir / "vehicles" / str(vid) / "summary.json").read_text())


# ------------------------------------------------------------------------------ MAVLink


def _encoder(sysid: int, key: bytes | None, link_id: int = 2) -> mav2.MAVLink:
    """A MAVLink 2 encoder of system ``sysid`` (component 190), signing with ``key`` if given."""
    enc = mav2.MAVLink(None, sysid, 190)
    if key is not None:
        enc.signing.secret_key = key
        enc.signing.sign_outgoing = True
        enc.signing.link_id = link_id
        enc.signing.timestamp = int((time.time() - _SIGNING_EPOCH_S) * 100_000)
    return enc


def _pack(enc: mav2.MAVLink, msg: Any) -> bytes:
    buf = msg.pack(enc)
    enc.seq = (enc.seq + 1) % 256
    return buf


def _attack_commands(vid: int) -> list[Any]:
    """COMMAND_LONGs that would change the vehicle's state, and one that would be answered."""

    def cmd(command: int, *params: float) -> Any:
        p = [*params, *[0.0] * (7 - len(params))]
        return mav2.MAVLink_command_long_message(vid, 1, command, 0, *p)

    return [
        cmd(mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196),  # disarm, forced (even in the air)
        cmd(mav2.MAV_CMD_DO_SET_MODE, mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 6),  # AUTO.LAND
        cmd(mav2.MAV_CMD_NAV_LAND),
        cmd(mav2.MAV_CMD_REQUEST_MESSAGE, mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
    ]


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOOPBACK, 0))
    s.setblocking(False)
    return s


def _drain(s: socket.socket) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(s.recv(65535))
        except BlockingIOError:
            return out


@dataclass
class VehicleProbe:
    """What one vehicle did with the test's frames (see :func:`_probe_vehicle`)."""

    vehicle_id: int
    rejected_before: int = -1
    """SYS_STATUS errors_count1 (signature rejections) before the attack."""
    rejected_after: int = -1
    """... once it had grown by the number of attack frames."""
    attack_frames: int = 0
    answers_to_attackers: int = 0
    """Datagrams the vehicle sent to the unsigned or wrongly signed senders."""
    armed_after: bool = False
    mode_after: str = ""
    """From the first HEARTBEAT after the attack."""
    signed_ack: int | None = None
    """COMMAND_ACK result of the same REQUEST_MESSAGE, signed with the key."""


class _Operator:
    """A GCS-link peer of one vehicle that signs with the fleet's key."""

    def __init__(self, port: int, vid: int, key: bytes) -> None:
        self.sock = _udp()
        self.dest = (LOOPBACK, port)
        self.vid = vid
        self.enc = _encoder(OPERATOR_SYSID, key)
        self.dec = mav2.MAVLink(None, OPERATOR_SYSID, 190)
        self.dec.signing.secret_key = key  # incoming frames must carry valid signatures
        self.dec.robust_parsing = True
        self._next_heartbeat_s = 0.0

    def send(self, msg: Any) -> None:
        self.sock.sendto(_pack(self.enc, msg), self.dest)

    def poll(self) -> list[Any]:
        """Messages of the vehicle received since the last call (a heartbeat sent each 0.5 s,
        which keeps this peer known to the vehicle)."""
        now = time.monotonic()
        if now >= self._next_heartbeat_s:
            self._next_heartbeat_s = now + 0.5
            self.send(
                mav2.MAVLink_heartbeat_message(
                    mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
                )
            )
        out = []
        for data in _drain(self.sock):
            for m in self.dec.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA" and m.get_srcSystem() == self.vid:
                    out.append(m)
        return out

    def wait_for(self, pred: Callable[[Any], bool], timeout_s: float, what: str) -> Any:
        def found() -> Any:
            return next((m for m in self.poll() if pred(m)), None)

        return wait_until(found, timeout_s, f"vehicle {self.vid}: {what}")

    def close(self) -> None:
        self.sock.close()


def _probe_vehicle(ports: VehiclePorts, vid: int, key: bytes) -> VehicleProbe:
    """Unsigned and wrongly signed commands to both ports of vehicle ``vid``; then the same
    REQUEST_MESSAGE signed with the key."""
    p = VehicleProbe(vid)
    op = _Operator(ports.gcs_listen, vid, key)
    unsigned, forged = _udp(), _udp()
    try:
        p.rejected_before = op.wait_for(
            lambda m: m.get_type() == "SYS_STATUS", 10.0, "SYS_STATUS"
        ).errors_count1
        plain = _encoder(ATTACKER_SYSID, None)
        wrong = _encoder(ATTACKER_SYSID, secrets.token_bytes(32))
        for msg in _attack_commands(vid):
            for port in (ports.gcs_listen, ports.offboard_listen):
                unsigned.sendto(_pack(plain, msg), (LOOPBACK, port))
                p.attack_frames += 1
            forged.sendto(_pack(wrong, msg), (LOOPBACK, ports.gcs_listen))
            p.attack_frames += 1
        expected = p.rejected_before + p.attack_frames
        p.rejected_after = op.wait_for(
            lambda m: m.get_type() == "SYS_STATUS" and m.errors_count1 >= expected,
            10.0,
            "every attack frame counted",
        ).errors_count1
        # The vehicle handled every attack frame before that SYS_STATUS: any answer to the
        # attackers would be in their sockets by now.
        p.answers_to_attackers = len(_drain(unsigned)) + len(_drain(forged))
        hb = op.wait_for(
            lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, 5.0, "HEARTBEAT"
        )
        p.armed_after = bool(hb.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED)
        p.mode_after = decode_px4_mode(hb.custom_mode)
        op.send(_attack_commands(vid)[-1])
        ack = op.wait_for(
            lambda m: m.get_type() == "COMMAND_ACK" and m.command == mav2.MAV_CMD_REQUEST_MESSAGE,
            5.0,
            "COMMAND_ACK of the signed command",
        )
        p.signed_ack = ack.result
    finally:
        op.close()
        unsigned.close()
        forged.close()
    return p


def _spoof_agent(ports: VehiclePorts, vid: int) -> int:
    """An unsigned and a wrongly signed HEARTBEAT "from vehicle ``vid``" claiming POSCTL, to the
    port its agent listens on; returns the number of frames sent."""
    hb = mav2.MAVLink_heartbeat_message(
        mav2.MAV_TYPE_QUADROTOR,
        mav2.MAV_AUTOPILOT_PX4,
        mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav2.MAV_MODE_FLAG_SAFETY_ARMED,
        PX4_POSCTL,
        mav2.MAV_STATE_ACTIVE,
        3,
    )
    s = _udp()
    try:
        for key in (None, secrets.token_bytes(32)):
            enc = mav2.MAVLink(None, vid, 1)  # the vehicle's own system and component
            if key is not None:
                enc.signing.secret_key = key
                enc.signing.sign_outgoing = True
                enc.signing.timestamp = int((time.time() - _SIGNING_EPOCH_S) * 100_000)
            s.sendto(_pack(enc, hb), (LOOPBACK, ports.offboard_remote))
    finally:
        s.close()
    return 2


def _sim_counters(L: FleetLauncher, vid: int) -> dict[str, int]:
    """The counters a simulator printed when it stopped (``tcpf-sim-vehicle stats {...}``)."""
    log = L.supervisor.processes[f"vehicle {vid} simulator"].log_path.read_text()
    lines = [x for x in log.splitlines() if x.startswith("tcpf-sim-vehicle stats ")]
    assert lines, f"vehicle {vid}: no stats line in its simulator's log"
    return json.loads(lines[-1].split(" ", 2)[2])["counters"]


@dataclass
class SecuredFlight:
    """What the secured fleet's flight showed (see :func:`fly_secured`)."""

    run_dir: Path
    sim_ready_lines: list[str] = field(default_factory=list)
    # MAVLink 2 signing
    probes: dict[int, VehicleProbe] = field(default_factory=dict)
    spoofs_sent: dict[int, int] = field(default_factory=dict)
    probes_done_mission_s: float = math.nan
    arrivals: dict[int, float] = field(default_factory=dict)
    sim_counters: dict[int, dict[str, int]] = field(default_factory=dict)
    agent_mavlink: dict[int, dict[str, int]] = field(default_factory=dict)
    # Zenoh user/password
    refused: list[str] = field(default_factory=list)
    """Errors of the client sessions that could not open."""
    peer_opened: bool = False
    received: dict[str, int] = field(default_factory=dict)
    """Samples received by the peer and the GCS: ``"peer Coord"``, ``"gcs Telemetry"``, ..."""
    peer_arm: ReplyStatus | None = None
    armed_after_peer_arm: dict[int, bool] = field(default_factory=dict)
    status_without: subprocess.CompletedProcess[str] | None = None
    status_with: subprocess.CompletedProcess[str] | None = None
    armed_at_end: dict[int, bool] = field(default_factory=dict)
    phases_at_end: dict[int, str] = field(default_factory=dict)


def fly_secured(run_dir: Path) -> SecuredFlight:
    """The secured fleet's flight (module docstring); the fleet is down (checked) when it
    returns."""
    secrets_dir = run_dir.parent / "secrets"
    secrets_dir.mkdir(parents=True, exist_ok=True)
    key = secrets.token_bytes(32)
    key_file = secrets_dir / "fleet.key"
    key_file.write_text(key.hex() + "\n")
    agent_pw, gcs_pw = secrets.token_hex(8), secrets.token_hex(8)
    users = secrets_dir / "users.txt"
    users.write_text(f"agent:{agent_pw}\ngcs:{gcs_pw}\n")
    agent_pw_file, gcs_pw_file = secrets_dir / "agent.pw", secrets_dir / "gcs.pw"
    agent_pw_file.write_text(agent_pw + "\n")
    gcs_pw_file.write_text(gcs_pw + "\n")
    L = launch(
        SCENARIO,
        run_dir,
        signing_key_file=key_file,
        zenoh_credentials_file=users,
        zenoh_user="agent",
        zenoh_password_file=agent_pw_file,
    )
    f = SecuredFlight(run_dir)
    port, fleet = L.plan.zenoh(0), L.fleet
    sessions: list[FleetSession] = []
    mission: dict[str, Any] = {}
    flyer: threading.Thread | None = None
    try:
        L.up()  # every agent authenticated: the router admits them, all healthy
        f.sim_ready_lines = [
            line
            for p in L.supervisor.processes.values()
            for line in p.ready_lines
            if "sysid" in line
        ]
        # ---- Zenoh: who may open a session, who hears and commands the fleet
        for intruder in (
            ZenohSettings.loopback_client(port),
            ZenohSettings.loopback_client(port, user="gcs", password="guess"),
            ZenohSettings.loopback_client(port, user="mallory", password=gcs_pw),
        ):
            with pytest.raises(TransportError, match="cannot open") as err:
                sessions.append(FleetSession(fleet, intruder))
            f.refused.append(str(err.value))
        peer = FleetSession(fleet, ZenohSettings.loopback_peer([port]), ground_station_id=301)
        sessions.append(peer)
        f.peer_opened = True
        gcs = FleetSession(
            fleet,
            ZenohSettings.loopback_client(port, user="gcs", password=gcs_pw),
            ground_station_id=300,
        )
        sessions.append(gcs)
        counts = {(who, kind): 0 for who in ("peer", "gcs") for kind in (Coord, Telemetry)}

        def counter(key: tuple[str, type]) -> Callable[[Any], None]:
            def on(_rx: Any) -> None:
                counts[key] += 1

            return on

        for ck in counts:
            (peer if ck[0] == "peer" else gcs).on(ck[1], counter(ck))
        # Telemetry (with γ) flows from bring-up on, γ samples (Coord) during the mission: the
        # peer is listening from here to the end of the mission, in which the authenticated GCS
        # receives thousands of both.
        wait_until(
            lambda: counts["gcs", Telemetry] >= 100, 30.0, "telemetry at the authenticated GCS"
        )
        ids = list(L.scenario.vehicle_ids)
        f.peer_arm = peer.command([1], Command.arm(), timeout_s=2.0)[1].status
        view = FleetView(gcs, time.monotonic, run_dir / "gcs" / "events.csv")
        wait_until(lambda: len(view.snapshot()) == len(ids), 10.0, "telemetry of every vehicle")
        f.armed_after_peer_arm = {v: s.telemetry.armed for v, s in view.snapshot().items()}
        offset = str(L.plan.offset)
        base = ("status", "--json", "--scenario", str(SCENARIO), "--port-offset", offset)
        f.status_without = subprocess.run(
            _gcs_argv(*base), capture_output=True, text=True, timeout=60
        )
        creds = ("--zenoh-user", "gcs", "--zenoh-password-file", str(gcs_pw_file))
        f.status_with = subprocess.run(
            _gcs_argv(*base, *creds), capture_output=True, text=True, timeout=60
        )

        # ---- the authenticated GCS flies the mission; MAVLink attacks while it runs
        def fly() -> None:
            try:
                mission["out"] = run_mission(
                    gcs, L.scenario, view, start_lead_s=1.5, land=False, hold_after_s=0.0
                )
            except BaseException as exc:  # re-raised by the test thread
                mission["error"] = exc

        flyer = threading.Thread(target=fly, name="mission")
        flyer.start()

        def running() -> bool:
            snap = view.snapshot()
            return "error" in mission or all(
                v in snap and snap[v].telemetry.phase == AgentPhase.RUNNING for v in ids
            )

        wait_until(running, 180.0, "every agent running the mission")
        if "error" not in mission:
            for vid in ids:
                f.spoofs_sent[vid] = _spoof_agent(L.plan.vehicle(vid - 1), vid)
            for vid in ids:
                f.probes[vid] = _probe_vehicle(L.plan.vehicle(vid - 1), vid, key)
            snap = view.snapshot()
            f.probes_done_mission_s = max(s.mission_time_s for s in snap.values())
        flyer.join(120.0)
        snap = view.snapshot()
        f.received = {f"{who} {kind.__name__}": n for (who, kind), n in counts.items()}
        f.phases_at_end = {v: AgentPhase(s.telemetry.phase).name for v, s in snap.items()}
        f.armed_at_end = {v: s.telemetry.armed for v, s in snap.items()}
        view.close()
    finally:
        if flyer is not None and flyer.is_alive():
            flyer.join(120.0)
        for s in sessions:
            s.close()
        L.down()
        assert_all_down(L)
    if "error" in mission:
        raise mission["error"]
    for vid in L.scenario.vehicle_ids:
        s = _summary(run_dir, vid)
        f.arrivals[vid] = s["arrival_mission_s"]
        f.agent_mavlink[vid] = s["mavlink"]
        f.sim_counters[vid] = _sim_counters(L, vid)
    return f


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> SecuredFlight:
    return fly_secured(tmp_path_factory.mktemp("secured") / "run")


def test_the_signed_fleet_flies_the_paper_mission(flight: SecuredFlight) -> None:
    f = flight
    assert len(f.sim_ready_lines) == 5 and all("signing=on" in x for x in f.sim_ready_lines)
    assert all(t is not None for t in f.arrivals.values()), f.arrivals
    assert max(f.arrivals.values()) - min(f.arrivals.values()) <= 0.05, f.arrivals
    for vid, counters in f.agent_mavlink.items():  # the agents heard only signed frames...
        assert counters["rx_frames"] > 1000, (vid, counters)
    for vid, counters in f.sim_counters.items():  # ...and the vehicles only signed setpoints
        assert counters["frames_in"] > 1000 and counters["invalid_setpoint"] == 0, (vid, counters)


def test_unsigned_and_wrongly_signed_commands_are_refused(flight: SecuredFlight) -> None:
    f = flight
    assert sorted(f.probes) == [1, 2, 3, 4, 5]
    for vid, p in f.probes.items():
        assert p.attack_frames == 12
        # Counted live (SYS_STATUS errors_count1), exactly, and never answered...
        assert p.rejected_after - p.rejected_before == p.attack_frames, p
        assert p.answers_to_attackers == 0, p
        # ...while the same request signed with the key is.
        assert p.signed_ack == mav2.MAV_RESULT_ACCEPTED, p
        # Not disarmed, not landing: still flying the mission.
        assert p.armed_after and p.mode_after == "OFFBOARD", p
        # The simulator's own counters at shutdown: the 8 unsigned frames (4 per port) and
        # the 4 of the wrong key, nothing else.
        c = f.sim_counters[vid]
        assert (c["unsigned_rejected"], c["bad_signature"]) == (8, 4), (vid, c)


def test_the_attacks_changed_nothing_in_the_flight(flight: SecuredFlight) -> None:
    f = flight
    for vid in f.probes:
        path = f.run_dir / "vehicles" / str(vid) / "flight.csv"
        with path.open() as fh:
            header = fh.readline().strip().split(",")
            rows = [dict(zip(header, line.strip().split(","), strict=True)) for line in fh]
        flown = [r for r in rows if r["t_mission_s"] != "nan" and float(r["t_mission_s"]) >= 0]
        # Until the last probe and beyond: armed, OFFBOARD, the agent never handed over.
        assert float(flown[-1]["t_mission_s"]) > f.probes_done_mission_s
        assert {r["armed"] for r in flown} == {"1"}, vid
        assert {r["mode"] for r in flown} == {"OFFBOARD"}, vid
        assert {r["phase"] for r in flown} <= {"RUNNING", "ARRIVED"}, vid


def test_agents_refuse_a_spoofed_vehicle(flight: SecuredFlight) -> None:
    f = flight
    for vid, sent in f.spoofs_sent.items():
        c = f.agent_mavlink[vid]
        # One unsigned, one wrongly signed HEARTBEAT; the vehicle itself signs everything.
        assert sent == 2
        assert (c["unsigned_rejected"], c["bad_signature"]) == (1, 1), (vid, c)


# ------------------------------------------------------------------------------ Zenoh auth


def test_sessions_without_credentials_cannot_open(flight: SecuredFlight) -> None:
    f = flight
    assert len(f.refused) == 3
    for text in f.refused:
        assert "cannot open the Zenoh session" in text
    r = f.status_without
    assert r is not None and r.returncode == 1, r
    assert "cannot reach fleet" in r.stderr, r.stderr


def test_an_unauthenticated_peer_receives_nothing_and_commands_nothing(
    flight: SecuredFlight,
) -> None:
    f = flight
    assert f.peer_opened
    n = f.received
    assert n["gcs Telemetry"] >= 100 and n["gcs Coord"] >= 300, n
    assert n["peer Telemetry"] == 0 and n["peer Coord"] == 0, n
    assert f.peer_arm in (ReplyStatus.UNKNOWN_VEHICLE, ReplyStatus.TIMEOUT), f.peer_arm
    assert f.armed_after_peer_arm == dict.fromkeys(range(1, 6), False)


def test_the_authenticated_gcs_commands_the_fleet(flight: SecuredFlight) -> None:
    f = flight
    r = f.status_with
    assert r is not None and r.returncode == 0, (r.stdout, r.stderr)
    doc = json.loads(r.stdout)
    assert sorted(v["vehicle_id"] for v in doc["vehicles"]) == [1, 2, 3, 4, 5]
    assert doc["failed"] == []
    # It flew them: armed, took off, started, all arrived (still armed, holding at the end).
    assert f.armed_at_end == dict.fromkeys(range(1, 6), True)
    assert set(f.phases_at_end.values()) == {"ARRIVED"}, f.phases_at_end
    for vid in range(1, 6):
        s = _summary(f.run_dir, vid)
        assert s["t0_utc_ns"] and s["arrival_mission_s"] is not None, s


# ------------------------------------------------------------------------------ loopback only


def test_nothing_of_a_default_fleet_listens_beyond_loopback(tmp_path: Path) -> None:
    plan = find_free_plan(20, start=2000 + (os.getpid() % 40) * 300, step=300)
    run_dir = tmp_path / "run"
    sup = Supervisor(tmp_path / "processes")
    argv = [sys.executable, "-m", "tcpf_gcs.fleet.cli", "up", str(SCENARIO)]
    argv += ["--port-offset", str(plan.offset), "--run-dir", str(run_dir)]
    argv += ["--state-dir", str(tmp_path / "state")]
    launcher = sup.start("tcpf-fleet up", argv, ready=r"tcpf-fleet: fleet .* up in")
    sockets: dict[str, list[InetSocket]] = {}
    try:
        assert launcher.wait_ready(1, 90.0), launcher.tail()
        state = json.loads((run_dir / "run.json").read_text())
        pids = {"launcher": state["launcher_pid"], **state["processes"]}
        assert pids["launcher"] == launcher.pid and len(pids) == 12, pids  # + router
        sockets = {name: inet_sockets(pid) for name, pid in pids.items()}
    finally:
        rc = sup.stop("tcpf-fleet up", timeout_s=30.0)
    assert rc == 0, launcher.tail()
    # Every socket of every process is on loopback: bound there, and (if connected) to a
    # loopback peer; none is IPv6.
    outside = {
        name: [
            s for s in socks if s.local[0] != LOOPBACK or s.remote[0] not in (LOOPBACK, "0.0.0.0")
        ]
        for name, socks in sockets.items()
    }
    assert all(not bad for bad in outside.values()), outside
    # The expected listeners are among them (the scan sees what it must see).
    listening = {
        name: {s.local[1] for s in socks if s.table == "udp" or s.state == TCP_LISTEN}
        for name, socks in sockets.items()
    }
    assert listening["zenoh router"] == {plan.zenoh(0)}, listening["zenoh router"]
    assert listening["launcher"] == set(), listening["launcher"]  # a client: listens nowhere
    for vid in range(1, 6):
        vp = plan.vehicle(vid - 1)
        assert {vp.offboard_listen, vp.gcs_listen} <= listening[f"vehicle {vid} simulator"]
        assert vp.offboard_remote in listening[f"vehicle {vid} agent"]
    check_free(plan.udp_ports(range(5)), [(plan.zenoh(0), "fleet Zenoh router")])
