"""The SITL fleet launcher: simulated vehicles, their agents and the Zenoh rendezvous.

:class:`FleetLauncher` brings a scenario's fleet up on one host:

1. ports come from one :class:`~tcpf_core.ports.PortPlan` and are checked free first (a taken
   port is a clear error naming it);
2. a ``tcpf-fleet router`` child hosts the fleet's embedded Zenoh router (loopback only,
   multicast off) — the rendezvous every agent, every ``tcpf-gcs`` and the launcher itself
   join as clients; with ``zenoh_credentials_file`` it admits only sessions with a
   user/password of that file (the agents and the launcher use ``zenoh_user``/
   ``zenoh_password_file``). A process of its own, so that routing never waits for Python
   (the launcher's health callbacks, a GCS in the same process): Zenoh hands samples to Python
   callbacks through bounded queues, and a router that shared a process with a starved
   Python thread stalled for seconds;
3. one ``tcpf-sim-vehicle`` process per vehicle (or one co-hosting all, ``cohost``), unless
   ``external`` MAVLink URLs point the agents at vehicles already running (PX4 SITL, real);
4. one ``tcpf-agent`` process per vehicle (or one co-hosting all);
5. it waits, with a bound, until every vehicle reports healthy over Zenoh (agent alive, MAVLink
   link OK, position known), supervises the children (a crash is reported by name and
   optionally restarted) and tears everything down, in order, leaving no process and no port.

With ``rt_priority`` the agents, the simulators and the router run under ``SCHED_FIFO``
(:mod:`tcpf_core.realtime`; the launcher itself does not).

The run directory receives the scenario copy, ``run.json``, every child's log
(``processes/*.log``) and the agents' flight logs (``vehicles/<id>/``).
"""

from __future__ import annotations

import json
import math
import os
import shlex
import shutil
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tcpf_core.clock import Clock, SystemClock
from tcpf_core.ports import PortPlan, check_free
from tcpf_core.realtime import RealtimeError, check_priority
from tcpf_core.scenario import Scenario, load_scenario
from tcpf_gcs.fleet.supervisor import ChildExit, ManagedProcess, Supervisor

__all__ = ["FleetError", "FleetLauncher", "FleetOptions", "VehicleHealth"]

ROUTER = "zenoh router"
ROUTER_READY = r"tcpf-fleet: Zenoh router listening on"
SIM_READY = r"tcpf-sim-vehicle ready sysid="
AGENT_READY = r"tcpf-agent: vehicle \d+ ready"


class FleetError(RuntimeError):
    """The fleet could not be brought up (the message says which part and why)."""


@dataclass(frozen=True)
class FleetOptions:
    """How :class:`FleetLauncher` brings the fleet up."""

    port_offset: int = 0
    """PortPlan offset (0: PX4 SITL's own ports)."""
    cohost: bool = False
    """One simulator process and one agent process for the whole fleet (for scale)."""
    cohost_sims: bool = False
    """One simulator process for the whole fleet, one agent process per vehicle."""
    processes: int | None = None
    """Simulators and agents each in this many processes (consecutive vehicles co-hosted);
    None: one per vehicle (``cohost`` and ``cohost_sims`` win)."""
    external: tuple[str, ...] = ()
    """MAVLink URLs of already-running vehicles, one per vehicle in scenario order: no
    simulators are started and the agents attach to these."""
    signing_key_file: Path | None = None
    """MAVLink 2 signing key shared by the vehicles and their agents."""
    zenoh_credentials_file: Path | None = None
    """Zenoh user/password authentication: the router accepts only the ``user:password`` lines
    of this file (Zenoh's ``usrpwd/dictionary_file``); needs ``zenoh_user``."""
    zenoh_user: str | None = None
    """Zenoh user of the agents (with ``zenoh_password_file``)."""
    zenoh_password_file: Path | None = None
    """File holding the agents' Zenoh password."""
    restart: bool = False
    """Restart a child that exits while the fleet is up."""
    ready_timeout_s: float = 30.0
    """Bound on each child printing its ready line, s."""
    healthy_timeout_s: float = 30.0
    """Bound on every vehicle reporting healthy over Zenoh, s."""
    python: str = sys.executable
    """Interpreter for the children."""
    rt_priority: int | None = None
    """``SCHED_FIFO`` priority (1–99) of the agents' loops and Zenoh threads and of the router
    process; the simulators run at :attr:`sim_rt_priority`, below it, so that an agent
    preempts a simulator catching up. None: the default time-sharing policy. Needs root,
    ``CAP_SYS_NICE`` or an ``RLIMIT_RTPRIO`` (docs/deployment.md § Real-time scheduling)."""

    clock: str = "wall"
    """``wall``: real time; ``sim``: the fleet clock (hosted by the router child) paces
    simulators and agents tick by tick (:mod:`tcpf_core.transport.fleetclock`)."""
    speed: float | None = None
    """On ``clock = "sim"``: fleet seconds per wall second at most (None: as fast as the
    participants' acknowledgements allow)."""
    ack_timeout_s: float = 10.0
    """On ``clock = "sim"``: bound on a participant's acknowledgement of one phase, s."""

    @property
    def sim_rt_priority(self) -> int | None:
        """The simulators' ``SCHED_FIFO`` priority: ``rt_priority − 10``, at least 1."""
        return None if self.rt_priority is None else max(1, self.rt_priority - 10)


