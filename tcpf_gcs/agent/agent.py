"""The coordination agent of one vehicle: what would run on its companion computer.

An :class:`Agent` composes

* a :class:`~tcpf_gcs.agent.link.VehicleLink` to its autopilot (MAVLink in SITL and on real
  vehicles, direct calls in the lockstep harness),
* the vehicle's trajectory and the path-following controller (:mod:`tcpf_gcs.agent.pathfollow`),
* the coordination law with the link schedule applied on receive
  (:mod:`tcpf_gcs.agent.coordinator`),
* a transport (a Zenoh :class:`~tcpf_core.transport.zenoh_transport.FleetSession`, or the lockstep
  harness's in-process bus) for γ, telemetry, the pace profile and GCS commands,

and advances them one :meth:`Agent.tick` at a time (``coord_rate_hz``) from an injected
:class:`~tcpf_core.clock.Clock`. Nothing in it blocks: GCS commands arrive from transport threads
into a queue and are answered through Futures completed by later ticks; vehicle commands are
tickets the link completes.

Phases (:class:`~tcpf_core.transport.wire.AgentPhase`): IDLE → (PREPARE) PREPARING, flying in
OFFBOARD to
the start point p_d(0) + the scenario's initial offset → READY, holding there → (START: mission
time 0 is a UTC instant) RUNNING → ARRIVED when γ ≥ t_f (the end point is held and γ still
shared). HOLD, LAND, RTL and ABORT hand the vehicle over to its autopilot (HANDED_OVER). If the
autopilot leaves OFFBOARD after the MAVLink link was down or the agent's own setpoint stream
stalled (its offboard-loss failsafe), the agent asks for OFFBOARD again once the link is back;
any other mode change is someone else's decision (a pilot, a GCS) and the agent hands over.

Every agent publishes the γ̇_d profile it flies (:class:`~tcpf_core.transport.wire.Pace`: the
scenario's,
changed by the PACE commands it accepted) once a second and at once when it accepts a PACE; an
agent restarted mid-flight takes up the newest profile its peers publish when it rejoins (a
running agent never adopts a peer's profile: the GCS's PACE commands decide).
"""

from __future__ import annotations

import collections
import math
import statistics
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from tcpf_core.agent_config import AgentConfig
from tcpf_core.clock import Clock
from tcpf_core.coordination import PaceProfile, alpha_bar_vec3
from tcpf_core.frames import FrameMap
from tcpf_core.scenario import Scenario
from tcpf_core.setpoints import AttitudeTarget, PositionTarget
from tcpf_core.trajectories import Trajectory
from tcpf_core.transport.wire import (
    MAX_PACE_KNOTS,
    AgentPhase,
    Command,
    CommandCode,
    Coord,
    Event,
    EventLevel,
    LandedState,
    Latch,
    LinkCounters,
    LinkState,
    Pace,
    Reply,
    ReplyStatus,
    Telemetry,
    is_ground_station_id,
)
from tcpf_gcs.agent.coordinator import Coordinator, LinkEmulator, LinkSettings
from tcpf_gcs.agent.flightlog import FlightLog, FlightRow, format_setpoint_columns
from tcpf_gcs.agent.link import (
    CommandResult,
    CommandTicket,
    VehicleCommand,
    VehicleLink,
    VehicleState,
)
from tcpf_gcs.agent.pathfollow import (
    position_setpoint,
    position_setpoint_from_trajectory,
    rates_setpoint,
    reference_from_trajectory,
)

__all__ = ["Agent", "AgentTransport", "Phase"]

Phase = AgentPhase

Vec3 = tuple[float, float, float]

_NO_SETPOINT = object()

_SAME_START_NS = 50_000_000
"""A START within 50 ms of the mission start in force is the same start (rejoin estimates)."""

_REJOIN_SAMPLES = 5
"""Neighbour samples (within the last second) a restarted agent needs to rejoin a mission."""

_PACE_EVERY_S = 1.0
"""Period of an agent's pace-profile publication (it also publishes at once on a PACE)."""

_PACE_NEWCOMER_S = 1.5 * _PACE_EVERY_S
"""A peer's pace profile after this long without one is a new or restarted peer's."""

_PACE_FRESH_S = 3.0
"""A peer's pace profile heard within this long is a live peer's."""

_PACE_WAIT_S = 2.5
"""How long a rejoining agent waits for a peer's pace profile (2.5 publication periods) before
it takes up the mission with its own."""

_PACE_BEHIND_S = 2.0
"""A peer's newer, different profile whose change is older than this is one this agent missed
(younger: the same PACE on its way to this agent too)."""

_SUMMARY_EVERY = 200
"""Ticks between refreshes of the summary kept for ``summary.json``."""

_SETPOINT_GAP_S = 0.5
"""A pause of the agent's setpoint stream longer than this is a stall of ours."""

_MAX_PREDICTION_S = 0.25
"""Oldest telemetry position the agent predicts forward; older, the position is unknown (no ᾱ
feedback, no e_PF), long before the link counts as lost."""

_FLYING = (Phase.PREPARING, Phase.READY, Phase.RUNNING, Phase.ARRIVED)
# Phases as module constants for the tick (an enum member lookup costs ~0.2 µs on 3.11).
_IDLE = Phase.IDLE
_PREPARING = Phase.PREPARING
_TO_START = (Phase.PREPARING, Phase.READY)
_COORDINATING = (Phase.RUNNING, Phase.ARRIVED)
_PHASE_NAMES = {p: p.name for p in Phase}
_NAN3 = (math.nan, math.nan, math.nan)
_HANDOVER = {
    CommandCode.HOLD: VehicleCommand.HOLD,
    CommandCode.LAND: VehicleCommand.LAND,
    CommandCode.RTL: VehicleCommand.RTL,
    CommandCode.ABORT: VehicleCommand.LAND,
}
_DIRECT = {
    CommandCode.ARM: VehicleCommand.ARM,
    CommandCode.DISARM: VehicleCommand.DISARM,
    CommandCode.TAKEOFF: VehicleCommand.TAKEOFF,
}
_AUTOMATION = frozenset(
    {CommandCode.ARM, CommandCode.TAKEOFF, CommandCode.PREPARE, CommandCode.START, CommandCode.PACE}
)
"""What the operator latch refuses."""


def _taken_up_rate(gamma_dot_neighbours: float) -> float:
    """γ̇ a rejoining or resuming agent starts from: its neighbours', within [0.5, 1.5]."""
    return min(1.5, max(0.5, gamma_dot_neighbours))


class AgentTransport(Protocol):
    """What an agent needs from its transport (FleetSession, or the lockstep bus)."""

    def publish(self, sender_id: int, body: Any, *, mission_time_s: float = math.nan) -> None:
        """Publish a wire message as ``sender_id``."""

    def on(self, kind: type, handler: Any) -> None:
        """Register a handler for received messages of ``kind``."""

    def serve_commands(self, vehicle_id: int, handler: Any) -> None:
        """Answer GCS commands for ``vehicle_id``."""

    def declare_alive(self, sender_id: int) -> None:
        """Announce ``sender_id`` (liveliness)."""


