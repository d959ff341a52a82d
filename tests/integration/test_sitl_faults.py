"""Faults during one flight of the paper fleet: the MAVLink link between one agent and its
vehicle cut and restored, a vehicle process killed, the GCS killed and restarted.

One SITL flight serves the tests of the module (a module fixture; the same function is what
``bench/bench_faults.py`` measures), :func:`fly_faults`:

* The test starts the five simulators itself, into the launcher's supervisor, and points the
  agent of vehicle ``RELAYED`` (2) (``FleetOptions(external=...)``) at the test's UDP relay
  (:class:`TestRelay`) in front of its vehicle.
* The GCS is a separate ``tcpf-gcs mission run --no-land`` process, as an operator would run
  it (the launcher's own session is the fleet's router, not a GCS).
* At mission time ``CUT_AT_S`` (5 s) the relay drops every datagram both ways for
  ``CUT_FOR_S`` (2 s); at ``KILL_VEHICLE_AT_S`` (6 s) the simulator process of vehicle
  ``DEAD_VEHICLE`` (4) is killed (SIGKILL); at ``KILL_GCS_AT_S`` (9 s) the GCS process is
  killed (SIGKILL) and a new GCS, ``tcpf-gcs monitor --json``, is started; once every γ but
  the dead vehicle's (its agent suspends coordination while its link is lost) reached t_f a
  last ``tcpf-gcs status --json`` is taken and the fleet comes down.

The faults overlap on purpose (two vehicles unreachable at once from 6 s to 7 s, the GCS gone
while the fleet is still catching up with vehicle 2): each test checks one fault's
consequences. Timing is recorded (the flight's record, also written to ``faults.json`` in its
run directory), never asserted here.
"""

from __future__ import annotations

import csv
import json
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pytest
from fleet_helpers import assert_all_down, wait_until

from tcpf_core.ports import find_free_plan
from tcpf_core.scenario import load_scenario
from tcpf_core.transport.wire import AgentPhase
from tcpf_gcs.agent.mavlink_link import decode_px4_mode
from tcpf_gcs.fleet.launcher import SIM_READY, FleetLauncher, FleetOptions
from tcpf_gcs.gcs.fleet_view import FleetView

pytestmark = [pytest.mark.slow, pytest.mark.wallclock]

SCENARIO = Path("scenarios/paper_5quad.toml")
DEAD_VEHICLE = 4
KILL_VEHICLE_AT_S = 6.0
KILL_GCS_AT_S = 9.0
MONITOR_FOR_S = 5.0
GCS_NAME = "gcs mission run"
RELAYED = 2
CUT_AT_S, CUT_FOR_S = 5.0, 2.0
T_F_S = load_scenario(SCENARIO).mission.t_f_s

_MAV_V2 = 0xFD
_HEARTBEAT, _COMMAND_ACK, _STATUSTEXT = 0, 77, 253
_MAV_CMD_DO_SET_MODE = 176


def _gcs_argv(*args: str) -> list[str]:
    """``tcpf-gcs ARGS`` as a child process of this interpreter."""
    return [sys.executable, "-m", "tcpf_gcs.cli", *args]


# ------------------------------------------------------------------------------ records


