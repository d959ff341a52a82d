"""The lockstep harness: the whole fleet in one process, one simulated clock, no sockets.

It composes the same pieces as the SITL harness — ``sim_vehicles`` dynamics and autopilot,
the coordination :class:`~tcpf_gcs.agent.agent.Agent` with its path-following controller,
the coordination law and the link schedule applied on receive — and steps them
deterministically, faster than real time:

* physics at ``physics_hz`` (400 Hz) for every vehicle;
* every agent ticks at ``coord_rate_hz`` (100 Hz), in vehicle order; the messages published
  during a round of ticks (γ, pace profiles, events) are delivered after the round
  (:class:`InProcessBus`), so every agent sees its neighbours' samples of the previous tick, in
  every round;
* agents talk to their vehicles through :class:`~tcpf_gcs.lockstep.direct_link.DirectLink` and to
  the "GCS" (this harness) through the same commands the real GCS sends (PREPARE, START).

Vehicles start hovering at their mission start points (the SITL harness flies there after a
real takeoff); the harness then sends PREPARE, waits for every agent to be READY, announces
mission time 0 shortly ahead, and runs until every vehicle has arrived plus a margin. The run
directory has the layout of a SITL run (``docs/user-guide.md``). An agent can be killed and a
fresh one started in its place mid-flight (:meth:`LockstepHarness.kill_agent`,
:meth:`LockstepHarness.start_agent`), as a restarted agent process.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import time
from collections import defaultdict
from collections.abc import Callable, Iterable
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from sim_vehicles.px4 import FlightMode
from sim_vehicles.vehicle import SimVehicle
from tcpf_core.clock import SimClock
from tcpf_core.frames import FrameMap
from tcpf_core.scenario import Scenario
from tcpf_core.transport.fleetclock.protocol import STRIDE_OF_ROLE
from tcpf_core.transport.wire import Command, Event, Reply, ReplyStatus
from tcpf_gcs.agent.agent import Agent
from tcpf_gcs.agent.flightlog import FlightLog
from tcpf_gcs.gcs.fleet_view import FleetView
from tcpf_gcs.gcs.mission import run_mission
from tcpf_gcs.lockstep.direct_link import DirectLink

__all__ = [
    "InProcessBus",
    "LockstepClock",
    "LockstepHarness",
    "LockstepResult",
    "RoundTiming",
    "run_lockstep",
]


class _Header(NamedTuple):
    """The part of a Zenoh message header that agents read (a tuple: cheap to make, ~2 per
    agent tick)."""

    sender_id: int
    mission_time_s: float


class _Received(NamedTuple):
    """A delivered message, as :class:`~tcpf_core.transport.zenoh_transport.FleetSession` hands it
    over."""

    header: _Header
    body: Any
    received_s: float


_new_tuple = tuple.__new__


class InProcessBus:
    """The lockstep stand-in for a Zenoh session: typed messages between in-process agents.

    Messages published during a round are queued and delivered by :meth:`flush` (called by the
    harness after every round of agent ticks), stamped with the harness clock. Commands call
    the serving agent's handler directly and return its Future.
    """

    def __init__(self, clock: SimClock) -> None:
        self._clock = clock
        self._handlers: dict[type, list[Callable[[Any], None]]] = defaultdict(list)
        self._servers: dict[int, Callable[[Any], Any]] = {}
        self._queue: list[tuple[type, _Received]] = []
        self.alive: set[int] = set()
        self.events: list[tuple[float, int, float, int, str]] = []
        """(time, sender, mission time, level, text) of every Event published."""

    def publish(self, sender_id: int, body: Any, *, mission_time_s: float = math.nan) -> None:
        kind = type(body)
        if kind is Event:
            self.events.append(
                (self._clock.t_s, sender_id, mission_time_s, int(body.level), body.text)
            )
        # _Received(_Header(...), ...) without the named tuples' Python-level __new__ (the
        # same tuples; ~1 µs of every agent tick).
        header = _new_tuple(_Header, (sender_id, mission_time_s))
        self._queue.append((kind, _new_tuple(_Received, (header, body, self._clock.t_s))))

    def flush(self) -> None:
        """Deliver the messages of the round."""
        queue, self._queue = self._queue, []
        handlers = self._handlers
        for kind, rx in queue:
            for h in handlers.get(kind, ()):
                h(rx)

    def on(self, kind: type, handler: Callable[[Any], None]) -> None:
        self._handlers[kind].append(handler)

    def forget(self, owner: object, sender_id: int) -> None:
        """Deliver nothing more to ``owner``'s handlers (bound methods of a stopped agent),
        serve no more commands for ``sender_id`` and withdraw its liveliness."""
        for kind, hs in self._handlers.items():
            self._handlers[kind] = [h for h in hs if getattr(h, "__self__", None) is not owner]
        self._servers.pop(sender_id, None)
        self.alive.discard(sender_id)

    def serve_commands(self, vehicle_id: int, handler: Callable[[Any], Any]) -> None:
        self._servers[vehicle_id] = handler

    def declare_alive(self, sender_id: int) -> None:
        self.alive.add(sender_id)

    ground_station_id = 256
    """The sender id of the harness's commands (the lowest ground-station id)."""

    def command(self, vehicle_id: int, cmd: Command, *, sender: int | None = None) -> Future[Reply]:
        """Send ``cmd`` to one agent (as ground station ``sender``, default
        :attr:`ground_station_id`); its reply arrives in a later tick."""
        gs = self.ground_station_id if sender is None else sender
        rx = _Received(_Header(gs, math.nan), cmd, self._clock.monotonic())
        result = self._servers[vehicle_id](rx)
        if isinstance(result, Future):
            return result
        fut: Future[Reply] = Future()
        fut.set_result(result)
        return fut

    def command_async(
        self, targets: Iterable[int], cmd: Command, *, timeout_s: float = 2.0, **_: object
    ) -> Future[dict[int, Reply]]:
        """:meth:`command` to every vehicle of ``targets``: a Future of all the replies (what
        the mission sequencer sends through a FleetSession; a vehicle with no agent is
        UNKNOWN_VEHICLE)."""
        ids = sorted(set(targets))
        out: Future[dict[int, Reply]] = Future()
        replies: dict[int, Reply] = {}
        futures: dict[int, Future[Reply]] = {}
        for v in ids:
            if v in self._servers:
                futures[v] = self.command(v, cmd)
            else:
                replies[v] = Reply(
                    ReplyStatus.UNKNOWN_VEHICLE, cmd.code, f"vehicle {v}: no agent of that vehicle"
                )

        def one_done(v: int, f: Future[Reply]) -> None:
            replies[v] = f.result()
            if len(replies) == len(ids) and not out.done():
                out.set_result({k: replies[k] for k in ids})

        for v, f in futures.items():
            f.add_done_callback(lambda f, v=v: one_done(v, f))
        if not futures:
            out.set_result({k: replies[k] for k in ids})
        return out