@dataclass
class VehicleHealth:
    """What the launcher's Zenoh session knows of one vehicle."""

    alive: bool = False
    telemetry_s: float = -math.inf
    """Receive time of the last Telemetry (launcher clock)."""
    link_ok: bool = False
    position_known: bool = False
    phase: int = 0

    def healthy(self, now_s: float, max_age_s: float = 2.0) -> bool:
        """Alive, fresh telemetry, MAVLink link OK and position known."""
        return (
            self.alive
            and now_s - self.telemetry_s <= max_age_s
            and self.link_ok
            and self.position_known
        )


@dataclass
class FleetLauncher:
    """Bring a scenario's fleet up, watch it and take it down (see the module docstring)."""

    scenario_path: Path
    run_dir: Path
    options: FleetOptions = field(default_factory=FleetOptions)
    clock: Clock = field(default_factory=SystemClock)

    def __post_init__(self) -> None:
        self.scenario_path = Path(self.scenario_path)
        self.run_dir = Path(self.run_dir)
        self.scenario: Scenario = load_scenario(self.scenario_path)
        if not self.scenario.has_trajectories:
            raise FleetError(f"{self.scenario_path}: every vehicle needs a trajectory to fly")
        if self.options.external and len(self.options.external) != self.scenario.n:
            raise FleetError(
                f"--external needs {self.scenario.n} MAVLink URLs (one per vehicle), got "
                f"{len(self.options.external)}"
            )
        o = self.options
        if o.clock not in ("wall", "sim"):
            raise FleetError(f"clock must be 'wall' or 'sim', got {o.clock!r}")
        if o.clock == "sim" and o.external:
            raise FleetError(
                "--clock sim paces tcpf's own simulators; vehicles attached with --external "
                "run on their own clocks"
            )
        if o.clock == "sim" and o.zenoh_credentials_file is not None:
            raise FleetError("--clock sim runs on a loopback router without credentials")
        if (o.zenoh_user is None) != (o.zenoh_password_file is None):
            raise FleetError("zenoh_user and zenoh_password_file go together")
        if o.zenoh_credentials_file is not None and o.zenoh_user is None:
            raise FleetError("a router that requires credentials needs the agents' zenoh_user")
        if o.rt_priority is not None:
            try:
                check_priority(o.rt_priority)
            except (ValueError, RealtimeError) as exc:
                raise FleetError(f"rt_priority: {exc}") from None
        self.plan = PortPlan(offset=self.options.port_offset)
        self.supervisor = Supervisor(self.run_dir / "processes", env={"OPENBLAS_NUM_THREADS": "1"})
        self.session = None
        self.health: dict[int, VehicleHealth] = {
            v: VehicleHealth() for v in self.scenario.vehicle_ids
        }
        self._lock = threading.Lock()
        self.exits: list[ChildExit] = []
        self.on_exit: list[Callable[[ChildExit], None]] = []

    # ------------------------------------------------------------------ bring-up

    @property
    def fleet(self) -> str:
        return self.scenario.mission.fleet

    def _check_ports(self) -> None:
        instances = [v - 1 for v in self.scenario.vehicle_ids]
        udp = []
        if not self.options.external:  # simulators bind their ports, agents the API ports
            udp = self.plan.udp_ports(instances)
            udp += [
                (self.plan.vehicle(i).offboard_remote, f"vehicle {i + 1} agent MAVLink")
                for i in instances
            ]
        check_free(udp, [(self.plan.zenoh(0), "fleet Zenoh router")])

    def _start_router(self) -> None:
        """The router child, then the launcher's own client session (health, GCS commands)."""
        from tcpf_core.transport.wire import Telemetry
        from tcpf_core.transport.zenoh_transport import FleetSession, ZenohSettings

        o = self.options
        port = self.plan.zenoh(0)
        argv = [o.python, "-m", "tcpf_gcs.fleet.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"]
        if o.zenoh_credentials_file is not None:
            argv += ["--zenoh-credentials-file", str(o.zenoh_credentials_file)]
        if o.rt_priority is not None:
            argv += ["--rt-priority", str(o.rt_priority)]
        if o.clock == "sim":  # the router is also the fleet clock's authority
            argv += [
                "--clock-fleet",
                self.fleet,
                "--clock-step-ms",
                repr(1000.0 / self.scenario.agent.coord_rate_hz),
                "--clock-speed",
                "max" if o.speed is None else repr(o.speed),
                "--clock-ack-timeout-s",
                repr(o.ack_timeout_s),
            ]
            for who in self._clock_participants():
                argv += ["--clock-expect", who]
        router = self.supervisor.start(ROUTER, argv, ready=ROUTER_READY)
        self._wait_ready([(router, 1)], "fleet Zenoh router")
        settings = ZenohSettings.loopback_client(port, connect_timeout_s=o.ready_timeout_s)
        if o.zenoh_user is not None:
            assert o.zenoh_password_file is not None
            settings = settings.with_password_file(o.zenoh_user, o.zenoh_password_file)
        # Telemetry (health) and events: what a ground station of the launcher's session
        # (make demo, the tests) reads; not the agents' 100 Hz γ.
        self.session = FleetSession(
            self.fleet,
            settings,
            clock=self.clock.monotonic,
            receive=("*/telemetry", "*/event", "*/latch", "mission/event"),
        )
        self.session.on(Telemetry, self._on_telemetry)
        self.session.on_join(lambda v: self._set_alive(v, True))
        self.session.on_leave(lambda v: self._set_alive(v, False))

    def _set_alive(self, vid: int, alive: bool) -> None:
        with self._lock:
            if vid in self.health:
                self.health[vid].alive = alive

    def _on_telemetry(self, rx: object) -> None:
        vid = rx.header.sender_id  # type: ignore[attr-defined]
        body = rx.body  # type: ignore[attr-defined]
        with self._lock:
            h = self.health.get(vid)
            if h is None:
                return
            h.telemetry_s = rx.received_s  # type: ignore[attr-defined]
            h.link_ok = int(body.link_state) == 1
            h.position_known = not math.isnan(body.position_enu_m[0])
            h.phase = int(body.phase)

    def _groups(self, role: str) -> list[list[int]]:
        """The vehicle ids of each ``tcpf-sim-vehicle`` (``role = "vehicle"``) or
        ``tcpf-agent`` (``"agent"``) process, in scenario order (consecutive chunks)."""
        ids = list(self.scenario.vehicle_ids)
        o = self.options
        if o.cohost or (role == "vehicle" and o.cohost_sims):
            k = 1
        elif o.processes is not None:
            k = min(o.processes, len(ids))
        else:
            k = len(ids)
        size, extra = divmod(len(ids), k)
        out, at = [], 0
        for g in range(k):
            n = size + (1 if g < extra else 0)
            out.append(ids[at : at + n])
            at += n
        if role == "vehicle":
            for g in out:
                if g != list(range(g[0], g[0] + len(g))):
                    raise FleetError("co-hosted simulators need consecutive vehicle ids")
        return out

    @staticmethod
    def _process_name(role: str, group: list[int], n_all: int) -> str:
        what = "simulator" if role == "vehicle" else "agent"
        if len(group) == 1:
            return f"vehicle {group[0]} {what}"
        if len(group) == n_all:
            return f"{what}s"
        return f"{what}s {group[0]}-{group[-1]}"

    def _clock_participants(self) -> list[str]:
        """``role/name`` of every participant of the fleet clock the launcher starts."""
        from tcpf_core.transport.fleetclock.protocol import participant_name

        return [
            f"{role}/{participant_name(role, g)}"
            for role in ("vehicle", "agent")
            for g in self._groups(role)
        ]

    def _common(self, rt_priority: int | None) -> list[str]:
        args = ["--scenario", str(self.scenario_path), "--port-offset", str(self.plan.offset)]
        if self.options.clock == "sim":
            args += ["--clock", "sim"]
        if self.options.signing_key_file is not None:
            args += ["--signing-key-file", str(self.options.signing_key_file)]
        if rt_priority is not None:
            args += ["--rt-priority", str(rt_priority)]
        return args

    def _start_sims(self) -> list[tuple[ManagedProcess, int]]:
        py = self.options.python
        params = [
            a for k, v in self.scenario.autopilot_params.items() for a in ("--param", f"{k}={v}")
        ]
        started = []
        n = self.scenario.n
        for group in self._groups("vehicle"):
            argv = [py, "-m", "sim_vehicles.cli", "--instance", str(group[0] - 1)]
            if len(group) > 1:
                argv += ["--count", str(len(group))]
            argv += [*self._common(self.options.sim_rt_priority), *params]
            name = self._process_name("vehicle", group, n)
            started.append((self.supervisor.start(name, argv, ready=SIM_READY), len(group)))
        return started

    def _start_agents(self) -> list[tuple[ManagedProcess, int]]:
        py = self.options.python
        logs = ["--log-dir", str(self.run_dir / "vehicles")]
        if self.options.zenoh_user is not None:
            logs += ["--zenoh-user", self.options.zenoh_user]
            logs += ["--zenoh-password-file", str(self.options.zenoh_password_file)]
        ext = dict(zip(self.scenario.vehicle_ids, self.options.external, strict=False))
        started = []
        n = self.scenario.n
        for group in self._groups("agent"):
            argv = [py, "-m", "tcpf_gcs.agent.cli", *self._common(self.options.rt_priority), *logs]
            for vid in group:
                argv += ["--vehicle", str(vid)] + (["--mavlink", ext[vid]] if ext else [])
            name = self._process_name("agent", group, n)
            started.append((self.supervisor.start(name, argv, ready=AGENT_READY), len(group)))
        return started

    def _wait_ready(self, started: list[tuple[ManagedProcess, int]], what: str) -> None:
        deadline = time.monotonic() + self.options.ready_timeout_s
        for proc, count in started:
            left = max(0.1, deadline - time.monotonic())
            if not proc.wait_ready(count, left):
                rc = proc.popen.poll()
                if rc is None:
                    state = f"is not ready after {self.options.ready_timeout_s:.0f} s"
                else:
                    state = f"exited with status {rc} before it was ready"
                raise FleetError(
                    f"{proc.name} {state} ({what}); its log {proc.log_path} ends with:\n"
                    f"{proc.tail()}"
                )

    def up(self) -> None:
        """Start everything and wait until every vehicle is healthy (FleetError otherwise)."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        # Agents append to their vehicle's log when restarted; a new run starts empty.
        shutil.rmtree(self.run_dir / "vehicles", ignore_errors=True)
        (self.run_dir / "scenario.toml").write_text(self.scenario.text, encoding="utf-8")
        self._check_ports()
        t_start = time.monotonic()
        try:
            self._start_router()
            # Start simulators and agents together: an agent waits for its vehicle's heartbeat.
            sims = [] if self.options.external else self._start_sims()
            agents = self._start_agents()
            self._wait_ready(sims, "simulated vehicles")
            self._wait_ready(agents, "coordination agents")
            self.wait_healthy(self.options.healthy_timeout_s)
        except BaseException:
            self.down()
            raise
        self.bring_up_s = time.monotonic() - t_start
        self._write_state()

    def wait_healthy(self, timeout_s: float) -> None:
        """Wait until every vehicle is healthy; FleetError naming the ones that are not."""
        deadline = time.monotonic() + timeout_s
        while True:
            now = self.clock.monotonic()
            with self._lock:
                bad = [v for v, h in self.health.items() if not h.healthy(now)]
            if not bad:
                return
            exited = self.poll()
            if exited:
                raise FleetError("; ".join(e.describe() for e in exited))
            if time.monotonic() > deadline:
                with self._lock:
                    detail = ", ".join(
                        f"vehicle {v} ({self._why(self.health[v], now)})" for v in bad
                    )
                raise FleetError(f"not healthy after {timeout_s:.0f} s: {detail}")
            time.sleep(0.05)

    @staticmethod
    def _why(h: VehicleHealth, now: float) -> str:
        if not h.alive:
            return "agent not alive on Zenoh"
        if now - h.telemetry_s > 2.0:
            return "no telemetry"
        if not h.link_ok:
            return "MAVLink link to the vehicle not up"
        return "position unknown (no EKF origin yet)"

    def _write_state(self) -> None:
        state = {
            "kind": "sitl",
            "fleet": self.fleet,
            "scenario": str(self.scenario_path),
            "vehicles": list(self.scenario.vehicle_ids),
            "port_offset": self.plan.offset,
            "zenoh_router": self.plan.zenoh_endpoint(),
            "launcher_pid": os.getpid(),
            "clock": self.options.clock,
            "speed": self.options.speed if self.options.clock == "sim" else None,
            "processes": {n: p.pid for n, p in self.supervisor.processes.items()},
            "commands": {n: shlex.join(p.argv) for n, p in self.supervisor.processes.items()},
            "bring_up_s": self.bring_up_s,
        }
        path = self.run_dir / "run.json"
        existing = json.loads(path.read_text()) if path.exists() else {}
        existing.update(state)
        path.write_text(json.dumps(existing, indent=2), encoding="utf-8")

    def record(self, **entries: object) -> None:
        """Merge ``entries`` into ``run.json`` (mission start, arrivals, ...)."""
        path = self.run_dir / "run.json"
        state = json.loads(path.read_text()) if path.exists() else {}
        state.update(entries)
        path.write_text(json.dumps(state, indent=2, default=str), encoding="utf-8")

    # ------------------------------------------------------------------ supervision

    def poll(self) -> list[ChildExit]:
        """Children that exited since the last call (restarted if ``options.restart``)."""
        exited = self.supervisor.poll()
        for e in exited:
            self.exits.append(e)
            for cb in self.on_exit:
                cb(e)
            stops_fleet = e.name == ROUTER and self.options.clock == "sim"
            if self.options.restart and self.session is not None and not stops_fleet:
                self.supervisor.restart(e.name)  # a stopped fleet clock stops the fleet
        return exited

    def down(self, timeout_s: float = 8.0) -> None:
        """Stop the agents first (they write their logs), then simulators, the launcher's
        session and last the router (on ``--clock sim`` also the fleet clock)."""
        self.supervisor.stop_all(
            timeout_s, order=lambda n: 0 if "agent" in n else 1, keep=(ROUTER,)
        )
        if self.session is not None:
            self.session.close()
            self.session = None
        if ROUTER in self.supervisor.processes:
            self.supervisor.stop(ROUTER, timeout_s)
