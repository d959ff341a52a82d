"""Clocks: every loop that waits takes one, so that timing logic is tested deterministically.

A :class:`Clock` gives a monotonic time (for rates, timeouts and latencies) and a wall-clock
time in UTC nanoseconds (mission time 0 is a UTC instant announced by the GCS, so that agents
on different hosts share it). :class:`SystemClock` reads the machine; :class:`SimClock` is
advanced by a harness and derives both from simulation time.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

__all__ = ["Clock", "SimClock", "SystemClock", "WaitClock"]


class Clock(Protocol):
    """Monotonic seconds and UTC nanoseconds."""

    def monotonic(self) -> float:
        """Seconds from an arbitrary origin; never goes backwards."""
        ...

    def wall_ns(self) -> int:
        """UTC time, ns since 1970."""
        ...

    def sleep_until(self, t_monotonic_s: float) -> None:
        """Wait until :meth:`monotonic` reaches ``t_monotonic_s``."""
        ...


class WaitClock(Clock, Protocol):
    """A clock a sequencer waits on: on the wall clock waiting is sleeping between polls; on
    the fleet clock (:class:`~tcpf_core.transport.fleetclock.participant.ParticipantClock`) it is
    taking
    part in the ticks; in the lockstep harness it is stepping the fleet."""

    def wait_until(self, done: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
        """Let time pass until ``done()`` is true (True) or ``timeout_s`` of this clock has
        passed (False); ``done`` is called at least once, then every ``poll_s`` or tick."""
        ...

    def sleep(self, duration_s: float) -> None:
        """Let ``duration_s`` of this clock pass."""
        ...


class SystemClock:
    """The machine's clocks (``time.monotonic``, ``time.time_ns``)."""

    def monotonic(self) -> float:
        return time.monotonic()

    def wall_ns(self) -> int:
        return time.time_ns()

    def sleep_until(self, t_monotonic_s: float) -> None:
        delay = t_monotonic_s - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)

    def wait_until(self, done: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
        deadline = time.monotonic() + timeout_s
        while not done():
            left = deadline - time.monotonic()
            if left <= 0.0:
                return False
            time.sleep(min(poll_s, left))
        return True

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0.0:
            time.sleep(duration_s)


@dataclass
class SimClock:
    """Simulation time, advanced by its harness; the wall clock is ``epoch_ns`` + sim time."""

    t_s: float = 0.0
    """Simulation time, s."""
    epoch_ns: int = 1_800_000_000_000_000_000
    """UTC instant of simulation time 0, ns (a fixed date: runs are reproducible)."""

    def monotonic(self) -> float:
        return self.t_s

    def wall_ns(self) -> int:
        return self.epoch_ns + round(self.t_s * 1e9)

    def sleep_until(self, t_monotonic_s: float) -> None:
        if t_monotonic_s > self.t_s:
            self.t_s = t_monotonic_s

    def to_sim_s(self, wall_ns: int) -> float:
        """The simulation time of a UTC instant."""
        return (wall_ns - self.epoch_ns) / 1e9