@dataclass
class FlightRecord:
    """What a flight did and when (wall-clock ns; 0: did not happen)."""

    run_dir: Path
    t0_ns: int = 0
    """Mission time 0 (from the agents' summaries)."""
    marks_ns: dict[str, int] = field(default_factory=dict)
    """Wall time of each thing the test did or saw (``kill_vehicle``, ``cut``, ...)."""

    def mission_s(self, wall_ns: int) -> float:
        """Mission time of a wall-clock instant, s."""
        return (wall_ns - self.t0_ns) / 1e9

    def at(self, mark: str) -> float:
        """Mission time of a mark, s."""
        return self.mission_s(self.marks_ns[mark])

    def rows(self, vid: int) -> list[dict[str, str]]:
        """The rows of a vehicle's ``flight.csv`` from mission time 0 on."""
        with (self.run_dir / "vehicles" / str(vid) / "flight.csv").open() as f:
            return [r for r in csv.DictReader(f) if r["t_mission_s"] != "nan"]

    def rows_between(self, vid: int, lo_s: float, hi_s: float = float("inf")) -> list[dict]:
        return [r for r in self.rows(vid) if lo_s < float(r["t_mission_s"]) <= hi_s]

    def summary(self, vid: int) -> dict[str, Any]:
        return json.loads((self.run_dir / "vehicles" / str(vid) / "summary.json").read_text())

    def events(self, vid: int) -> list[tuple[float, str]]:
        """(mission time sent, text) of the events of vehicle ``vid`` the launcher received."""
        with (self.run_dir / "gcs" / "events.csv").open() as f:
            return [
                (float(e["mission_time_s"]), e["text"])
                for e in csv.DictReader(f)
                if int(e["sender"]) == vid
            ]

    def write(self) -> None:
        doc = {k: str(v) if isinstance(v, Path) else v for k, v in asdict(self).items()}
        (self.run_dir / "faults.json").write_text(json.dumps(doc, indent=2), encoding="utf-8")


@dataclass
class FaultFlight(FlightRecord):
    """The record of :func:`fly_faults`: what the GCS processes said, and what the relay saw
    of the relayed vehicle."""

    gcs_returncode: int | None = None
    gcs_log: str = ""
    monitor: list[tuple[int, dict[str, Any]]] = field(default_factory=list)
    """(wall ns the line was read, document) of each refresh of the new GCS."""
    status_returncode: int | None = None
    status: dict[str, Any] = field(default_factory=dict)
    modes: list[tuple[int, str]] = field(default_factory=list)
    """(wall ns, PX4 mode) of each HEARTBEAT of the relayed vehicle."""
    texts: list[tuple[int, str]] = field(default_factory=list)
    """(wall ns, text) of each STATUSTEXT of the relayed vehicle."""
    set_mode_acks: list[tuple[int, int]] = field(default_factory=list)
    """(wall ns, MAV_RESULT) of each COMMAND_ACK of DO_SET_MODE of the relayed vehicle."""
    relay_forwarded: int = 0
    relay_dropped: int = 0


# ------------------------------------------------------------------------------ helpers


def _running_view(L: FleetLauncher, view: FleetView, timeout_s: float) -> int:
    """Wait until every agent runs the mission; return an estimate of mission time 0 (ns)."""

    def all_running() -> bool:
        snap = view.snapshot()
        return all(
            v in snap and snap[v].telemetry.phase == AgentPhase.RUNNING
            for v in L.scenario.vehicle_ids
        )

    wait_until(all_running, timeout_s, "every agent running the mission")
    s = view.snapshot()[L.scenario.vehicle_ids[0]]
    return time.time_ns() - round((view.now_s() - s.received_s + s.mission_time_s) * 1e9)


def _until_mission_s(t0_ns: int, mission_s: float) -> None:
    wait_until(lambda: time.time_ns() >= t0_ns + mission_s * 1e9, 40, f"mission time {mission_s} s")


def _until_arrived(L: FleetLauncher, view: FleetView, lost: tuple[int, ...] = ()) -> None:
    """Every vehicle but the ``lost`` ones (whose agents suspend γ) at γ ≥ t_f."""
    t_f = L.scenario.mission.t_f_s
    wait_until(
        lambda: all(
            v in (snap := view.snapshot()) and snap[v].telemetry.gamma >= t_f
            for v in L.scenario.vehicle_ids
            if v not in lost
        ),
        60,
        "every γ at t_f",
    )


def _read_json_lines(proc: subprocess.Popen[str], out: list[tuple[int, dict[str, Any]]]) -> None:
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith("{"):
            out.append((time.time_ns(), json.loads(line)))


# ------------------------------------------------------------------------------ the flight


