"""Real-time hosting of agents: one process, one Zenoh session, one loop, N agents.

:class:`AgentHost` runs one or more :class:`~tcpf_gcs.agent.agent.Agent` in real time on the
wall clock: every agent ticks once per period (``coord_rate_hz``) against a deadline schedule
(``k·period`` from the start, so late ticks do not accumulate drift), all sharing the process's
single :class:`~tcpf_core.transport.zenoh_transport.FleetSession`. It measures its own loop: tick
lateness
(jitter), tick duration and missed periods, for the benchmarks and the flight logs.

One agent per process is what a companion computer runs; co-hosting many in one process is
how a single machine flies a large simulated fleet (one Python callback per received
sample is the cost that matters, and one session per process keeps it down).
"""

from __future__ import annotations

import math
import select
import statistics
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from tcpf_core.clock import Clock, SystemClock
from tcpf_core.scenario import Scenario
from tcpf_gcs.agent.agent import Agent
from tcpf_gcs.agent.flightlog import FlightLog
from tcpf_gcs.agent.link import VehicleLink

if TYPE_CHECKING:
    from tcpf_core.transport.fleetclock.participant import TickParticipant

__all__ = ["AgentHost", "LoopStats", "coord_receive_patterns"]


def coord_receive_patterns(scenario: Scenario, vehicle_ids: list[int]) -> tuple[str, ...]:
    """Zenoh key patterns (relative to ``tcpf/<fleet>/``) an agent process must receive: the
    γ of every in-neighbour of its vehicles over the whole schedule, every vehicle's pace
    profile (``*/pace``, 1 Hz each: what a restarted agent takes up) and operator latch
    (``*/latch``: fleet-wide), nothing else."""
    sources: set[int] = set()
    for v in vehicle_ids:
        sources |= scenario.schedule.in_neighbours[v]
    return (*(f"{j}/coord" for j in sorted(sources)), "*/pace", "*/latch")


