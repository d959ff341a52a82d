"""The real-time loop: fixed-rate physics of co-hosted vehicles and their MAVLink I/O.

:class:`VehicleHost` steps every vehicle at the physics rate against an injectable
monotonic clock (``speedup`` × real time), waits for the next step on the endpoints'
sockets (so commands and setpoints are handled as soon as they arrive), and after each step
lets every endpoint send what is due. Tick ``j`` (``steps_per_tick`` physics steps) is
scheduled at ``t0 + j · period``; it *misses its deadline* when it starts more than one period
late. A late loop catches up by running the due ticks back to back (no waiting until it is
on schedule again, but the sockets are read between them); far behind (a suspended process),
the schedule is re-anchored instead of racing to catch up; the skipped time is reported.

:class:`LoopStats` tells the two causes of a missed deadline apart: a *late wake-up* (the loop
was idle, waiting for the tick, and the operating system resumed it late — another process
had the core, or a tick of the late run was *preempted* in the middle: wall time above its
CPU time by half a period) or an *overrun* (a tick of the late run needed more CPU time than
a period: the process's own deadline miss). It also counts wall-time overruns, the longest
catch-up, start lateness, involuntary context switches and garbage-collection pauses.

The rigid bodies are integrated one by one with :func:`~sim_vehicles.dynamics.step_flat`,
or, with ``batched=True``, together by :class:`~sim_vehicles.dynamics.BatchedDynamics`.
"""

from __future__ import annotations

import gc
import math
import resource
import select
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sim_vehicles.dynamics import BatchedDynamics
from sim_vehicles.mavlink_endpoint import MavlinkEndpoint
from sim_vehicles.vehicle import SimVehicle

if TYPE_CHECKING:
    from tcpf_core.transport.fleetclock.participant import TickParticipant

__all__ = ["LoopStats", "StepTimeHistogram", "VehicleHost", "select_wait"]

Wait = Callable[[Sequence[socket.socket], float], Sequence[socket.socket]]


def select_wait(socks: Sequence[socket.socket], timeout_s: float) -> Sequence[socket.socket]:
    """Block until a socket is readable or ``timeout_s`` passes; the readable sockets."""
    if not socks:
        time.sleep(max(timeout_s, 0.0))
        return []
    try:
        readable, _, _ = select.select(socks, [], [], max(timeout_s, 0.0))
    except InterruptedError:
        return []
    return readable


class StepTimeHistogram:
    """Log-spaced histogram of durations (1 µs .. 10 s, 2 % bins) for percentiles."""

    _LO = 1e-6
    _RATIO = 1.02

    def __init__(self) -> None:
        self._n_bins = int(math.log(1e7) / math.log(self._RATIO)) + 2
        self._counts = [0] * self._n_bins
        self.count = 0
        self.max_s = 0.0
        self.total_s = 0.0

    def add(self, d: float) -> None:
        """Record one duration, s."""
        self.count += 1
        self.total_s += d
        if d > self.max_s:
            self.max_s = d
        k = 0 if d <= self._LO else int(math.log(d / self._LO) / math.log(self._RATIO)) + 1
        self._counts[min(k, self._n_bins - 1)] += 1

    def quantile(self, q: float) -> float:
        """Upper edge of the bin holding quantile ``q`` (0 if empty), s."""
        if self.count == 0:
            return 0.0
        rank = q * self.count
        acc = 0
        for k, c in enumerate(self._counts):
            acc += c
            if acc >= rank:
                return min(self._LO * self._RATIO**k, self.max_s)
        return self.max_s


class _GcWatch:
    """Counts garbage collections and their longest pause while registered."""

    def __init__(self) -> None:
        self.count = 0
        self.max_s = 0.0
        self._t = 0.0

    def _callback(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t = time.perf_counter()
        else:
            self.count += 1
            self.max_s = max(self.max_s, time.perf_counter() - self._t)

    def start(self) -> None:
        gc.callbacks.append(self._callback)

    def stop(self) -> None:
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)


