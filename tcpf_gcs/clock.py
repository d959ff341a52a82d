"""Clocks: every loop that waits takes one, so that timing logic is tested deterministically.

A :class:`Clock` gives a monotonic time (for rates, timeouts and latencies) and a wall-clock
time in UTC nanoseconds (mission time 0 is a UTC instant announced by the GCS, so that agents
on different hosts share it). :class:`SystemClock` reads the machine; :class:`SimClock` is
advanced by a harness and derives both from simulation time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

__all__ = ["Clock", "SimClock", "SystemClock"]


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