class TestRelay:
    """The test's UDP relay between one simulator's offboard link and its agent.

    It binds the port the simulator sends its offboard telemetry to (where the agent would
    be), forwards every datagram unchanged to the agent at ``agent_port`` and the agent's
    datagrams back to the simulator. :meth:`cut` drops every datagram both ways until
    :meth:`resume`. From the vehicle's frames it notes (wall ns, value) of each autopilot
    HEARTBEAT's PX4 mode, each STATUSTEXT and each COMMAND_ACK of DO_SET_MODE (its result).
    """

    __test__ = False  # not a test class for pytest

    def __init__(self, vehicle_port: int, agent_port: int) -> None:
        self._v = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._v.bind(("127.0.0.1", vehicle_port))
        self._a.bind(("127.0.0.1", 0))
        self._agent = ("127.0.0.1", agent_port)
        self._sim: tuple[str, int] | None = None
        self._cut = threading.Event()
        self._stop = threading.Event()
        self.forwarded = 0
        self.dropped = 0
        self.modes: list[tuple[int, str]] = []
        self.texts: list[tuple[int, str]] = []
        self.set_mode_acks: list[tuple[int, int]] = []
        self._thread = threading.Thread(target=self._run, name="test relay", daemon=True)
        self._thread.start()

    def cut(self) -> int:
        """Drop everything from now on; returns the wall time (ns)."""
        self._cut.set()
        return time.time_ns()

    def resume(self) -> int:
        """Forward again; returns the wall time (ns)."""
        self._cut.clear()
        return time.time_ns()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._v.close()
        self._a.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._v, self._a], [], [], 0.05)
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is self._v:
                    self._sim = addr
                    self._note(data)
                    dest, out = self._agent, self._a
                elif self._sim is not None:
                    dest, out = self._sim, self._v
                else:
                    continue
                if self._cut.is_set():
                    self.dropped += 1
                    continue
                try:
                    out.sendto(data, dest)
                    self.forwarded += 1
                except OSError:
                    self.dropped += 1

    def _note(self, data: bytes) -> None:
        now, i = time.time_ns(), 0
        while i + 12 <= len(data) and data[i] == _MAV_V2:
            n, flags, comp = data[i + 1], data[i + 2], data[i + 6]
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            payload = data[i + 10 : i + 10 + n].ljust(51, b"\0")  # MAVLink 2 trims zeros
            if msgid == _HEARTBEAT and comp == 1:
                self.modes.append((now, decode_px4_mode(struct.unpack_from("<I", payload)[0])))
            elif msgid == _STATUSTEXT:
                self.texts.append((now, payload[1:51].split(b"\0")[0].decode("utf-8", "replace")))
            elif msgid == _COMMAND_ACK and struct.unpack_from("<H", payload)[0] == (
                _MAV_CMD_DO_SET_MODE
            ):
                self.set_mode_acks.append((now, payload[2]))
            i += 12 + n + (13 if flags & 1 else 0)


def _sim_argv(L: FleetLauncher, vid: int) -> list[str]:
    """The simulator command line the launcher itself uses for ``vid``."""
    params = [a for k, v in L.scenario.autopilot_params.items() for a in ("--param", f"{k}={v}")]
    return [
        *(sys.executable, "-m", "sim_vehicles.cli", "--instance", str(vid - 1)),
        *("--scenario", str(L.scenario_path), "--port-offset", str(L.plan.offset)),
        *params,
    ]


