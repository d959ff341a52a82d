"""The paper mission over a real IP network: one Linux network namespace per vehicle host.

:func:`fly_multihost` builds the network of ``tests/netns.py`` (root only; skipped with the
reason where namespaces cannot be made):

* the **GCS host** is the root namespace: this test process hosts the fleet's Zenoh router,
  listening on the bridge address only (``tcp/10.77.X.1:PORT`` from a JSON5 file, never on all
  interfaces), and flies the mission from that session (:func:`~tcpf_gcs.gcs.mission.run_mission`);
* each **vehicle host** ``v1`` … ``v5`` is a namespace with one veth to the bridge; it runs one
  ``tcpf-sim-vehicle`` and one ``tcpf-agent`` (``ip netns exec``, under a
  :class:`~tcpf_gcs.fleet.supervisor.Supervisor`), talking MAVLink on the namespace's own
  loopback on PX4 SITL's default ports (every host has its own), the agent a Zenoh client of
  the router's bridge address (``--zenoh-config``): every γ crosses the IP network twice
  (vehicle host → router → vehicle host);
* at mission time ``CUT_AT_S`` (5 s) the link of vehicle ``PARTITIONED`` (2) is taken down at
  the bridge (``ip link set <veth> down``) for ``CUT_FOR_S`` (2.5 s), then brought up again.

Vehicle 2 receives only from 1; 3 and 4 receive from it in D2, 5 in D3 (the paper's schedule).
During the cut its peers drop it as stale (``stale_timeout_s`` = 0.5 s), it flies on alone
(RUNNING, no neighbour), and the others stay connected in the integral sense without it
(5 ← 4 ← 3 ← 5 and 1 ← 3, 5). Zenoh's session lease (10 s) outlives the cut, so the TCP
connection is not lost: it is retransmitted once the link is back and vehicle 2 re-converges.

**The spread bound.** Every vehicle must arrive within ``SPREAD_BOUND_S`` = 0.05 s of the
others, the bound of the unpartitioned SITL mission (``tests/proof/test_proof_paper_sitl.py``):
the link comes back ≈ 12 s before arrival, and the exact coordination rate of the paper's
schedule is 0.56 1/s (``docs/theory.md``), so whatever disagreement the partition built up
is multiplied by ≈ e^(−0.56·12) ≈ 1/800 before the vehicles arrive.

Timing (recovery after the link is back, latency over the bridge) is recorded in the flight's
record, never asserted; ``bench/bench_security.py`` measures it from the same function.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pytest
from fleet_helpers import wait_until
from netns import NamespacesUnavailable, VirtualNetwork
from proc_sockets import TCP_ESTABLISHED, TCP_LISTEN, inet_sockets

from tcpf_core.ports import find_free_plan
from tcpf_core.scenario import load_scenario
from tcpf_core.transport.wire import LinkState
from tcpf_core.transport.zenoh_transport import FleetSession, ZenohSettings
from tcpf_gcs.fleet.launcher import AGENT_READY, SIM_READY
from tcpf_gcs.fleet.supervisor import Supervisor
from tcpf_gcs.gcs.fleet_view import FleetView
from tcpf_gcs.gcs.mission import run_mission

pytestmark = [pytest.mark.slow, pytest.mark.wallclock]

SCENARIO = Path("scenarios/paper_5quad.toml")
PARTITIONED = 2
PEERS_OF_PARTITIONED = (3, 4, 5)
"""The vehicles that receive vehicle 2's γ in the paper's schedule."""
CUT_AT_S, CUT_FOR_S = 5.0, 2.5
STALE_TIMEOUT_S = 0.5
"""The agents' ``stale_timeout_s`` (their default)."""
SPREAD_BOUND_S = 0.05