@dataclass(frozen=True)
class LoopStats:
    """How well the host kept real time."""

    vehicles: int
    """Co-hosted vehicles."""
    physics_hz: float
    """Physics rate, Hz (simulation time)."""
    speedup: float
    """Requested simulation speed / real time."""
    steps: int
    """Physics steps taken (each steps every vehicle)."""
    missed_deadlines: int
    """Ticks that started more than one tick period after their scheduled time."""
    resyncs: int
    """Times the schedule was re-anchored after falling far behind."""
    wall_s: float
    """Wall time of the run, s."""
    sim_s: float
    """Simulation time advanced, s."""
    real_time_factor: float
    """sim_s / wall_s (≈ speedup when real time is kept)."""
    step_time_p50_s: float
    """Median wall time of one step of all vehicles (physics + autopilot + I/O), s."""
    step_time_p99_s: float
    """99th percentile of that, s."""
    step_time_max_s: float
    """Maximum of that, s."""
    steps_per_tick: int
    """Physics steps per loop iteration (tick)."""
    missed_deadline_fraction: float
    """missed_deadlines / ticks."""
    tick_time_p99_s: float
    """99th percentile of the wall time of one tick (its steps and the output), s."""
    busy_fraction: float
    """Fraction of wall time spent stepping (the rest waits on sockets)."""
    late_wakeups: int = 0
    """Of :attr:`missed_deadlines`: ticks the loop was waiting for (idle, its previous tick
    done in time) and resumed late — the OS did not run the process in time."""
    late_after_preemption: int = 0
    """Of :attr:`missed_deadlines`: late because an earlier tick of the same late run was
    descheduled in the middle (:attr:`preempted_ticks`) — the OS's doing as well."""
    late_after_overrun: int = 0
    """Of :attr:`missed_deadlines`: late because an earlier tick of the same late run needed
    more CPU time than a period — the process's own deadline misses."""
    overruns: int = 0
    """Ticks whose own wall time exceeded the tick period (whatever the cause)."""
    cpu_overruns: int = 0
    """Ticks whose CPU time exceeded the tick period: the work of a tick did not fit in it."""
    preempted_ticks: int = 0
    """Ticks whose wall time exceeded their CPU time by more than half a period (the
    process was descheduled in the middle of the tick)."""
    start_lateness_p99_s: float = 0.0
    """99th percentile of how late ticks started (0 when on time), s."""
    start_lateness_max_s: float = 0.0
    """Largest start lateness, s."""
    catch_up_ticks_max: int = 0
    """Longest run of consecutive late ticks: how many ticks catching up took."""
    involuntary_switches: int = 0
    """Involuntary context switches of the process during the run (``getrusage``)."""
    gc_collections: int = 0
    """Garbage collections during the run."""
    gc_pause_max_s: float = 0.0
    """Longest garbage collection, s."""

    def as_dict(self) -> dict[str, float | int]:
        """Field name → value."""
        return dict(self.__dict__)