@dataclass
class RoundTiming:
    """Wall time spent in the parts of :meth:`LockstepHarness.step_round`, summed over rounds.

    Four clock reads per round (~0.3 µs); the benchmarks read the agents' share from it.
    """

    rounds: int = 0
    agent_ticks: int = 0
    physics_s: float = 0.0
    """Stepping every vehicle (dynamics and autopilot), s."""
    agents_s: float = 0.0
    """Every agent's :meth:`~tcpf_gcs.agent.agent.Agent.tick` (what the tick calls in the
    vehicle through its direct link included: telemetry read, setpoint validation), s."""
    bus_s: float = 0.0
    """Delivering the round's messages (:meth:`InProcessBus.flush`), s."""
    per_round: list[tuple[float, float, float]] | None = None
    """(physics, agents, delivery) of every round, s, when kept (``keep_rounds``): the runs
    are deterministic, so round k of two runs is the same work and the per-round minimum over
    repeats is what the work costs with the interference of a shared machine filtered out."""

    @property
    def tick_mean_us(self) -> float:
        """Mean wall time of one agent tick, µs."""
        return 1e6 * self.agents_s / self.agent_ticks if self.agent_ticks else math.nan


@dataclass
class LockstepResult:
    """The outcome of a lockstep run."""

    run_dir: Path | None
    arrival_mission_s: dict[int, float | None]
    """When each vehicle's γ reached t_f (mission time, interpolated within a tick)."""
    final_gamma: dict[int, float]
    wall_s: float
    """Wall-clock duration of the run, s."""
    sim_s: float
    """Simulated time, s."""
    events: list[tuple[float, int, float, int, str]] = field(default_factory=list)
    timing: RoundTiming | None = None
    """Where the wall time of the rounds went (physics, agent ticks, delivery)."""

    @property
    def arrival_spread_s(self) -> float:
        """max − min of the arrival instants (NaN unless every vehicle arrived)."""
        times = list(self.arrival_mission_s.values())
        if not times or any(t is None for t in times):
            return math.nan
        return max(times) - min(times)  # type: ignore[type-var]