@dataclass
class MultihostFlight:
    """What :func:`fly_multihost` set up, did and saw (wall-clock ns; 0: did not happen)."""

    run_dir: Path
    cut: bool
    prefix: str = ""
    gateway: str = ""
    addresses: dict[int, str] = field(default_factory=dict)
    router_port: int = 0
    router_listeners: list[tuple[str, int]] = field(default_factory=list)
    """Listening sockets of this process on the router's port."""
    agent_connections: dict[int, list[tuple[tuple[str, int], tuple[str, int]]]] = field(
        default_factory=dict
    )
    """(local, remote) of each agent's established TCP connections, seen in its namespace."""
    t0_ns: int = 0
    marks_ns: dict[str, int] = field(default_factory=dict)
    returncodes: dict[str, int | None] = field(default_factory=dict)
    leftovers: list[str] = field(default_factory=list)
    """Namespaces and links of the network that still existed after teardown."""
    cpu_s: dict[str, tuple[float, float]] = field(default_factory=dict)
    """(CPU time, lifetime) of each child just before it was stopped, s."""

    def at(self, mark: str) -> float:
        """Mission time of a mark, s."""
        return (self.marks_ns[mark] - self.t0_ns) / 1e9

    def rows(self, vid: int) -> list[dict[str, str]]:
        """The rows of a vehicle's ``flight.csv`` from mission time 0 on."""
        with (self.run_dir / "vehicles" / str(vid) / "flight.csv").open() as f:
            return [r for r in csv.DictReader(f) if r["t_mission_s"] != "nan"]

    def rows_between(self, vid: int, lo_s: float, hi_s: float) -> list[dict[str, str]]:
        return [r for r in self.rows(vid) if lo_s < float(r["t_mission_s"]) <= hi_s]

    def summary(self, vid: int) -> dict[str, Any]:
        return json.loads((self.run_dir / "vehicles" / str(vid) / "summary.json").read_text())

    def write(self) -> None:
        doc = {k: str(v) if isinstance(v, Path) else v for k, v in asdict(self).items()}
        (self.run_dir / "multihost.json").write_text(json.dumps(doc, indent=2), encoding="utf-8")


def process_cpu_s(pid: int) -> tuple[float, float]:
    """(CPU time used, time since it started) of process ``pid``, s (from ``/proc``)."""
    tick = os.sysconf("SC_CLK_TCK")
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    uptime_s = float(Path("/proc/uptime").read_text().split()[0])
    # Fields after the name: utime, stime are the 12th and 13th, starttime the 20th.
    return (int(fields[11]) + int(fields[12])) / tick, uptime_s - int(fields[19]) / tick


def neighbours(row: dict[str, str]) -> set[int]:
    """The neighbours whose γ entered the law at a flight-log row (``{2;5}``)."""
    text = row["neighbours"].strip("{}")
    return {int(x) for x in text.split(";")} if text else set()


class _Cutter:
    """Cuts the partitioned host's link at mission time ``CUT_AT_S`` and restores it
    ``CUT_FOR_S`` later (mission time from the other vehicles' telemetry), in a thread."""

    def __init__(self, net: VirtualNetwork, view: FleetView, marks: dict[str, int]) -> None:
        self._net, self._view, self._marks = net, view, marks
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="cutter", daemon=True)
        self._thread.start()

    def _mission_s(self) -> float:
        snap, now = self._view.snapshot(), self._view.now_s()
        ts = [
            s.mission_time_s + (now - s.received_s)
            for v, s in snap.items()
            if v != PARTITIONED and not math.isnan(s.mission_time_s)
        ]
        return max(ts, default=math.nan)

    def _until(self, mission_s: float) -> bool:
        while not self._stop.is_set():
            if self._mission_s() >= mission_s:
                return True
            self._stop.wait(0.01)
        return False

    def _run(self) -> None:
        label = f"v{PARTITIONED}"
        try:
            if not self._until(CUT_AT_S):
                return
            self._net.cut(label)
            self._marks["cut"] = time.time_ns()
            # Restored however this ends, once cut.
            try:
                self._until(CUT_AT_S + CUT_FOR_S)
            finally:
                self._net.restore(label)
                self._marks["restore"] = time.time_ns()
        except BaseException as exc:  # reported by the test thread
            self.error = exc

    def close(self) -> None:
        self._stop.set()
        self._thread.join(10.0)