@dataclass
class _PendingCommand:
    command: Command
    future: Future[Reply]
    ticket: CommandTicket | None = None
    then: Phase | None = None  # phase to enter when the ticket succeeds
    sender: int = 0  # the ground station that sent it


class Agent:
    """The coordination agent of vehicle ``vehicle_id`` of ``scenario``.

    Parameters
    ----------
    scenario
        The mission (trajectories, schedule, gains, agent configuration).
    vehicle_id
        The vehicle this agent flies.
    link
        Its autopilot.
    transport
        γ, telemetry and commands.
    clock
        Monotonic and wall time (mission time = wall time − the announced start instant).
    log
        Optional flight log.
    """

    def __init__(
        self,
        scenario: Scenario,
        vehicle_id: int,
        link: VehicleLink,
        transport: AgentTransport,
        clock: Clock,
        *,
        log: FlightLog | None = None,
        config: AgentConfig | None = None,
    ) -> None:
        self.scenario = scenario
        self.vehicle_id = vehicle_id
        self.config = config if config is not None else scenario.agent
        self.link = link
        self.transport = transport
        self.clock = clock
        self.log = log
        vc = scenario.vehicle(vehicle_id)
        self.trajectory = Trajectory.from_config(
            scenario.trajectory(vehicle_id), scenario.mission.t_f_s
        )
        self.t_f_s = scenario.mission.t_f_s
        p0 = self.trajectory.state(0.0).position_enu_m
        self.start_enu_m: tuple[float, float, float] = tuple(
            float(p0[k] + vc.initial_offset_enu_m[k]) for k in range(3)
        )  # type: ignore[assignment]
        self.yaw_rad = math.radians(self.config.yaw_deg)
        # Per-tick constants (the configuration is frozen).
        self._control_every = self.config.control_every
        self._telemetry_every = self.config.telemetry_every
        self._epsilon_m_s = scenario.mission.gains.epsilon_m_s
        self._max_accel_m_s2 = self.config.gains.max_accel_m_s2
        self._rates_controller = self.config.controller == "rates"
        self._desired_gamma = math.nan  # the γ of _desired_value (NaN: none yet)
        self._desired_value: tuple[Vec3, Vec3, Vec3] = (_NAN3, _NAN3, _NAN3)
        self._sp_text_of: object = _NO_SETPOINT  # the setpoint _sp_text was formatted for
        self._sp_text = ""
        self.pace: PaceProfile = scenario.mission.pace_profile
        self.pace_changes = 0
        """GCS pace changes embodied in :attr:`pace` (accepted, or taken up at a rejoin)."""
        self.pace_changed_utc_ns = 0
        """When the latest of them was accepted (UTC ns; 0: none): the profile's revision."""
        self.pace_adopted_from: int | None = None
        """The peer whose pace profile a rejoin took up (None: none)."""
        self.pace_behind = 0
        """Pace messages heard from peers flying a newer, different profile (one this agent
        missed while running; counted and reported once, never adopted)."""
        self._pace_msg: Pace | None = None  # the Pace message of self.pace (None: to build)
        self._pace_every = max(1, round(self.config.coord_rate_hz * _PACE_EVERY_S))
        self._pace_due = False  # publish the profile at this tick (a PACE was accepted)
        self._pace_inbox: collections.deque[tuple[int, Pace, float]] = collections.deque()
        self._peer_pace: dict[int, tuple[float, Pace]] = {}  # sender -> (received_s, profile)
        self._behind_reported: set[tuple[tuple[float, ...], tuple[float, ...]]] = set()
        self._rejoin_ready_since: float | None = None
        net = scenario.network
        overrides = {
            lk.edge[1]: LinkSettings(
                lk.loss if lk.loss is not None else net.emulation.loss,
                lk.delay_s if lk.delay_s is not None else net.emulation.delay_s,
                lk.jitter_s if lk.jitter_s is not None else net.emulation.jitter_s,
            )
            for lk in net.links
            if lk.edge[0] == vehicle_id
        }
        self.emulator = LinkEmulator(
            vehicle_id,
            scenario.schedule,
            default=LinkSettings(net.emulation.loss, net.emulation.delay_s, net.emulation.jitter_s),
            settings=overrides,
            seed=net.emulation.seed,
        )
        self._in_neighbours = scenario.schedule.in_neighbours[vehicle_id]
        self.phase = Phase.IDLE
        self.t0_ns: int | None = None
        self.coordinator: Coordinator | None = None
        self.arrival_mission_s: float | None = None
        self.frames: FrameMap | None = None
        self._inbox: collections.deque[tuple[int, float, float, float, float]] = collections.deque()
        self._commands: collections.deque[_PendingCommand] = collections.deque()
        self._active: list[_PendingCommand] = []
        self._active_prepare: list[_PendingCommand] = []
        self._used_now: tuple[int, ...] = ()
        self._heard: collections.deque[tuple[int, float, int, float, float]] = collections.deque(
            maxlen=200
        )
        self._rejoining = False
        self._airborne_at_boot: bool | None = None  # only an agent started mid-flight rejoins
        self._suspended = False
        self._reengage_at = math.inf
        self._tick = 0
        self._t_start = clock.monotonic()
        self._stream_since: float | None = None
        self._offboard_ticket: CommandTicket | None = None
        self._offboard_retry_at = -math.inf
        self._offboard_asked_s = -math.inf  # when OFFBOARD was last asked for
        self._link_ever_ok = False
        self._link_lost_at = -math.inf
        self._link_up = False  # link_ok at the previous tick
        self._link_down_since = -math.inf
        self._was_offboard = False
        self._last_setpoint: PositionTarget | AttitudeTarget | None = None
        self._last_sp_s = math.inf
        self._sp_gap_at = -math.inf
        self._alpha = 0.0
        self._e_pf = (math.nan, math.nan, math.nan)
        self._p_enu = (math.nan, math.nan, math.nan)
        self._p_ned = (math.nan, math.nan, math.nan)
        self._v_enu = (math.nan, math.nan, math.nan)
        self._pd_enu = (math.nan, math.nan, math.nan)
        self._events: list[tuple[EventLevel, str]] = []
        self.latch: Latch | None = None
        """The fleet's operator latch as this agent knows it (None: never set; see
        :class:`~tcpf_core.transport.wire.Latch`)."""
        self._latch_inbox: collections.deque[Latch] = collections.deque()
        self._latch_due = False
        transport.on(Coord, self._on_coord)
        transport.on(Pace, self._on_pace)
        transport.on(Latch, self._on_latch)
        transport.serve_commands(vehicle_id, self._on_command)
        transport.declare_alive(vehicle_id)

    # ------------------------------------------------------------------ transport callbacks

    def _on_coord(self, received: Any) -> None:
        """A neighbour's γ (called from a transport thread: only append to the inbox)."""
        h = received.header
        if h.sender_id not in self._in_neighbours:
            return
        body = received.body
        self._inbox.append(
            (h.sender_id, body.gamma, body.gamma_dot, h.mission_time_s, received.received_s)
        )

    def _on_pace(self, received: Any) -> None:
        """A peer's pace profile (from a transport thread: only append to the inbox)."""
        sender = received.header.sender_id
        if sender != self.vehicle_id:
            self._pace_inbox.append((sender, received.body, received.received_s))

    def _on_command(self, received: Any) -> Future[Reply]:
        """A GCS command (from a transport thread): queued, answered by a later tick."""
        fut: Future[Reply] = Future()
        self._commands.append(_PendingCommand(received.body, fut, sender=received.header.sender_id))
        return fut

    def _on_latch(self, received: Any) -> None:
        """A peer's operator latch (from a transport thread: only append to the inbox)."""
        if received.header.sender_id != self.vehicle_id:
            self._latch_inbox.append(received.body)

    # ------------------------------------------------------------------ time

    def mission_time(self) -> float:
        """Mission time now, s (NaN before a START was accepted)."""
        if self.t0_ns is None:
            return math.nan
        return (self.clock.wall_ns() - self.t0_ns) / 1e9

    @property
    def gamma(self) -> float:
        """γ (NaN before the mission runs)."""
        return self.coordinator.gamma if self.coordinator is not None else math.nan

    @property
    def gamma_dot(self) -> float:
        """γ̇ (NaN before the mission runs)."""
        return self.coordinator.gamma_dot if self.coordinator is not None else math.nan

    # ------------------------------------------------------------------ the loop

    def tick(self) -> None:
        """One agent period: link I/O, commands, γ, setpoint, telemetry, log."""
        clock = self.clock
        now = clock.monotonic()
        wall_now = clock.wall_ns()  # the same instant: the arrival instants of γ samples
        self.link.poll(now)
        st = self.link.state()
        link_ok = self.link.link_ok(now, self.config.link_timeout_s)
        if link_ok != self._link_up and self._link_ever_ok:  # one event per loss, one per return
            if link_ok:
                silent_s = now - self._link_down_since + self.config.link_timeout_s
                self._event(EventLevel.WARNING, f"MAVLink link back after {silent_s:.1f} s")
            else:
                self._link_down_since = now
                self._event(
                    EventLevel.WARNING,
                    f"MAVLink link lost: nothing from the vehicle for "
                    f"{self.config.link_timeout_s:g} s",
                )
        self._link_up = link_ok
        if link_ok:
            self._link_ever_ok = True
        elif self._link_ever_ok:
            self._link_lost_at = now
        if self.frames is None and st is not None and st.ekf_origin is not None:
            self.frames = FrameMap(self.scenario.mission.origin.geodetic, st.ekf_origin)
        # Mission time at ``now`` (not after the link's poll, whose duration would otherwise
        # count in every sample's transport latency and shift its arrival against the schedule).
        t0_ns = self.t0_ns
        mission_t = math.nan if t0_ns is None else (wall_now - t0_ns) / 1e9
        self._update_vehicle(st, link_ok, now)
        self._drain_inbox(now, wall_now, mission_t)
        if self._pace_inbox:
            self._drain_pace(wall_now)
        if self._latch_inbox:
            self._drain_latch()
        self._process_commands(st, mission_t)
        if self._airborne_at_boot is None and st is not None and link_ok:
            self._airborne_at_boot = st.armed and st.landed_state == int(LandedState.IN_AIR)
        if (
            self.phase == _IDLE
            and self.t0_ns is None
            and self.config.rejoin
            and (self._airborne_at_boot)
            and not self.latched
        ):
            self._maybe_rejoin(st, now)
            mission_t = self.mission_time()
        if self._rejoining:
            self._rejoin_offboard(st, now)
        else:
            self._watch_mode(st, now, link_ok)
        if self.phase in _TO_START and mission_t >= 0.0:
            self._start_running()
        if self.coordinator is not None and self.phase in _COORDINATING:
            # Fresh mission time: γ is published for the instant it is computed for (also the
            # time logged for this tick). A running coordinator has a mission start.
            mission_t = (clock.wall_ns() - self.t0_ns) / 1e9  # type: ignore[operator]
            if not link_ok:
                self._suspend(mission_t)
            elif self._suspended and not math.isnan(self._p_enu[0]):
                self._resume(now, mission_t)
            if not self._suspended:
                self._coordinate(mission_t)
        if self.phase == _PREPARING:
            self._prepare(st, now)
        if self.phase in _FLYING and not self._suspended and self._tick % self._control_every == 0:
            self._send_setpoint(st, now)
        if self._tick % self._telemetry_every == 0:
            self._publish_telemetry(st, link_ok, mission_t)
        if self._pace_due or self._tick % self._pace_every == 0:
            self._publish_pace(mission_t)
            if self.latch is not None:
                self._latch_due = True
        if self._latch_due:
            self._latch_due = False
            assert self.latch is not None
            self.transport.publish(self.vehicle_id, self.latch, mission_time_s=mission_t)
        if self._events:
            self._flush_events(mission_t)
        if self.log is not None:
            self.log.write_fast(self._row_head(now, mission_t, st, link_ok))
            if self._tick % _SUMMARY_EVERY == 0:  # a crashed agent still leaves a summary
                self.log.summary = self.summary(latency=False)
        self._tick += 1

    def _update_vehicle(self, st: VehicleState | None, link_ok: bool, now: float) -> None:
        """Vehicle position and velocity in the scenario frame, predicted to now."""
        if st is None or self.frames is None or not link_ok:
            self._p_enu = self._v_enu = self._p_ned = (math.nan, math.nan, math.nan)
            return
        age = now - st.position_time_s
        if age > _MAX_PREDICTION_S:  # too old to stand for where the vehicle is now
            self._p_enu = self._v_enu = self._p_ned = (math.nan, math.nan, math.nan)
            return
        age = max(age, 0.0) if age == age else 0.0
        p, v = st.position_ned_m, st.velocity_ned_m_s
        self._p_ned = (p[0] + v[0] * age, p[1] + v[1] * age, p[2] + v[2] * age)
        self._p_enu = self.frames.point_to_enu(self._p_ned)
        self._v_enu = self.frames.vector_to_enu(v)

    def _drain_inbox(self, now: float, wall_now: int, mission_t: float) -> None:
        """Hand the queued samples to the emulator with their arrival instants (``now``,
        ``wall_now``, ``mission_t``: the same instant on the three clocks)."""
        inbox = self._inbox
        if not inbox:
            return
        offer = self.emulator.offer
        isnan = math.isnan
        while inbox:
            sender, g, gd, sent_t, rx_s = inbox.popleft()
            if isnan(sent_t):
                continue
            if isnan(mission_t):
                # No mission start known here, but neighbours fly one: remember them (rejoin).
                wall_rx = wall_now - round((now - rx_s) * 1e9)
                self._heard.append((wall_rx, sent_t, sender, g, gd))
                continue
            offer(sender, g, gd, sent_t, mission_t - (now - rx_s))  # arrival, mission time

    # ------------------------------------------------------------------ rejoining

    def _maybe_rejoin(self, st: VehicleState | None, now: float) -> None:
        """Take a running mission up again (an agent started while its vehicle was airborne).

        Mission time 0 comes from the neighbours' samples, γ from the trajectory point nearest
        the vehicle (so the first setpoint is where the vehicle is), γ̇ from the neighbours.
        """
        if (
            st is None
            or not st.armed
            or st.landed_state != int(LandedState.IN_AIR)
            or self.frames is None
            or math.isnan(self._p_enu[0])
        ):
            return
        wall = self.clock.wall_ns()
        recent = [h for h in self._heard if wall - h[0] <= 1_000_000_000 and h[1] >= 0.0]
        if len(recent) < _REJOIN_SAMPLES:
            return
        if self._rejoin_ready_since is None:
            self._rejoin_ready_since = now
        peer = self._newest_peer_pace(now)
        if peer is None and now - self._rejoin_ready_since < _PACE_WAIT_S:
            return  # the peers publish their pace profiles once a second: wait for one
        pace_note = self._take_up_pace(peer)
        t0 = int(statistics.median(h[0] - round(h[1] * 1e9) for h in recent))
        t_now = (wall - t0) / 1e9
        latest: dict[int, tuple[float, float, float]] = {}
        for _w, t_j, j, g, gd in recent:
            if j not in latest or t_j > latest[j][0]:
                latest[j] = (t_j, g, gd)
        g_nb = statistics.fmean(g + gd * (t_now - t_j) for t_j, g, gd in latest.values())
        gd_nb = statistics.fmean(gd for _t, _g, gd in latest.values())
        g_me, dist = self._nearest_gamma(g_nb)
        self.t0_ns = t0
        self.coordinator = self._new_coordinator(g_me, _taken_up_rate(gd_nb), t_now)
        self.phase = Phase.RUNNING
        self._rejoining = True
        self._stream_since = now
        self._heard.clear()
        self._event(
            EventLevel.WARNING,
            f"rejoined the mission at mission time {t_now:.2f} s with γ = {g_me:.2f} s "
            f"(neighbours' γ {g_nb:.2f} s), {dist:.2f} m from the trajectory; {pace_note}",
        )

    def _newest_peer_pace(self, now: float) -> tuple[int, Pace] | None:
        """The newest pace profile heard from a live peer (ties: the lowest id), or None."""
        best: tuple[int, Pace] | None = None
        for j, (rx_s, msg) in sorted(self._peer_pace.items()):
            if now - rx_s <= _PACE_FRESH_S and (best is None or msg.newer_than(best[1])):
                best = (j, msg)
        return best

    def _take_up_pace(self, peer: tuple[int, Pace] | None) -> str:
        """At a rejoin: fly ``peer``'s pace profile if it is newer than this agent's own (the
        scenario's, unless a PACE was accepted since the start); say which in the event."""
        own = "the scenario's" if self.pace_changes == 0 else "its own"
        if peer is None:
            return f"γ̇_d: {own} profile (no peer's pace profile heard in {_PACE_WAIT_S:g} s)"
        j, msg = peer
        if not msg.newer_than(self._own_pace_message()):
            return f"γ̇_d: {own} profile, as new as any peer's"
        self.pace = PaceProfile(msg.knots_t_s, msg.knots_rate)
        self.pace_changes, self.pace_changed_utc_ns = msg.changes, msg.changed_utc_ns
        self.pace_adopted_from = j
        self._pace_msg = None
        self._pace_due = True
        n = msg.changes
        return f"γ̇_d: the profile of vehicle {j} ({n} GCS pace change{'s' * (n != 1)})"

    def _suspend(self, mission_t: float) -> None:
        """The vehicle is unreachable: stop integrating and sharing γ (neighbours then drop
        this vehicle as stale instead of waiting for a γ that no vehicle follows)."""
        if not self._suspended:
            self._suspended = True
            self._event(
                EventLevel.WARNING,
                f"coordination suspended at mission time {mission_t:.2f} s: vehicle unreachable",
            )

    def _resume(self, now: float, mission_t: float) -> None:
        """The vehicle is back: take γ up from where it is (like a rejoin), γ̇ from the
        neighbours, so that the first setpoint after the outage is at the vehicle."""
        c = self.coordinator
        assert c is not None
        fresh = [s for s in c.latest.values() if mission_t - s.sent_mission_s <= 2.0]
        if fresh:
            g_nb = statistics.fmean(
                s.gamma + s.gamma_dot * (mission_t - s.sent_mission_s) for s in fresh
            )
            gd_nb = statistics.fmean(s.gamma_dot for s in fresh)
        else:
            g_nb, gd_nb = c.gamma, self.pace.rate(mission_t)
        g_me, dist = self._nearest_gamma(g_nb)
        c.gamma, c.gamma_dot, c.gamma_ddot, c.t_s = g_me, _taken_up_rate(gd_nb), 0.0, mission_t
        self._suspended = False
        self._reengage_at = now  # ask for OFFBOARD again: the vehicle is in its failsafe hold
        self._event(
            EventLevel.WARNING,
            f"coordination resumed at mission time {mission_t:.2f} s with γ = {g_me:.2f} s "
            f"(neighbours' γ {g_nb:.2f} s), {dist:.2f} m from the trajectory",
        )

    def _nearest_gamma(self, around: float) -> tuple[float, float]:
        """The γ in [around − 5 s, around + 2 s] whose p_d(γ) is nearest the vehicle."""
        lo, hi = max(0.0, around - 5.0), min(self.t_f_s, around + 2.0)
        lo = min(lo, hi)
        grid = np.linspace(lo, hi, max(2, int((hi - lo) / 0.01) + 1))
        d = np.linalg.norm(self.trajectory.position(grid) - np.array(self._p_enu), axis=1)
        k = int(np.argmin(d))
        return float(grid[k]), float(d[k])

    def _request_offboard(self, now: float, *, after_warmup: bool = True) -> bool:
        """Ask the autopilot for OFFBOARD unless a request is in flight or was made < 1 s ago
        (or, with ``after_warmup``, setpoints have streamed for less than the warm-up)."""
        if self.latched:
            return False  # the operator has the vehicle: no automation engages OFFBOARD
        t = self._offboard_ticket
        if (t is not None and not t.done) or now < self._offboard_retry_at:
            return False
        if after_warmup and (
            self._stream_since is None or now - self._stream_since < self.config.offboard_warmup_s
        ):
            return False
        self._offboard_ticket = self.link.submit(VehicleCommand.OFFBOARD)
        self._offboard_retry_at = now + 1.0
        self._offboard_asked_s = now
        return True

    def _rejoin_offboard(self, st: VehicleState | None, now: float) -> None:
        """After a rejoin: stream for the warm-up, then ask for OFFBOARD (once engaged, done)."""
        if st is None:
            return
        if st.in_offboard:
            self._rejoining = False
            self._was_offboard = True
            return
        self._request_offboard(now)

    # ------------------------------------------------------------------ coordination

    def _new_coordinator(self, gamma: float, gamma_dot: float, t_s: float) -> Coordinator:
        """This vehicle's coordination state, from (γ, γ̇) at mission time ``t_s``."""
        sc = self.scenario
        return Coordinator(
            me=self.vehicle_id,
            schedule=sc.schedule,
            gains=sc.mission.gains,
            pace=self.pace,
            gamma=gamma,
            gamma_dot=gamma_dot,
            t_s=t_s,
            stale_timeout_s=self.config.stale_timeout_s,
            extrapolate=self.config.extrapolate_neighbours,
            max_step_s=1.0 / self.config.coord_rate_hz,
        )

    def _start_running(self) -> None:
        g0, gd0 = self.scenario.gamma0(self.vehicle_id)
        self.coordinator = self._new_coordinator(g0, gd0, 0.0)
        self.phase = Phase.RUNNING
        self._event(EventLevel.INFO, "mission running: coordinated path following")

    def _coordinate(self, mission_t: float) -> None:
        c = self.coordinator
        assert c is not None
        pd, pd_dot, _ = self._desired(c.gamma)
        self._pd_enu = pd
        p = self._p_enu
        if math.isnan(p[0]):
            self._alpha = 0.0  # no position: no path-following feedback into γ
            self._e_pf = _NAN3
        else:
            e = (p[0] - pd[0], p[1] - pd[1], p[2] - pd[2])
            self._e_pf = e
            self._alpha = alpha_bar_vec3(pd_dot, e, self._epsilon_m_s)
        delivered = self.emulator.deliver(mission_t)
        if delivered:
            c.receive(delivered)
        g_before, t_before = c.gamma, c.t_s
        c.advance(mission_t, self._alpha, self.emulator.stats)
        self._used_now = c.last_used  # = c.neighbours_used_since(t_before)
        self.transport.publish(
            self.vehicle_id, Coord(c.gamma, c.gamma_dot), mission_time_s=mission_t
        )
        if self.arrival_mission_s is None and c.gamma >= self.t_f_s:
            frac = (self.t_f_s - g_before) / (c.gamma - g_before) if c.gamma > g_before else 1.0
            self.arrival_mission_s = t_before + frac * (c.t_s - t_before)
            self.phase = Phase.ARRIVED
            self._event(EventLevel.INFO, f"arrived at t = {self.arrival_mission_s:.3f} s")

    def _desired(self, gamma: float) -> tuple[Vec3, Vec3, Vec3]:
        """p_d, ṗ_d, p̈_d at ``gamma`` (:meth:`Trajectory.state_floats`), keeping the last value:
        the γ a setpoint is sent for is the γ the next tick's ᾱ is computed at."""
        if gamma == self._desired_gamma:
            return self._desired_value
        value = self.trajectory.state_floats(gamma)
        self._desired_gamma, self._desired_value = gamma, value
        return value

    # ------------------------------------------------------------------ setpoints

    def _start_ned(self) -> tuple[float, float, float] | None:
        return None if self.frames is None else self.frames.point_to_ned(self.start_enu_m)

    def _send_setpoint(self, st: VehicleState | None, now: float) -> None:
        if self.frames is None:
            return
        sp: PositionTarget | AttitudeTarget
        c = self.coordinator
        if c is None or self.phase in _TO_START:
            sp = PositionTarget(
                position_ned_m=self._start_ned(),
                velocity_ned_m_s=(0.0, 0.0, 0.0),
                yaw_rad=self.yaw_rad,
            )
        else:
            pd, pd_dot, pd_ddot = self._desired(c.gamma)
            fr = self.frames
            if not self._rates_controller:
                sp = position_setpoint_from_trajectory(
                    fr.point_to_ned(pd),
                    fr.vector_to_ned(pd_dot),
                    fr.vector_to_ned(pd_ddot),
                    c.gamma_dot,
                    c.gamma_ddot,
                    self.yaw_rad,
                    self._max_accel_m_s2,
                )
                self._stream(sp, now)
                return
            ref = reference_from_trajectory(
                fr.point_to_ned(pd),
                fr.vector_to_ned(pd_dot),
                fr.vector_to_ned(pd_ddot),
                c.gamma_dot,
                c.gamma_ddot,
                self.yaw_rad,
                max_accel_m_s2=self._max_accel_m_s2,
            )
            if st is not None:
                hover = self.link.hover_thrust()
                sp = rates_setpoint(
                    ref,
                    self._p_ned,
                    st.velocity_ned_m_s,
                    st.q_wxyz,
                    self.config.gains,
                    hover if hover is not None else 0.5,
                )
            else:
                sp = position_setpoint(ref)
        self._stream(sp, now)

    def _stream(self, sp: PositionTarget | AttitudeTarget, now: float) -> None:
        """Send ``sp`` to the vehicle (and note a stall of the stream before it)."""
        if now - self._last_sp_s > _SETPOINT_GAP_S:
            self._sp_gap_at = now  # our stream stalled: a failsafe that follows is ours
        self._last_sp_s = now
        self.link.send_setpoint(sp, now)
        self._last_setpoint = sp

    def _prepare(self, st: VehicleState | None, now: float) -> None:
        """Stream the start point; request OFFBOARD after the warm-up; READY when there."""
        if self._stream_since is None:
            self._stream_since = now
        if st is None or self.frames is None:
            return
        if not st.in_offboard:
            self._request_offboard(now)
            return
        d = math.dist(self._p_enu, self.start_enu_m) if not math.isnan(self._p_enu[0]) else math.inf
        speed = math.hypot(*self._v_enu) if not math.isnan(self._v_enu[0]) else math.inf
        if d <= self.config.start_tolerance_m and speed <= 0.5:
            self.phase = Phase.READY
            self._event(EventLevel.INFO, "at the start point: ready")

    def _watch_mode(self, st: VehicleState | None, now: float, link_ok: bool) -> None:
        """Notice the autopilot leaving OFFBOARD; recover after a link loss, else hand over."""
        if st is None or not link_ok:
            return
        if self.phase not in _FLYING or self.phase == _PREPARING:
            self._was_offboard = st.in_offboard
            return
        # Back from an outage: the vehicle holds in its failsafe, and its last HEARTBEAT (1 Hz)
        # may still say OFFBOARD; ask again as soon as a fresh setpoint has gone out, unless
        # the failsafe branch below already did and was obeyed.
        if self._reengage_at <= self._last_sp_s < math.inf:
            t = self._offboard_ticket
            if (
                self._offboard_asked_s >= self._reengage_at
                and t is not None
                and t.done
                and t.result is not None
                and t.result.ok
            ):
                self._reengage_at = math.inf
            elif self._request_offboard(now, after_warmup=False):
                self._reengage_at = math.inf
                self._event(EventLevel.WARNING, "back from the outage: re-engaging OFFBOARD")
        if st.in_offboard:
            self._was_offboard = True
            return
        stalled = now - self._last_sp_s > _SETPOINT_GAP_S  # this very tick comes late
        if now - self._link_lost_at <= 5.0 or now - self._sp_gap_at <= 5.0 or stalled:
            # Offboard-loss failsafe after a link loss or a stall of our own setpoint stream:
            # ask for OFFBOARD again (we are streaming).
            if self._request_offboard(now, after_warmup=False):
                self._event(
                    EventLevel.WARNING,
                    "offboard failsafe after a setpoint gap or a link loss: re-engaging OFFBOARD",
                )
            return
        if self._was_offboard:
            self.phase = Phase.HANDED_OVER
            self._event(
                EventLevel.WARNING,
                f"autopilot left OFFBOARD (mode {st.mode}): handed over, setpoints stopped",
            )
        self._was_offboard = False

    # ------------------------------------------------------------------ commands

    def _reply(self, p: _PendingCommand, status: ReplyStatus, text: str) -> None:
        if not p.future.done():
            prefix = f"vehicle {self.vehicle_id}: "
            message = text if text.startswith(prefix) else prefix + text
            p.future.set_result(Reply(status, p.command.code, message))

    def _process_commands(self, st: VehicleState | None, mission_t: float) -> None:
        if not (self._commands or self._active or self._active_prepare):
            return  # nothing queued, nothing in flight (the common tick)
        while self._commands:
            p = self._commands.popleft()
            try:
                self._begin(p, st, mission_t)
            except Exception as exc:
                self._reply(p, ReplyStatus.FAILED, f"{p.command.describe()} failed: {exc}")
        still = []
        for p in self._active:
            t = p.ticket
            assert t is not None
            if not t.done:
                still.append(p)
                continue
            r = t.result
            assert r is not None
            if r.ok:
                if p.then is not None:
                    self.phase = p.then
                self._reply(p, ReplyStatus.OK, r.message)
            else:
                self._reply(p, ReplyStatus.FAILED, r.message)
        self._active = still
        # PREPARE answers once OFFBOARD is engaged (or refused).
        for p in list(self._active_prepare):
            if st is not None and st.in_offboard:
                self._reply(p, ReplyStatus.OK, "in OFFBOARD, flying to the start point")
                self._active_prepare.remove(p)
            elif (r := self._offboard_result()) is not None and not r.ok:
                self._reply(p, ReplyStatus.FAILED, r.message)
                self._active_prepare.remove(p)
                self.phase = Phase.IDLE

    def _offboard_result(self) -> CommandResult | None:
        t = self._offboard_ticket
        return t.result if t is not None and t.done else None

    def _begin(self, p: _PendingCommand, st: VehicleState | None, mission_t: float) -> None:
        cmd = p.command
        code = cmd.code
        if code is CommandCode.RELEASE:
            self._begin_release(p, st, mission_t)
            return
        if code in _AUTOMATION and self.latched:
            assert self.latch is not None
            self._reply(
                p,
                ReplyStatus.REJECTED,
                f"{cmd.describe()} refused: the operator latch is set ({self.latch.describe()}); "
                "land every vehicle, then release it (tcpf-gcs release) or fly a new mission",
            )
            return
        if code in _HANDOVER:
            self._set_latch(code, p.sender, mission_t)
        if code in _DIRECT:
            arg = cmd.alt_m if code is CommandCode.TAKEOFF else math.nan
            p.ticket = self.link.submit(_DIRECT[code], arg if arg is not None else math.nan)
            self._active.append(p)
        elif code in _HANDOVER:
            p.ticket = self.link.submit(_HANDOVER[code])
            p.then = Phase.HANDED_OVER
            self._active.append(p)
        elif code is CommandCode.PREPARE:
            if self.phase in (Phase.RUNNING, Phase.ARRIVED):
                self._reply(p, ReplyStatus.REJECTED, "the mission is running")
            elif st is None or not st.armed:
                self._reply(p, ReplyStatus.REJECTED, "not armed: arm and take off first")
            elif self.frames is None:
                self._reply(p, ReplyStatus.REJECTED, "the vehicle's EKF origin is not known yet")
            else:
                self.phase = Phase.PREPARING
                self._stream_since = None
                self._offboard_ticket = None
                self._offboard_retry_at = -math.inf
                self._active_prepare.append(p)
        elif code is CommandCode.START:
            self._begin_start(p, mission_t)
        elif code is CommandCode.PACE:
            self._begin_pace(p, mission_t)
        else:  # pragma: no cover - the wire layer validates codes
            self._reply(p, ReplyStatus.REJECTED, f"unsupported command {cmd.describe()}")

    # ------------------------------------------------------------------ the operator latch

    @property
    def latched(self) -> bool:
        """Whether the fleet's operator latch is set (no automation may engage)."""
        return self.latch is not None and self.latch.is_set

    def _set_latch(self, code: CommandCode, by: int, mission_t: float) -> None:
        if not is_ground_station_id(by):
            by = 65535  # not a ground station's id: the wire layer admits only those
        latch = Latch(code, by, self.vehicle_id, max(1, self.clock.wall_ns()), mission_t)
        self._take_latch(latch, own=True)

    def _take_latch(self, latch: Latch, *, own: bool) -> None:
        was = self.latched
        self.latch = latch
        self._latch_due = True
        if latch.is_set and not was:
            how = "" if own else " (a peer's)"
            self._event(
                EventLevel.WARNING,
                f"operator latch set{how}: {latch.describe()}: no automation arms, takes off, "
                "engages OFFBOARD or starts a mission until it is released",
            )
        elif was and not latch.is_set:
            self._event(EventLevel.INFO, f"operator latch {latch.describe()}")

    def _drain_latch(self) -> None:
        """Take up a peer's latch if it is newer than ours (the newest operator action wins)."""
        inbox = self._latch_inbox
        while inbox:
            latch = inbox.popleft()
            mine = self.latch
            if mine is None or latch.since_utc_ns > mine.since_utc_ns:
                self._take_latch(latch, own=False)

    def _begin_release(self, p: _PendingCommand, st: VehicleState | None, mission_t: float) -> None:
        on_ground = st is not None and (
            not st.armed or st.landed_state == int(LandedState.ON_GROUND)
        )
        if not on_ground:
            where = (
                "no telemetry"
                if st is None
                else f"landed state {LandedState(st.landed_state).name}"
            )
            self._reply(
                p,
                ReplyStatus.REJECTED,
                f"RELEASE refused: the vehicle is not on the ground ({where}); land it first",
            )
            return
        if not self.latched:
            self._reply(p, ReplyStatus.OK, "no operator latch is set")
            return
        self._take_latch(
            Latch(
                CommandCode.RELEASE,
                p.sender if is_ground_station_id(p.sender) else 65535,
                self.vehicle_id,
                max(1, self.clock.wall_ns()),
                mission_t,
            ),
            own=True,
        )
        # On the ground after a LAND or RTL the autopilot stays in that mode, which refuses
        # arming: back to its hold mode, so that a new mission can arm (the operator's release).
        if st is not None and not st.armed:
            self.link.submit(VehicleCommand.HOLD)
        self._reply(p, ReplyStatus.OK, "operator latch released")

    def _begin_start(self, p: _PendingCommand, mission_t: float) -> None:
        t0 = p.command.t0_utc_ns
        assert t0 is not None
        if self.t0_ns is not None:
            if abs(self.t0_ns - t0) <= _SAME_START_NS:  # equal, or our rejoin estimate of it
                self.t0_ns = t0
                self._reply(p, ReplyStatus.OK, "already started with this mission time 0")
            else:
                self._reply(p, ReplyStatus.REJECTED, "a different mission start is in force")
            return
        if self.phase != Phase.READY:
            where = ""
            if not math.isnan(self._p_enu[0]):
                where = f", {math.dist(self._p_enu, self.start_enu_m):.1f} m from the start point"
            self._reply(
                p,
                ReplyStatus.REJECTED,
                f"not ready (phase {self.phase.name}{where}); PREPARE first",
            )
            return
        self.t0_ns = t0
        lead = (t0 - self.clock.wall_ns()) / 1e9
        self._reply(p, ReplyStatus.OK, f"mission time 0 in {lead:+.3f} s")

    def _begin_pace(self, p: _PendingCommand, mission_t: float) -> None:
        rate, at = p.command.rate, p.command.at_mission_time_s
        assert rate is not None and at is not None
        if not math.isnan(mission_t) and at < mission_t - 1e-9:
            self._reply(
                p,
                ReplyStatus.REJECTED,
                f"pace change at {at:.3f} s is in the past (mission time {mission_t:.3f} s)",
            )
            return
        at = max(at, 0.0)  # a profile starts at mission time 0 (before it: the mission's start)
        self.pace = self.pace.with_change(at, rate)
        self.pace_changes = min(self.pace_changes + 1, 0xFFFF_FFFF)
        self.pace_changed_utc_ns = max(1, self.clock.wall_ns())
        self._pace_msg = None
        self._pace_due = True  # tell the peers at once (a restarted one takes it up)
        if self.coordinator is not None:
            self.coordinator.pace = self.pace
        self._reply(p, ReplyStatus.OK, f"γ̇_d = {rate:g} from mission time {at:.3f} s")

    # ------------------------------------------------------------------ reporting

    def _event(self, level: EventLevel, text: str) -> None:
        self._events.append((level, text))

    def _flush_events(self, mission_t: float) -> None:
        for level, text in self._events:
            self.transport.publish(
                self.vehicle_id,
                Event(level, f"vehicle {self.vehicle_id}: {text}"),
                mission_time_s=mission_t,
            )
        self._events.clear()

    def _own_pace_message(self) -> Pace:
        """The :class:`Pace` message of the profile this agent flies (built once per profile;
        a profile of more than ``MAX_PACE_KNOTS`` knots goes out as its recent knots)."""
        msg = self._pace_msg
        if msg is None:
            prof = self.pace.tail(MAX_PACE_KNOTS)
            msg = self._pace_msg = Pace(
                tuple(float(t) for t in prof.knots_t_s),
                tuple(float(r) for r in prof.knots_rate),
                self.pace_changes,
                self.pace_changed_utc_ns,
            )
        return msg

    def _publish_pace(self, mission_t: float) -> None:
        self._pace_due = False
        self.transport.publish(self.vehicle_id, self._own_pace_message(), mission_time_s=mission_t)

    def _drain_pace(self, wall_now: int) -> None:
        """Keep each peer's latest profile (for a rejoin); answer an older profile, or one of
        a new or restarted peer (silent for 1.5 periods), with this agent's at once (a
        restarted agent waits for it to rejoin); while in a mission, count (and report once
        per profile) a newer, different one this agent missed: never adopted."""
        inbox = self._pace_inbox
        while inbox:
            sender, msg, rx_s = inbox.popleft()
            prev = self._peer_pace.get(sender)
            self._peer_pace[sender] = (rx_s, msg)
            own = self._own_pace_message()
            if prev is None or rx_s - prev[0] > _PACE_NEWCOMER_S or own.newer_than(msg):
                self._pace_due = True
            if self.t0_ns is None:
                continue
            knots = (msg.knots_t_s, msg.knots_rate)
            if (
                msg.newer_than(own)
                and knots != (own.knots_t_s, own.knots_rate)
                and wall_now - msg.changed_utc_ns > _PACE_BEHIND_S * 1e9
            ):
                self.pace_behind += 1
                if knots not in self._behind_reported:
                    self._behind_reported.add(knots)
                    self._event(
                        EventLevel.WARNING,
                        f"vehicle {sender} flies a newer pace profile ({msg.changes} GCS pace "
                        f"changes) than this one: not taken up (PACE commands decide)",
                    )

    def link_counters(self) -> tuple[LinkCounters, ...]:
        """Per-neighbour counters of the incoming links (for telemetry and the log)."""
        out = []
        for j, s in sorted(self.emulator.stats.items()):
            out.append(
                LinkCounters(
                    j,
                    s.received & 0xFFFFFFFF,
                    s.dropped_by_schedule & 0xFFFFFFFF,
                    s.dropped_by_loss & 0xFFFFFFFF,
                    s.stale & 0xFFFFFFFF,
                )
            )
        return tuple(out)

    def _publish_telemetry(self, st: VehicleState | None, link_ok: bool, mission_t: float) -> None:
        c = self.coordinator
        used = c.neighbours_used_since(c.t_s - 1.0) if c is not None else ()
        e = self._e_pf
        e_norm = math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2)
        link_state = LinkState.NONE if st is None else LinkState.OK if link_ok else LinkState.LOST
        battery = st.battery_pct if st is not None else math.nan
        if not (math.isnan(battery) or 0.0 <= battery <= 100.0):
            battery = min(100.0, max(0.0, battery))
        telem = Telemetry(
            link_state=link_state,
            custom_mode=st.custom_mode & 0xFFFFFFFF if st is not None else 0,
            armed=bool(st.armed) if st is not None else False,
            landed_state=LandedState(st.landed_state) if st is not None else LandedState.UNDEFINED,
            battery_pct=battery,
            position_enu_m=self._p_enu,
            velocity_enu_m_s=self._v_enu,
            gamma=self.gamma,
            gamma_dot=self.gamma_dot,
            e_pf_m=e_norm,
            alpha_bar=self._alpha if c is not None else math.nan,
            neighbours_used=used,
            links=self.link_counters(),
            phase=self.phase,
            latch=int(self.latch.code) if self.latched else 0,  # type: ignore[union-attr]
        )
        self.transport.publish(self.vehicle_id, telem, mission_time_s=mission_t)

    def _row_head(
        self, now: float, mission_t: float, st: VehicleState | None, link_ok: bool
    ) -> tuple[Any, ...]:
        """This tick's log row for :meth:`FlightLog.write_fast`: the values of
        :meth:`_row`'s ``FlightRow.values()`` up to ``neighbours``, then the setpoint columns
        as text, formatted once per setpoint sent (the row comes out as the same text:
        ``tests/agent/test_tick_equivalence.py``)."""
        c = self.coordinator
        if c is not None:
            g, gd, gdd, alpha, nbrs = (
                c.gamma,
                c.gamma_dot,
                c.gamma_ddot,
                self._alpha,
                self._used_now,
            )
        else:
            g = gd = gdd = alpha = math.nan
            nbrs = ()
        if st is not None:
            mode, armed = st.mode.replace(",", ";"), int(bool(st.armed))
        else:
            mode, armed = "", 0
        sp = self._last_setpoint
        if sp is not self._sp_text_of:
            self._sp_text = format_setpoint_columns(_setpoint_values(sp))
            self._sp_text_of = sp
        e, p, v, pd = self._e_pf, self._p_enu, self._v_enu, self._pd_enu
        return (
            now - self._t_start,
            mission_t,
            _PHASE_NAMES[self.phase],
            mode,
            armed,
            int(link_ok),
            g,
            gd,
            gdd,
            self.pace.rate(mission_t) if not math.isnan(mission_t) else math.nan,
            alpha,
            e[0],
            e[1],
            e[2],
            math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]),
            p[0],
            p[1],
            p[2],
            v[0],
            v[1],
            v[2],
            pd[0],
            pd[1],
            pd[2],
            _neighbours_text(nbrs),
            self._sp_text,
        )

    def _row(
        self, now: float, mission_t: float, st: VehicleState | None, link_ok: bool
    ) -> FlightRow:
        """This tick's log row (the reference of :meth:`_row_head`)."""
        c = self.coordinator
        sp = self._last_setpoint
        kw: dict[str, Any] = {}
        if isinstance(sp, PositionTarget):
            nan3 = (math.nan, math.nan, math.nan)
            kw = {
                "sp_pos_ned_m": sp.position_ned_m or nan3,
                "sp_vel_ned_m_s": sp.velocity_ned_m_s or nan3,
                "sp_acc_ned_m_s2": sp.accel_ned_m_s2 or nan3,
                "sp_yaw_rad": sp.yaw_rad if sp.yaw_rad is not None else math.nan,
            }
        elif isinstance(sp, AttitudeTarget):
            kw = {"sp_rates_rad_s": sp.body_rates_rad_s or (math.nan,) * 3, "sp_thrust": sp.thrust}
        return FlightRow(
            t_s=now - self._t_start,
            t_mission_s=mission_t,
            phase=self.phase.name,
            mode=st.mode if st is not None else "",
            armed=bool(st.armed) if st is not None else False,
            link_ok=link_ok,
            gamma=self.gamma,
            gamma_dot=self.gamma_dot,
            gamma_ddot=c.gamma_ddot if c is not None else math.nan,
            gamma_dot_d=self.pace.rate(mission_t) if not math.isnan(mission_t) else math.nan,
            alpha_bar=self._alpha if c is not None else math.nan,
            e_pf_enu_m=self._e_pf,
            p_enu_m=self._p_enu,
            v_enu_m_s=self._v_enu,
            pd_enu_m=self._pd_enu,
            neighbours=self._used_now if c is not None else (),
            **kw,
        )

    def summary(self, *, latency: bool = True) -> dict[str, Any]:
        """The vehicle's mission summary (written to ``summary.json``); ``latency=False``
        leaves out the latency quantiles (they sort every kept sample)."""
        return {
            "vehicle_id": self.vehicle_id,
            "phase": self.phase.name,
            "t0_utc_ns": self.t0_ns,
            "arrival_mission_s": self.arrival_mission_s,
            "gamma": self.gamma,
            "gamma_dot": self.gamma_dot,
            "start_enu_m": list(self.start_enu_m),
            "links": {
                str(j): {
                    "received": s.received,
                    "dropped_by_schedule": s.dropped_by_schedule,
                    "dropped_by_loss": s.dropped_by_loss,
                    "stale": s.stale,
                    "used": s.used,
                    **(s.quantiles_ms() if latency else {}),
                }
                for j, s in sorted(self.emulator.stats.items())
            },
            "controller": self.config.controller,
            "latch": None if self.latch is None else self.latch.describe(),
            "pace": {
                "knots_t_s": list(self.pace.knots_t_s),
                "knots_rate": list(self.pace.knots_rate),
                "changes": self.pace_changes,
                "changed_utc_ns": self.pace_changed_utc_ns,
                "adopted_from": self.pace_adopted_from,
                "behind": self.pace_behind,
            },
        }

    def close(self, extra: dict[str, Any] | None = None) -> None:
        """Write the summary (with ``extra`` entries) and close the log."""
        if self.log is not None:
            self.log.summary = {**self.summary(), **(extra or {})}
            self.log.close()