class LockstepHarness:
    """The composed fleet; :func:`run_lockstep` drives it through a mission."""

    def __init__(
        self,
        scenario: Scenario,
        run_dir: Path | None = None,
        physics_hz: float = 400.0,
        *,
        keep_rounds: bool = False,
        on_ground: bool = False,
    ) -> None:
        if not scenario.has_trajectories:
            raise ValueError(f"{scenario.source}: every vehicle needs a trajectory to fly")
        self.scenario = scenario
        self.clock = SimClock()
        self.bus = InProcessBus(self.clock)
        cfg = scenario.agent
        ratio = physics_hz / cfg.coord_rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"physics_hz {physics_hz} must be a multiple of coord_rate_hz")
        self.steps_per_tick = round(ratio)
        self.dt = 1.0 / physics_hz
        self.vehicles: dict[int, SimVehicle] = {}
        self.links: dict[int, DirectLink] = {}
        """Each agent's link to its vehicle (cut one with ``links[v].connected = False``)."""
        self.agents: dict[int, Agent] = {}
        """The running agents (a killed one is absent until a new one is started)."""
        self._run_dir = run_dir
        origin = scenario.mission.origin.geodetic
        for vid in scenario.vehicle_ids:
            v = SimVehicle.from_scenario(
                scenario,
                vid,
                physics_hz=physics_hz,
                param_overrides=dict(scenario.autopilot_params),
            )
            agent_probe_start = _start_enu(scenario, vid)
            ned = FrameMap(origin, v.ekf_origin).point_to_ned(agent_probe_start)
            if not on_ground:  # else: disarmed where it boots, as in SITL
                v.reset_hovering(
                    ned, yaw_rad=math.radians(cfg.yaw_deg), mode=FlightMode.AUTO_LOITER
                )
            self.vehicles[vid] = v
            self.start_agent(vid)
        self._k = 0
        self.timing = RoundTiming(per_round=[] if keep_rounds else None)

    def step_round(self) -> None:
        """Physics for one agent period, then one tick of every agent, then delivery."""
        t0 = time.perf_counter()
        vehicles = self.vehicles.values()
        for _ in range(self.steps_per_tick):
            for v in vehicles:
                v.step()
            self._k += 1
            self.clock.t_s = self._k * self.dt
        t1 = time.perf_counter()
        agents = self.agents
        for vid in self.scenario.vehicle_ids:
            agent = agents.get(vid)
            if agent is not None:  # None: killed (kill_agent)
                agent.tick()
        t2 = time.perf_counter()
        self.bus.flush()
        t3 = time.perf_counter()
        tm = self.timing
        tm.rounds += 1
        tm.agent_ticks += len(agents)
        tm.physics_s += t1 - t0
        tm.agents_s += t2 - t1
        tm.bus_s += t3 - t2
        if tm.per_round is not None:
            tm.per_round.append((t1 - t0, t2 - t1, t3 - t2))

    def kill_agent(self, vid: int) -> None:
        """Stop vehicle ``vid``'s agent as if its process were killed: it ticks no more and
        receives nothing, its log is closed; the vehicle flies on by itself (its offboard-loss
        failsafe holds it)."""
        agent = self.agents.pop(vid)
        self.bus.forget(agent, vid)
        agent.close()

    def start_agent(self, vid: int) -> Agent:
        """Start a fresh agent for vehicle ``vid`` with a new link to its vehicle (a restarted
        agent process: it knows the scenario and nothing else; its log is appended to the
        vehicle's). Started mid-flight, it rejoins the running mission by itself."""
        if vid in self.agents:
            raise ValueError(f"vehicle {vid}'s agent is running: kill it first")
        log = (
            FlightLog(self._run_dir / "vehicles" / str(vid), refresh_summary=False)
            if self._run_dir is not None
            else None
        )
        self.links[vid] = DirectLink(self.vehicles[vid])
        agent = Agent(self.scenario, vid, self.links[vid], self.bus, self.clock, log=log)
        self.agents[vid] = agent
        return agent

    def command_all(self, make: Callable[[], Command], timeout_s: float) -> dict[int, Reply]:
        """Send a command to every agent and step until all replied (bounded in sim time)."""
        futures = {vid: self.bus.command(vid, make()) for vid in self.agents}
        deadline = self.clock.t_s + timeout_s
        while not all(f.done() for f in futures.values()):
            if self.clock.t_s > deadline:
                missing = [vid for vid, f in futures.items() if not f.done()]
                raise TimeoutError(f"no reply from vehicles {missing} within {timeout_s} s")
            self.step_round()
        return {vid: f.result() for vid, f in futures.items()}

    def run_until(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Step until ``done()`` (bounded in sim time)."""
        deadline = self.clock.t_s + timeout_s
        while not done():
            if self.clock.t_s > deadline:
                raise TimeoutError(f"{what} did not happen within {timeout_s} s of sim time")
            self.step_round()

    def close(self) -> None:
        """Close every agent's log."""
        for a in self.agents.values():
            a.close()


class LockstepClock:
    """The harness's :class:`~tcpf_core.clock.WaitClock`: waiting is stepping the fleet, one
    round (an agent period) at a time, so the mission sequencer (:func:`~tcpf_gcs.gcs.
    mission.run_mission`) runs here as it does over Zenoh. ``after_round``, when set, is called
    after every round."""

    def __init__(self, harness: LockstepHarness) -> None:
        self.harness = harness
        self.after_round: Callable[[], None] | None = None

    def monotonic(self) -> float:
        return self.harness.clock.monotonic()

    def wall_ns(self) -> int:
        return self.harness.clock.wall_ns()

    def sleep_until(self, t_monotonic_s: float) -> None:
        self.wait_until(lambda: False, t_monotonic_s - self.monotonic())

    stride = STRIDE_OF_ROLE["gcs"]
    """Rounds between two looks of a waiting sequencer at the fleet: a ground station on the
    fleet clock follows every tenth tick, and so does the harness's, so that both harnesses
    make the same decisions at the same instants."""

    def wait_until(self, done: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
        end = self.monotonic() + timeout_s
        h = self.harness
        while not done():
            if self.monotonic() >= end:
                return False
            for _ in range(self.stride):
                h.step_round()
                if self.after_round is not None:
                    self.after_round()
        return True

    def sleep(self, duration_s: float) -> None:
        self.wait_until(lambda: False, duration_s)


def _start_enu(scenario: Scenario, vid: int) -> tuple[float, float, float]:
    p0 = scenario.trajectory(vid).control_points_enu_m[0]
    off = scenario.vehicle(vid).initial_offset_enu_m
    return (p0[0] + off[0], p0[1] + off[1], p0[2] + off[2])


def run_lockstep(
    scenario: Scenario,
    run_dir: Path | str | None = None,
    *,
    physics_hz: float = 400.0,
    start_lead_s: float = 0.5,
    margin_s: float = 2.0,
    max_mission_s: float | None = None,
    on_round: Callable[[LockstepHarness], None] | None = None,
    keep_rounds: bool = False,
) -> LockstepResult:
    """Fly ``scenario`` in the lockstep harness and (optionally) write a run directory.

    Parameters
    ----------
    run_dir
        Where to write the logs (``None``: no files).
    start_lead_s
        Mission time 0 is announced this far ahead of the moment all agents are READY.
    margin_s
        Keep flying this long after the last arrival.
    max_mission_s
        Stop at this mission time even if some vehicle has not arrived (default 1.5·t_f).
    on_round
        Called with the harness after every round once the mission is started: fault runs
        cut links (:attr:`LockstepHarness.links`) or change vehicles there.
    keep_rounds
        Keep the wall time of every round in :attr:`RoundTiming.per_round` (benchmarks).
    """
    t_wall = time.perf_counter()
    out = Path(run_dir) if run_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(out / "vehicles", ignore_errors=True)  # logs of an earlier run there
        (out / "scenario.toml").write_text(scenario.to_toml(), encoding="utf-8")
    h = LockstepHarness(scenario, out, physics_hz, keep_rounds=keep_rounds)
    t_f = scenario.mission.t_f_s
    limit = max_mission_s if max_mission_s is not None else 1.5 * t_f
    clock = LockstepClock(h)
    view = FleetView(h.bus, clock.monotonic)
    agents = h.agents.values()

    def started(step: str) -> None:  # the sequencer's progress: START was accepted
        if step == "fly" and on_round is not None:
            clock.after_round = lambda: on_round(h)

    try:
        # The one mission sequencer, as over Zenoh: the fleet hovers at its start points
        # already (no arm, no takeoff), PREPARE, settle, START, every arrival.
        mission = run_mission(
            h.bus,
            scenario,
            view,
            clock=clock,
            progress=started,
            start_lead_s=start_lead_s,
            land=False,
            hold_after_s=0.0,
            watch_until_s=limit,
        )
        t0 = mission.t0_utc_ns

        def finished() -> bool:
            mt = next(iter(agents)).mission_time()
            if mt >= limit:
                return True
            arr = [a.arrival_mission_s for a in agents]
            return all(t is not None for t in arr) and mt >= max(arr) + margin_s  # type: ignore[type-var]

        clock.wait_until(finished, limit + start_lead_s + margin_s + 1.0)
    finally:
        h.close()
    result = LockstepResult(
        run_dir=out,
        arrival_mission_s={v: a.arrival_mission_s for v, a in h.agents.items()},
        final_gamma={v: a.gamma for v, a in h.agents.items()},
        wall_s=time.perf_counter() - t_wall,
        sim_s=h.clock.t_s,
        events=h.bus.events,
        timing=h.timing,
    )
    if out is not None:
        (out / "run.json").write_text(
            json.dumps(
                {
                    "kind": "lockstep",
                    "scenario": scenario.source,
                    "fleet": scenario.mission.fleet,
                    "vehicles": list(scenario.vehicle_ids),
                    "t0_utc_ns": t0,
                    "physics_hz": physics_hz,
                    "wall_s": result.wall_s,
                    "sim_s": result.sim_s,
                    "arrival_mission_s": {str(k): v for k, v in result.arrival_mission_s.items()},
                },
                indent=2,
            ),
            encoding="utf-8",
        )
        events = out / "gcs" / "events.csv"  # the layout of a SITL run (FleetView's file)
        events.parent.mkdir(parents=True, exist_ok=True)
        with events.open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(["received_s", "sender", "mission_time_s", "level", "text"])
            w.writerows(h.bus.events)
    return result