def fly_multihost(run_dir: Path, *, cut: bool = True) -> MultihostFlight:
    """Fly the paper mission across namespaces (module docstring), with the partition if
    ``cut``. Everything is stopped, reaped and removed when it returns (recorded in the
    flight's ``returncodes`` and ``leftovers``).

    Raises
    ------
    NamespacesUnavailable
        If the network cannot be built here (not root, no ``ip``, a restricted container).
    """
    scenario = load_scenario(SCENARIO)
    ids = list(scenario.vehicle_ids)
    # Only the router's port is taken in this (the root) namespace; every vehicle host has
    # its own ports, so its simulator and agent use PX4 SITL's defaults (PortPlan offset 0).
    plan = find_free_plan(0, n_zenoh=1, start=2000 + (os.getpid() % 40) * 300, step=300)
    f = MultihostFlight(run_dir, cut, router_port=plan.zenoh(0))
    run_dir.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    params = [a for k, v in scenario.autopilot_params.items() for a in ("--param", f"{k}={v}")]
    with VirtualNetwork.create([f"v{v}" for v in ids]) as net:
        f.prefix, f.gateway = net.prefix, net.gateway
        f.addresses = {v: net.hosts[f"v{v}"].address for v in ids}
        endpoint = f"tcp/{net.gateway}:{f.router_port}"
        router_file, agent_file = run_dir / "router.json5", run_dir / "agent.json5"
        router_file.write_text(f'{{ mode: "router", listen: {{ endpoints: ["{endpoint}"] }} }}\n')
        agent_file.write_text(f'{{ mode: "client", connect: {{ endpoints: ["{endpoint}"] }} }}\n')
        router = ZenohSettings.from_file(router_file, base=ZenohSettings(mode="router"))
        session = FleetSession(scenario.mission.fleet, router)
        sup = Supervisor(run_dir / "processes", env={"OPENBLAS_NUM_THREADS": "1"})
        view: FleetView | None = None
        cutter: _Cutter | None = None
        try:
            f.router_listeners = [
                s.local
                for s in inet_sockets(os.getpid())
                if s.state == TCP_LISTEN and s.local[1] == f.router_port
            ]
            for vid in ids:
                host = f"v{vid}"
                sim = [py, "-m", "sim_vehicles.cli", "--instance", str(vid - 1)]
                sim += ["--scenario", str(SCENARIO), *params]
                sup.start(f"vehicle {vid} simulator", net.exec_argv(host, sim), ready=SIM_READY)
                agent = [py, "-m", "tcpf_gcs.agent.cli", "--scenario", str(SCENARIO)]
                agent += ["--vehicle", str(vid), "--zenoh-config", str(agent_file)]
                agent += ["--log-dir", str(run_dir / "vehicles")]
                sup.start(f"vehicle {vid} agent", net.exec_argv(host, agent), ready=AGENT_READY)
            for p in sup.processes.values():
                assert p.wait_ready(1, 60.0), f"{p.name} not ready:\n{p.tail()}"
            view = FleetView(session, time.monotonic, run_dir / "gcs" / "events.csv")

            def healthy() -> bool:
                snap, now = view.snapshot(), view.now_s()
                return all(
                    v in snap
                    and now - snap[v].received_s < 2.0
                    and snap[v].telemetry.link_state == LinkState.OK
                    and not math.isnan(snap[v].telemetry.position_enu_m[0])
                    for v in ids
                )

            wait_until(healthy, 60.0, "every vehicle healthy over the bridge")
            for vid in ids:
                pid = sup.processes[f"vehicle {vid} agent"].pid
                f.agent_connections[vid] = [
                    (s.local, s.remote)
                    for s in inet_sockets(pid)
                    if s.table == "tcp" and s.state == TCP_ESTABLISHED
                ]
            if cut:
                cutter = _Cutter(net, view, f.marks_ns)
            out = run_mission(
                session, scenario, view, start_lead_s=1.5, land=False, hold_after_s=0.0
            )
            f.t0_ns = out.t0_utc_ns
        finally:
            if cutter is not None:
                cutter.close()
            for name in sup.running():
                with contextlib.suppress(OSError, ValueError, IndexError):
                    f.cpu_s[name] = process_cpu_s(sup.processes[name].pid)
            sup.stop_all(10.0, order=lambda n: 0 if "agent" in n else 1)
            if view is not None:
                view.close()
            session.close()
            f.returncodes = {n: p.popen.returncode for n, p in sup.processes.items()}
    f.leftovers = net.leftovers()
    f.write()
    if cutter is not None and cutter.error is not None:
        raise cutter.error
    return f