_NEIGHBOURS_TEXT: dict[tuple[int, ...], str] = {}


def _neighbours_text(ids: tuple[int, ...]) -> str:
    """``{2;5}``: the ``neighbours`` column of a log row (cached per set of ids)."""
    text = _NEIGHBOURS_TEXT.get(ids)
    if text is None:
        text = _NEIGHBOURS_TEXT[ids] = "{" + ";".join(map(str, ids)) + "}"
    return text


def _setpoint_values(sp: PositionTarget | AttitudeTarget | None) -> tuple[float, ...]:
    """The setpoint columns of a log row (``FlightRow``'s ``sp_*`` fields; NaN: not given)."""
    nan = math.nan
    if isinstance(sp, PositionTarget):
        yaw = sp.yaw_rad if sp.yaw_rad is not None else nan
        return (
            *(sp.position_ned_m or _NAN3),
            *(sp.velocity_ned_m_s or _NAN3),
            *(sp.accel_ned_m_s2 or _NAN3),
            yaw,
            *_NAN3,
            nan,
        )
    if isinstance(sp, AttitudeTarget):
        return (*_NAN3, *_NAN3, *_NAN3, nan, *(sp.body_rates_rad_s or _NAN3), sp.thrust)
    return (*_NAN3, *_NAN3, *_NAN3, nan, *_NAN3, nan)