class VehicleHost:
    """Runs vehicles and their endpoints in (scaled) real time.

    Parameters
    ----------
    vehicles
        The vehicles (one physics rate for all).
    endpoints
        Their MAVLink endpoints (may be empty, e.g. to benchmark physics alone).
    clock
        Monotonic clock, s.
    wait
        ``wait(sockets, timeout_s) -> readable`` (default :func:`select_wait`).
    speedup
        Simulation seconds per wall second.
    batched
        Integrate all vehicles with :class:`BatchedDynamics` (they must share one model);
        off by default: on this project's machines the unrolled scalar RK4 is faster up to
        N = 20 (``bench/bench_sim_vehicles.py`` measures both).
    steps_per_tick
        Physics steps run back to back per loop iteration (the I/O rate is the physics
        rate divided by this; 4 at 400 Hz gives 100 Hz, PX4's fastest stream).
    max_lag_s
        Lateness (wall s) beyond which the schedule is re-anchored.
    """

    def __init__(
        self,
        vehicles: Sequence[SimVehicle],
        endpoints: Sequence[MavlinkEndpoint],
        *,
        clock: Callable[[], float],
        wait: Wait = select_wait,
        speedup: float = 1.0,
        batched: bool | None = None,
        steps_per_tick: int = 1,
        max_lag_s: float = 0.5,
    ) -> None:
        if not vehicles:
            raise ValueError("a host needs at least one vehicle")
        if not speedup > 0.0:
            raise ValueError(f"speedup must be > 0, got {speedup}")
        dts = {v.dt_s for v in vehicles}
        if len(dts) != 1:
            raise ValueError(f"all vehicles must share one physics step, got {sorted(dts)}")
        self.vehicles = list(vehicles)
        self.endpoints = list(endpoints)
        self._clock = clock
        self._wait = wait
        self.speedup = speedup
        self.dt_s = dts.pop()
        same_model = len({v.model for v in vehicles}) == 1
        if batched is None:
            batched = False  # measured slower than the unrolled scalar RK4 up to N = 20
        if batched and not same_model:
            raise ValueError("batched stepping needs every vehicle to share one model")
        self._batch = BatchedDynamics(vehicles[0].model) if batched else None
        self._max_lag = max_lag_s
        self._sock_owner: dict[socket.socket, MavlinkEndpoint] = {}
        for ep in self.endpoints:
            for s in ep.sockets():
                self._sock_owner[s] = ep
        self._socks = list(self._sock_owner)
        if steps_per_tick < 1:
            raise ValueError(f"steps_per_tick must be >= 1, got {steps_per_tick}")
        self.steps_per_tick = steps_per_tick
        self.histogram = StepTimeHistogram()
        """Wall time of one physics step of all vehicles."""
        self.tick_histogram = StepTimeHistogram()
        """Wall time of one tick (its physics steps and the endpoints' output)."""
        self.late_histogram = StepTimeHistogram()
        """How late each tick started (0 s when on time)."""
        self.steps = 0
        self.missed_deadlines = 0
        self.resyncs = 0
        self.late_wakeups = 0
        self.late_after_preemption = 0
        self.late_after_overrun = 0
        self.overruns = 0
        self.cpu_overruns = 0
        self.preempted_ticks = 0
        self.catch_up_ticks_max = 0
        self.involuntary_switches = 0
        self.gc_collections = 0
        self.gc_pause_max_s = 0.0
        self._wall_s = 0.0
        self._sim_s = 0.0

    @property
    def batched(self) -> bool:
        """Whether the rigid bodies are integrated together."""
        return self._batch is not None

    def step_all(self) -> None:
        """One physics step of every vehicle (no I/O)."""
        vs = self.vehicles
        if self._batch is None:
            for v in vs:
                v.step()
            return
        cmds = []
        winds = []
        for v in vs:
            c, w = v.prepare_step()
            cmds.append(c)
            winds.append(w)
        x = np.array([v.flat_state for v in vs])
        out = self._batch.step(x, np.array(cmds), np.array(winds), self.dt_s).tolist()
        for v, row in zip(vs, out, strict=True):
            v.finish_step(tuple(row))

    def _poll(self, readable: Sequence[socket.socket]) -> None:
        for s in readable:
            ep = self._sock_owner.get(s)
            if ep is not None:
                ep.poll(s)

    def run(self, should_stop: Callable[[], bool], *, duration_s: float | None = None) -> LoopStats:
        """Run until ``should_stop()`` is true (or ``duration_s`` of simulation time).

        Every tick runs ``steps_per_tick`` physics steps back to back, then sends the
        endpoints' due messages, all built from the state at the end of the tick (so a
        message's time stamp is when it leaves: a client that maps the vehicle's clock onto
        its own from the least-delayed message reads every message's age right; messages
        built after earlier steps of the tick but sent with the last would read up to a tick
        fresher than they are); between ticks the loop waits on the sockets, handling input
        as it arrives. Stream rates keep their average; an interval is rounded to ticks.
        Tick ``j`` is scheduled at ``t0 + j · steps_per_tick · dt / speedup`` and misses its
        deadline when it starts more than one tick period late.
        """
        clock = self._clock
        cpu = time.thread_time
        n = self.steps_per_tick
        period = n * self.dt_s / self.speedup
        half = 0.5 * period
        sim_start = self.vehicles[0].time_s
        gc_watch = _GcWatch()
        nivcsw0 = resource.getrusage(resource.RUSAGE_SELF).ru_nivcsw
        t0 = clock()
        j = 0
        busy = 0.0
        load_window_start = t0
        load_busy = 0.0
        ticks_limit = None if duration_s is None else math.ceil(round(duration_s / self.dt_s) / n)
        hist_step, hist_tick, hist_late = self.histogram, self.tick_histogram, self.late_histogram
        waited = True  # the loop waited (was idle) since the previous tick ended
        run_late = 0
        cause = ""  # what made the current run of late ticks late
        step_all = self.step_all
        eps = self.endpoints
        gc_watch.start()
        try:
            while not should_stop():
                if ticks_limit is not None and j >= ticks_limit:
                    break
                now = clock()
                scheduled = t0 + j * period
                if now < scheduled:
                    self._poll(self._wait(self._socks, scheduled - now))
                    waited = True
                    continue
                late = now - scheduled
                if late > self._max_lag:
                    self.resyncs += 1
                    t0 = now - j * period
                    late = 0.0
                elif late > period:
                    self.missed_deadlines += 1
                    if waited:
                        self.late_wakeups += 1
                        cause = "wakeup"
                    elif cause == "overrun":
                        self.late_after_overrun += 1
                    elif cause == "preempted":
                        self.late_after_preemption += 1
                    else:  # the run of late ticks began with a late wake-up
                        self.late_wakeups += 1
                if late > period:
                    run_late += 1
                    if run_late > self.catch_up_ticks_max:
                        self.catch_up_ticks_max = run_late
                else:
                    run_late = 0
                    cause = ""
                hist_late.add(late)
                if not waited:
                    # Catching up: take the input that arrived during the last tick before the
                    # next one (a late run of ticks must not outrun the setpoints the agents
                    # keep sending, or the offboard-loss timer would expire in simulated time).
                    self._poll(self._wait(self._socks, 0.0))
                waited = False
                start = clock()
                c0 = cpu()
                for _ in range(n):
                    s0 = clock()
                    step_all()
                    hist_step.add(clock() - s0)
                for ep in eps:
                    ep.send_due()
                end = clock()
                d = end - start
                c = cpu() - c0
                if d > period:
                    self.overruns += 1
                if c > period:
                    self.cpu_overruns += 1
                    cause = cause or "overrun"
                if d - c > half:
                    self.preempted_ticks += 1
                    cause = cause or "preempted"
                hist_tick.add(d)
                busy += d
                load_busy += d
                j += 1
                self.steps += n
                if end - load_window_start >= 1.0:
                    permille = int(1000.0 * load_busy / (end - load_window_start))
                    for ep in eps:
                        ep.load_permille = permille
                    load_window_start, load_busy = end, 0.0
        finally:
            gc_watch.stop()
        wall = clock() - t0
        self._wall_s += max(wall, 0.0)
        self._sim_s += self.vehicles[0].time_s - sim_start
        self.involuntary_switches += resource.getrusage(resource.RUSAGE_SELF).ru_nivcsw - nivcsw0
        self.gc_collections += gc_watch.count
        self.gc_pause_max_s = max(self.gc_pause_max_s, gc_watch.max_s)
        return self.stats(busy_s=busy, wall_s=wall)

    def _datagrams_received(self) -> dict[int, int]:
        out: dict[int, int] = {}
        for ep in self.endpoints:
            out.update(ep.datagrams_received)
        for ep in self.endpoints:  # every listening port, read from or not
            for link in ep.links:
                out.setdefault(link.port, 0)
        return out

    def _datagrams_sent(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for ep in self.endpoints:
            for port, n in ep.datagrams_sent.items():
                key = f"udp:{port}"
                out[key] = out.get(key, 0) + n
        return out

    def _pump(self, timeout_s: float) -> None:
        self._poll(self._wait(self._socks, timeout_s))

    def run_ticks(self, participant: TickParticipant, should_stop: Callable[[], bool]) -> LoopStats:
        """Run on the fleet clock (``--clock sim``) until ``should_stop()`` or the clock stops.

        Every VEHICLES phase is one tick: wait until the datagrams the agents sent in the
        previous phase are here (the phase's delivery ledger) and handle them, run
        ``steps_per_tick`` physics steps back to back, send the due messages (as in
        :meth:`run`), acknowledge with the datagrams sent per port.
        """
        from tcpf_core.transport.fleetclock.participant import UdpSource

        n = self.steps_per_tick
        udp = UdpSource(self._datagrams_received, self._pump)
        step_all = self.step_all
        eps = self.endpoints
        sim_start = self.vehicles[0].time_s
        t0 = time.monotonic()
        busy = 0.0
        while True:
            phase = participant.next_phase(should_stop)
            if phase is None:
                break
            if abs(phase.step_ns * 1e-9 - n * self.dt_s) > 1e-9:
                raise ValueError(
                    f"the fleet clock's tick ({phase.step_ns * 1e-6:g} ms) is not "
                    f"{n} physics steps of {self.dt_s * 1e3:g} ms (--steps-per-tick, --physics-hz)"
                )
            participant.wait_delivered(phase, udp=udp)
            start = time.monotonic()
            self._pump(0.0)  # what else is pending (other clients of the vehicles)
            for _ in range(n):
                s0 = time.perf_counter()
                step_all()
                self.histogram.add(time.perf_counter() - s0)
            for ep in eps:
                ep.send_due()
            self.steps += n
            d = time.monotonic() - start
            busy += d
            self.tick_histogram.add(d)
            participant.ack(phase, self._datagrams_sent())
        wall = time.monotonic() - t0
        self._wall_s += wall
        self._sim_s += self.vehicles[0].time_s - sim_start
        return self.stats(busy_s=busy, wall_s=wall)

    def stats(self, *, busy_s: float | None = None, wall_s: float | None = None) -> LoopStats:
        """Statistics of the runs so far."""
        wall = self._wall_s if wall_s is None else wall_s
        h = self.histogram
        busy = self.tick_histogram.total_s if busy_s is None else busy_s
        return LoopStats(
            vehicles=len(self.vehicles),
            physics_hz=1.0 / self.dt_s,
            speedup=self.speedup,
            steps=self.steps,
            missed_deadlines=self.missed_deadlines,
            resyncs=self.resyncs,
            wall_s=wall,
            sim_s=self._sim_s,
            real_time_factor=self._sim_s / wall if wall > 0 else 0.0,
            step_time_p50_s=h.quantile(0.5),
            step_time_p99_s=h.quantile(0.99),
            step_time_max_s=h.max_s,
            steps_per_tick=self.steps_per_tick,
            missed_deadline_fraction=(
                self.missed_deadlines * self.steps_per_tick / self.steps if self.steps else 0.0
            ),
            tick_time_p99_s=self.tick_histogram.quantile(0.99),
            busy_fraction=busy / wall if wall > 0 else 0.0,
            late_wakeups=self.late_wakeups,
            late_after_preemption=self.late_after_preemption,
            late_after_overrun=self.late_after_overrun,
            overruns=self.overruns,
            cpu_overruns=self.cpu_overruns,
            preempted_ticks=self.preempted_ticks,
            start_lateness_p99_s=self.late_histogram.quantile(0.99),
            start_lateness_max_s=self.late_histogram.max_s,
            catch_up_ticks_max=self.catch_up_ticks_max,
            involuntary_switches=self.involuntary_switches,
            gc_collections=self.gc_collections,
            gc_pause_max_s=self.gc_pause_max_s,
        )