# ------------------------------------------------------------------------------ the flight


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> MultihostFlight:
    try:
        return fly_multihost(tmp_path_factory.mktemp("multihost") / "run", cut=True)
    except NamespacesUnavailable as exc:
        pytest.skip(f"network namespaces are not available here: {exc}")


def test_gamma_crosses_the_ip_network(flight: MultihostFlight) -> None:
    f = flight
    # The router listens on the bridge address, nowhere else.
    assert f.router_listeners == [(f.gateway, f.router_port)], f.router_listeners
    for vid, conns in f.agent_connections.items():
        # Each agent's one Zenoh connection goes from its host's address to the router.
        assert conns == [((f.addresses[vid], conns[0][0][1]), (f.gateway, f.router_port))], conns
        assert f.addresses[vid] != f.gateway and not f.addresses[vid].startswith("127.")
    for vid in f.agent_connections:
        links = f.summary(vid)["links"]
        assert links and all(c["used"] > 0 for c in links.values()), (vid, links)


def test_every_vehicle_arrives_together(flight: MultihostFlight) -> None:
    arrivals = {v: flight.summary(v)["arrival_mission_s"] for v in range(1, 6)}
    assert all(t is not None for t in arrivals.values()), arrivals
    assert max(arrivals.values()) - min(arrivals.values()) <= SPREAD_BOUND_S, arrivals


def test_the_partitioned_vehicle_flies_alone_and_its_peers_drop_it(
    flight: MultihostFlight,
) -> None:
    f = flight
    cut, restore = f.at("cut"), f.at("restore")
    assert restore - cut >= CUT_FOR_S - 0.1, (cut, restore)  # the cut really lasted
    # Once its last samples are stale and until the link is back: no neighbour is used by
    # vehicle 2, and 2 is used by nobody...
    alone = f.rows_between(PARTITIONED, cut + STALE_TIMEOUT_S + 0.1, restore)
    assert len(alone) > 100
    assert all(neighbours(r) == set() for r in alone)
    assert {r["phase"] for r in alone} == {"RUNNING"}  # ...and it flies on
    gammas = [float(r["gamma"]) for r in alone]
    assert gammas == sorted(gammas) and gammas[-1] - gammas[0] > 1.0
    for peer in PEERS_OF_PARTITIONED:
        rows = f.rows_between(peer, cut + STALE_TIMEOUT_S + 0.1, restore)
        assert rows and not any(PARTITIONED in neighbours(r) for r in rows), peer
    # Counted as stale on both sides.
    assert f.summary(PARTITIONED)["links"]["1"]["stale"] > 0
    for peer in PEERS_OF_PARTITIONED:
        assert f.summary(peer)["links"][str(PARTITIONED)]["stale"] > 0, peer


def test_it_reconnects_and_reconverges(flight: MultihostFlight) -> None:
    f = flight
    restore = f.at("restore")
    after = f.rows_between(PARTITIONED, restore, math.inf)
    assert any(1 in neighbours(r) for r in after)  # it hears vehicle 1 again
    for peer in PEERS_OF_PARTITIONED:
        rows = f.rows_between(peer, restore, math.inf)
        assert any(PARTITIONED in neighbours(r) for r in rows), peer
    # Re-converged: in the last second before arrival, vehicle 2's γ − t agrees with
    # vehicle 1's (rows of the same mission time to 10 ms; γ − t removes the offset between
    # the two agents' ticks) to within the spread bound.
    arrival = f.summary(1)["arrival_mission_s"]

    def lag(r: dict[str, str]) -> float:
        return float(r["gamma"]) - float(r["t_mission_s"])

    lag1 = {round(float(r["t_mission_s"]), 2): lag(r) for r in f.rows(1)}
    late = [
        abs(lag(r) - lag1[k])
        for r in f.rows_between(PARTITIONED, arrival - 1.0, arrival)
        if (k := round(float(r["t_mission_s"]), 2)) in lag1
    ]
    assert late and max(late) <= SPREAD_BOUND_S, max(late, default=None)


def test_everything_is_stopped_and_removed(flight: MultihostFlight) -> None:
    f = flight
    assert len(f.returncodes) == 10 and all(rc is not None for rc in f.returncodes.values())
    assert f.returncodes == dict.fromkeys(f.returncodes, 0), f.returncodes
    assert f.leftovers == []