@dataclass
class LoopStats:
    """Timing of the host loop (seconds)."""

    ticks: int = 0
    missed: int = 0
    """Periods skipped because a tick started more than a whole period late."""
    lateness_s: list[float] = field(default_factory=list)
    """Start of each tick minus its deadline (a bounded recent window)."""
    duration_s: list[float] = field(default_factory=list)
    """Time spent ticking all agents, per period (a bounded recent window)."""
    window: int = 20_000

    def record(self, late: float, busy: float) -> None:
        self.ticks += 1
        self.lateness_s.append(late)
        self.duration_s.append(busy)
        if len(self.lateness_s) > self.window:
            del self.lateness_s[: self.window // 2]
            del self.duration_s[: self.window // 2]

    def percentile(self, values: list[float], q: float) -> float:
        """The ``q``-quantile (0..1) of ``values`` (NaN when empty)."""
        if not values:
            return math.nan
        s = sorted(values)
        return s[min(len(s) - 1, int(q * len(s)))]

    def summary(self) -> dict[str, float]:
        """p50/p99/max lateness and duration, in ms, and counts."""
        return {
            "ticks": self.ticks,
            "missed_periods": self.missed,
            "lateness_p50_ms": 1e3 * self.percentile(self.lateness_s, 0.5),
            "lateness_p99_ms": 1e3 * self.percentile(self.lateness_s, 0.99),
            "lateness_max_ms": 1e3 * max(self.lateness_s, default=math.nan),
            "tick_p50_ms": 1e3 * self.percentile(self.duration_s, 0.5),
            "tick_p99_ms": 1e3 * self.percentile(self.duration_s, 0.99),
            "tick_mean_ms": 1e3 * statistics.fmean(self.duration_s)
            if self.duration_s
            else math.nan,
        }


class AgentHost:
    """Agents of one process, ticked in real time.

    Parameters
    ----------
    scenario
        The mission.
    links
        One :class:`VehicleLink` per hosted vehicle id.
    transport
        The process's session (a FleetSession), shared by the agents.
    clock
        Real-time clock (injected for tests).
    log_dir
        Where to write ``<log_dir>/<vehicle id>/`` flight logs (``None``: no logs).
    """

    def __init__(
        self,
        scenario: Scenario,
        links: dict[int, VehicleLink],
        transport: object,
        *,
        clock: Clock | None = None,
        log_dir: Path | None = None,
    ) -> None:
        self.scenario = scenario
        self.transport = transport
        self.clock = clock if clock is not None else SystemClock()
        self.period_s = 1.0 / scenario.agent.coord_rate_hz
        self.agents: dict[int, Agent] = {}
        for vid, link in links.items():
            log = FlightLog(log_dir / str(vid)) if log_dir is not None else None
            self.agents[vid] = Agent(scenario, vid, link, transport, self.clock, log=log)
        self.stats = LoopStats()
        self.clock_work = {"deliver_s": 0.0, "ticks_s": 0.0}
        """On the fleet clock: wall time spent handing samples over (VEHICLES phases) and
        ticking the agents (AGENTS phases)."""
        self._stop = threading.Event()

    def stop(self) -> None:
        """Ask :meth:`run` to return after the current period (thread- and signal-safe)."""
        self._stop.set()

    def stopping(self) -> bool:
        """Whether :meth:`stop` was called."""
        return self._stop.is_set()

    def run(self, duration_s: float | None = None) -> LoopStats:
        """Tick every agent once per period until :meth:`stop` (or ``duration_s``)."""
        clock = self.clock
        start = clock.monotonic()
        k = 0
        agents = list(self.agents.values())
        while not self._stop.is_set():
            deadline = start + k * self.period_s
            if duration_s is not None and deadline - start >= duration_s:
                break
            clock.sleep_until(deadline)
            t0 = clock.monotonic()
            for a in agents:
                a.tick()
            t1 = clock.monotonic()
            self.stats.record(t0 - deadline, t1 - t0)
            k += 1
            behind = math.floor((t1 - start) / self.period_s) - k
            if behind > 0:  # skip whole periods rather than bursting to catch up
                self.stats.missed += behind
                k += behind
        return self.stats

    def run_ticks(self, participant: TickParticipant, should_stop: Callable[[], bool]) -> LoopStats:
        """Run on the fleet clock (``--clock sim``) until ``should_stop()`` or the clock stops.

        The host's :attr:`clock` must be the participant's :class:`TickClock`. In every
        AGENTS phase, at its fleet time, the agents take their vehicles' datagrams and the
        ground stations' commands of the VEHICLES phase before it, and the Zenoh samples their
        peers published in the AGENTS phase before that (held by the session, handed over as
        the ledger counts them, in a fixed order); then every agent ticks once — the same
        :meth:`Agent.tick` as on the wall clock.
        """
        from tcpf_core.transport.fleetclock.participant import UdpSource
        from tcpf_core.transport.fleetclock.protocol import PhaseKind

        agents = list(self.agents.values())
        links = [a.link for a in agents]
        clock = self.clock
        socks = [link.fileno() for link in links if hasattr(link, "fileno")]

        def received() -> dict[int, int]:
            out: dict[int, int] = {}
            for link in links:
                out.update(link.datagram_counts()[0])
            return out

        def sent() -> dict[str, int]:
            out: dict[str, int] = {}
            for link in links:
                for port, n in link.datagram_counts()[1].items():
                    key = f"udp:{port}"
                    out[key] = out.get(key, 0) + n
            return out

        def pump(timeout_s: float) -> None:
            if socks:
                select.select(socks, [], [], max(timeout_s, 0.0))
            now = clock.monotonic()
            for link in links:
                link.poll(now)

        udp = UdpSource(received, pump)
        everything = lambda _key: True  # noqa: E731
        work = self.clock_work
        while True:
            phase = participant.next_phase(should_stop)
            if phase is None:
                break
            assert phase.kind is PhaseKind.AGENTS
            participant.wait_delivered(phase, zenoh=everything, udp=udp)
            t0 = time.perf_counter()
            participant.deliver(phase)
            t1 = time.perf_counter()
            for a in agents:
                a.tick()
            busy = time.perf_counter() - t1
            work["deliver_s"] += t1 - t0
            work["ticks_s"] += busy
            self.stats.record(0.0, busy)
            participant.ack(phase, sent())
        return self.stats

    def close(self) -> None:
        """Close every agent (logs, summaries) and its link.

        Each summary also gets the drop counters of what the agent received: ``mavlink``, its
        link's :class:`~tcpf_gcs.agent.mavlink_link.MavlinkCounters`, and ``transport``, the
        :class:`~tcpf_core.transport.zenoh_transport.TransportCounters` of the process's session
        (shared
        by co-hosted agents), when the link and the transport keep them.
        """
        counters = getattr(self.transport, "counters", None)
        transport = asdict(counters()) if callable(counters) else None
        for a in self.agents.values():
            extra: dict[str, object] = {"loop": self.stats.summary()}
            mavlink = getattr(a.link, "counters", None)
            if hasattr(mavlink, "as_dict"):
                extra["mavlink"] = mavlink.as_dict()
            if transport is not None:
                extra["transport"] = transport
            a.close(extra)
            a.link.close()