def fly_faults(run_dir: Path) -> FaultFlight:
    """The faults flight (module docstring); the fleet is down (checked) when it returns."""
    plan = find_free_plan(20, start=2000 + (os.getpid() % 40) * 300, step=300)
    # The agent of the relayed vehicle listens where an instance beyond the fleet would: a
    # port find_free_plan checked free.
    agent_port = plan.vehicle(RELAYED - 1 + 10).offboard_remote
    ids = (1, 2, 3, 4, 5)
    ports = [agent_port if v == RELAYED else plan.vehicle(v - 1).offboard_remote for v in ids]
    urls = tuple(f"udpin://127.0.0.1:{p}" for p in ports)
    L = FleetLauncher(SCENARIO, run_dir, FleetOptions(port_offset=plan.offset, external=urls))
    assert tuple(L.scenario.vehicle_ids) == ids
    relay = TestRelay(plan.vehicle(RELAYED - 1).offboard_remote, agent_port)
    f = FaultFlight(
        run_dir, modes=relay.modes, texts=relay.texts, set_mode_acks=relay.set_mode_acks
    )
    monitor: subprocess.Popen[str] | None = None
    reader: threading.Thread | None = None
    try:
        for vid in ids:
            L.supervisor.start(f"vehicle {vid} simulator", _sim_argv(L, vid), ready=SIM_READY)
        for vid in ids:
            sim = L.supervisor.processes[f"vehicle {vid} simulator"]
            assert sim.wait_ready(1, 30.0), sim.tail()
        L.up()
        view = FleetView(L.session, L.clock.monotonic, run_dir / "gcs" / "events.csv")
        offset = str(L.plan.offset)
        gcs = L.supervisor.start(
            GCS_NAME,
            _gcs_argv("mission", "run", str(SCENARIO), "--port-offset", offset, "--no-land"),
        )
        t0 = _running_view(L, view, 180)
        _until_mission_s(t0, CUT_AT_S)
        f.marks_ns["cut"] = relay.cut()

        _until_mission_s(t0, KILL_VEHICLE_AT_S)
        sim = L.supervisor.processes[f"vehicle {DEAD_VEHICLE} simulator"]
        f.marks_ns["kill_vehicle"] = time.time_ns()
        os.kill(sim.pid, signal.SIGKILL)
        wait_until(lambda: sim.popen.poll() is not None, 5, "simulator dead")

        _until_mission_s(t0, CUT_AT_S + CUT_FOR_S)
        f.marks_ns["resume"] = relay.resume()

        _until_mission_s(t0, KILL_GCS_AT_S)
        f.marks_ns["kill_gcs"] = time.time_ns()
        os.kill(gcs.pid, signal.SIGKILL)
        wait_until(lambda: gcs.popen.poll() is not None, 5, "GCS dead")
        f.gcs_returncode = gcs.popen.returncode
        f.marks_ns["monitor_start"] = time.time_ns()
        monitor = subprocess.Popen(
            _gcs_argv(
                *("monitor", "--json", "--scenario", str(SCENARIO), "--port-offset", offset),
                *("--duration-s", str(MONITOR_FOR_S), "--rate-hz", "5"),
            ),
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        reader = threading.Thread(target=_read_json_lines, args=(monitor, f.monitor))
        reader.start()

        _until_arrived(L, view, lost=(DEAD_VEHICLE,))
        f.marks_ns["arrived"] = time.time_ns()
        monitor.wait(30)
        f.marks_ns["status_start"] = time.time_ns()
        status = subprocess.run(
            _gcs_argv("status", "--json", "--scenario", str(SCENARIO), "--port-offset", offset),
            capture_output=True,
            text=True,
            timeout=60,
        )
        f.marks_ns["status_end"] = time.time_ns()
        f.status_returncode = status.returncode
        f.status = json.loads(status.stdout)
        view.close()
    finally:
        if monitor is not None:
            if monitor.poll() is None:
                monitor.kill()
            monitor.wait(10)
        if reader is not None:
            reader.join(5)
        L.down()
        relay.close()
        assert_all_down(L)
    f.relay_forwarded, f.relay_dropped = relay.forwarded, relay.dropped
    f.gcs_log = L.supervisor.processes[GCS_NAME].log_path.read_text()
    f.t0_ns = f.summary(1)["t0_utc_ns"]
    f.write()
    return f


# ------------------------------------------------------------------------------ fixture


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> FaultFlight:
    return fly_faults(tmp_path_factory.mktemp("faults") / "run")


def _ids(f: FlightRecord) -> list[int]:
    return sorted(int(p.name) for p in (f.run_dir / "vehicles").iterdir())


def _arrivals(f: FlightRecord, ids: list[int]) -> dict[int, float]:
    return {v: f.summary(v)["arrival_mission_s"] for v in ids}


def _full_refreshes(f: FaultFlight) -> list[dict[str, Any]]:
    """The new GCS's refreshes that show every vehicle with telemetry and γ."""
    ids = _ids(f)
    return [
        doc
        for _, doc in f.monitor
        if sorted(v["vehicle_id"] for v in doc["vehicles"]) == ids
        and all(v["alive"] and v["gamma"] is not None for v in doc["vehicles"])
    ]


# ------------------------------------------------------------------------------ vehicle killed


def test_killed_vehicle_is_reported_by_its_agent(flight: FaultFlight) -> None:
    f = flight
    rows = f.rows_between(DEAD_VEHICLE, f.at("kill_vehicle"))
    assert rows[0]["link_ok"] == "1"  # its agent lives on: its log goes on after the kill
    lost = [float(r["t_mission_s"]) for r in rows if r["link_ok"] == "0"]
    assert lost and all(r["link_ok"] == "0" for r in rows if float(r["t_mission_s"]) > lost[0])
    texts = [t for _, t in f.events(DEAD_VEHICLE)]
    assert f"vehicle {DEAD_VEHICLE}: MAVLink link lost: nothing from the vehicle for 1 s" in texts
    assert not any("MAVLink link back" in t for t in texts)
    s = f.summary(DEAD_VEHICLE)
    assert s["phase"] in ("RUNNING", "ARRIVED") and s["mavlink"]["reconnects"] == 0


def test_the_gcs_shows_the_killed_vehicle_lost(flight: FaultFlight) -> None:
    f = flight
    # The GCS flying the mission showed it before it was killed itself: its warning from the
    # telemetry's link state, and the agent's event.
    lines = f.gcs_log.splitlines()
    assert f"mission: WARNING: vehicle {DEAD_VEHICLE}: MAVLink link lost" in lines
    prefix = f"mission: WARNING: vehicle {DEAD_VEHICLE}: MAVLink link lost: "
    assert any(line.startswith(prefix) for line in lines)
    # The new GCS shows it in every refresh that has the fleet's telemetry, and so does the
    # last status.
    full = _full_refreshes(f)
    assert full
    for doc in full:
        assert f"vehicle {DEAD_VEHICLE}: MAVLink link lost" in doc["warnings"], doc["warnings"]
        links = {v["vehicle_id"]: v["link"] for v in doc["vehicles"]}
        assert links[DEAD_VEHICLE] == "LOST" and set(links.values()) == {"OK", "LOST"}
    final = {v["vehicle_id"]: v["link"] for v in f.status["vehicles"]}
    assert final == {v: "LOST" if v == DEAD_VEHICLE else "OK" for v in _ids(f)}


def test_the_others_keep_coordinating_and_arrive_together(flight: FaultFlight) -> None:
    f = flight
    others = [v for v in _ids(f) if v != DEAD_VEHICLE]
    arrivals = _arrivals(f, others)
    assert all(t is not None for t in arrivals.values()), arrivals
    assert max(arrivals.values()) - min(arrivals.values()) < 0.1, arrivals
    for v in others:  # their neighbours' γ still enter their law after the kill
        late = f.rows_between(v, f.at("kill_vehicle") + 2.0, min(arrivals.values()))
        assert any(r["neighbours"] != "{}" for r in late)


def test_peers_drop_the_killed_vehicle_as_stale(flight: FaultFlight) -> None:
    f = flight
    listeners = [v for v in _ids(f) if str(DEAD_VEHICLE) in f.summary(v)["links"]]
    assert listeners
    for v in listeners:
        assert f.summary(v)["links"][str(DEAD_VEHICLE)]["stale"] > 0
        late = f.rows_between(v, f.at("kill_vehicle") + 3.0)
        assert all(str(DEAD_VEHICLE) not in r["neighbours"].strip("{}").split(";") for r in late)


# ------------------------------------------------------------------------------ GCS killed


def test_the_mission_goes_on_without_its_gcs(flight: FaultFlight) -> None:
    f = flight
    assert f.gcs_returncode == -signal.SIGKILL
    assert "mission: fly" in f.gcs_log.splitlines()
    t_f = T_F_S
    others = [v for v in _ids(f) if v != DEAD_VEHICLE]
    for v in _ids(f):
        rows = f.rows_between(v, f.at("kill_gcs"))
        assert {r["phase"] for r in rows} <= {"RUNNING", "ARRIVED"}, v
    for v in others:
        assert float(f.rows_between(v, f.at("kill_gcs"))[-1]["gamma"]) >= t_f
    assert all(f.summary(v)["arrival_mission_s"] is not None for v in others)
    # The agent of the dead vehicle suspended coordination when its link was lost: its γ is
    # frozen short of t_f and it never arrives.
    frozen = {r["gamma"] for r in f.rows_between(DEAD_VEHICLE, f.at("kill_gcs"))}
    assert len(frozen) == 1 and float(frozen.pop()) < t_f
    assert f.summary(DEAD_VEHICLE)["arrival_mission_s"] is None


def test_a_new_gcs_sees_every_vehicle_with_its_gamma(flight: FaultFlight) -> None:
    f = flight
    full = _full_refreshes(f)
    assert full, f.monitor[:2]
    first = {v["vehicle_id"]: v for v in full[0]["vehicles"]}
    assert all(v["phase"] == "RUNNING" for v in first.values())
    # What it shows is newer than anything the killed GCS could have seen.
    for vid, v in first.items():
        if vid != DEAD_VEHICLE:
            at_kill = f.rows_between(vid, f.at("kill_gcs"))[0]
            assert v["gamma"] > float(at_kill["gamma"]), (vid, v["gamma"], at_kill["gamma"])
    # The dead vehicle's γ stopped about when its link was declared lost (1 s after the kill).
    assert KILL_VEHICLE_AT_S < first[DEAD_VEHICLE]["gamma"] < KILL_GCS_AT_S
    assert f.status_returncode == 0, f.status
    t_f = T_F_S
    final = {v["vehicle_id"]: v for v in f.status["vehicles"]}
    assert sorted(final) == _ids(f)
    assert final.pop(DEAD_VEHICLE)["gamma"] == first[DEAD_VEHICLE]["gamma"]
    assert all(r["phase"] == "ARRIVED" and r["gamma"] >= t_f for r in final.values()), final


# ------------------------------------------------------------------------------ link loss


def test_link_loss_the_vehicle_holds_and_the_agent_re_engages(flight: FaultFlight) -> None:
    f = flight
    cut, resume = f.marks_ns["cut"], f.marks_ns["resume"]
    assert f.relay_dropped > 0 and f.relay_forwarded > 0
    before = [m for t, m in f.modes if t < cut]
    during = [m for t, m in f.modes if cut <= t < resume]
    after = [m for t, m in f.modes if t >= resume]
    assert before[-1] == "OFFBOARD"
    assert "AUTO.LOITER" in during, during  # PX4's offboard-loss failsafe: hold
    assert any("no offboard signal" in text for t, text in f.texts if cut <= t < resume)
    assert "OFFBOARD" in after, after
    assert [r for t, r in f.set_mode_acks if t >= resume][:1] == [0]  # MAV_RESULT_ACCEPTED
    texts = [t for _, t in f.events(RELAYED)]
    assert any("MAVLink link lost" in t for t in texts)
    assert any("MAVLink link back after" in t for t in texts)
    assert any("re-engaging OFFBOARD" in t for t in texts)
    rows = f.rows_between(RELAYED, f.at("cut"))
    assert {r["phase"] for r in rows} <= {"RUNNING", "ARRIVED"}  # never handed over
    assert "0" in {r["link_ok"] for r in rows if float(r["t_mission_s"]) < f.at("resume")}
    assert f.summary(RELAYED)["mavlink"]["reconnects"] >= 1


def test_after_a_link_loss_the_mission_goes_on(flight: FaultFlight) -> None:
    f = flight
    alive = [v for v in _ids(f) if v != DEAD_VEHICLE]
    arrivals = _arrivals(f, alive)
    assert all(t is not None for t in arrivals.values()), arrivals
    # (the relayed vehicle hung back in the failsafe hold and the fleet waited for it: they
    # arrive together, test_the_others_keep_coordinating_and_arrive_together)
    for v in alive:
        # (the mode in the logs comes from the 1 Hz HEARTBEAT)
        rows = f.rows_between(v, f.at("resume") + 3.0)
        assert all(r["mode"] == "OFFBOARD" for r in rows), v
