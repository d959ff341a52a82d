"""What a ground station knows of the fleet: the latest telemetry and the events, by vehicle.

A :class:`FleetView` registers on a :class:`~tcpf_core.transport.zenoh_transport.FleetSession` (or
any
transport with the same ``on``/``alive`` methods) and keeps, per vehicle, the newest
:class:`~tcpf_core.transport.wire.Telemetry` with its receive time, and every
:class:`~tcpf_core.transport.wire.Event` (optionally appended to a CSV file). Handlers run on
transport
threads; readers take a consistent snapshot under a lock.
"""

from __future__ import annotations

import csv
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from tcpf_core.transport.wire import Event, Latch, Telemetry

__all__ = ["EventRecord", "FleetView", "VehicleSnapshot"]


@dataclass(frozen=True)
class VehicleSnapshot:
    """The newest telemetry of one vehicle."""

    vehicle_id: int
    telemetry: Telemetry
    received_s: float
    """Receive time (the view's clock), s."""
    mission_time_s: float
    """The agent's mission time when it sent it (NaN before the mission)."""


@dataclass(frozen=True)
class EventRecord:
    """One event from an agent or a ground station."""

    received_s: float
    sender_id: int
    mission_time_s: float
    level: int
    text: str


class FleetView:
    """Latest telemetry per vehicle and all events, fed by a session's handlers.

    Parameters
    ----------
    session
        A FleetSession (``on``, ``alive``).
    clock
        The view's clock (the fleet's): it stamps what arrives and measures ages.
    events_csv
        If given, every event is appended there (``received_s,sender,mission_time_s,level,text``).
    """

    def __init__(
        self, session: Any, clock: Callable[[], float], events_csv: Path | None = None
    ) -> None:
        self._session = session
        self._clock = clock
        self._lock = threading.Lock()
        self._latest: dict[int, VehicleSnapshot] = {}
        self.events: list[EventRecord] = []
        self._csv_file: TextIO | None = None
        self._csv: Any = None
        if events_csv is not None:
            events_csv.parent.mkdir(parents=True, exist_ok=True)
            new = not events_csv.exists()
            self._csv_file = events_csv.open("a", newline="", encoding="utf-8")
            self._csv = csv.writer(self._csv_file)
            if new:
                self._csv.writerow(["received_s", "sender", "mission_time_s", "level", "text"])
        self._latch: Latch | None = None
        session.on(Telemetry, self._on_telemetry)
        session.on(Event, self._on_event)
        session.on(Latch, self._on_latch)

    def _on_telemetry(self, rx: Any) -> None:
        h = rx.header
        snap = VehicleSnapshot(h.sender_id, rx.body, self._clock(), h.mission_time_s)
        with self._lock:
            self._latest[h.sender_id] = snap

    def _on_latch(self, rx: Any) -> None:
        latch = rx.body
        with self._lock:
            if self._latch is None or latch.since_utc_ns > self._latch.since_utc_ns:
                self._latch = latch

    def latch(self) -> Latch | None:
        """The newest operator latch the agents published (set or released; None: none
        heard). Whether one is set *now* is in every vehicle's telemetry (``latch``)."""
        with self._lock:
            return self._latch

    def latched(self) -> dict[int, int]:
        """``{vehicle: operator command code}`` of the vehicles whose telemetry says the
        operator latch is set."""
        with self._lock:
            return {v: s.telemetry.latch for v, s in self._latest.items() if s.telemetry.latch}

    def _on_event(self, rx: Any) -> None:
        h = rx.header
        self._append(
            EventRecord(
                self._clock(), h.sender_id, h.mission_time_s, int(rx.body.level), rx.body.text
            )
        )

    def _append(self, rec: EventRecord) -> None:
        with self._lock:
            self.events.append(rec)
            if self._csv is not None:
                self._csv.writerow(
                    [rec.received_s, rec.sender_id, rec.mission_time_s, rec.level, rec.text]
                )
                self._csv_file.flush()  # type: ignore[union-attr]

    def record(self, level: int, text: str, sender_id: int = 0) -> None:
        """Record a ground-station event of this process (also written to the CSV)."""
        self._append(EventRecord(self._clock(), sender_id, math.nan, int(level), text))

    def snapshot(self) -> dict[int, VehicleSnapshot]:
        """The newest telemetry of every vehicle heard from."""
        with self._lock:
            return dict(self._latest)

    def get(self, vehicle_id: int) -> VehicleSnapshot | None:
        """The newest telemetry of one vehicle."""
        with self._lock:
            return self._latest.get(vehicle_id)

    def now_s(self) -> float:
        """The view's clock now (the clock that stamps ``received_s``)."""
        return self._clock()

    def age_s(self, vehicle_id: int) -> float:
        """Seconds since that vehicle's last telemetry (inf if never)."""
        snap = self.get(vehicle_id)
        return math.inf if snap is None else self._clock() - snap.received_s

    def close(self) -> None:
        """Stop writing the events file."""
        if self._csv_file is not None:
            self._csv_file.close()
            self._csv_file = None
            self._csv = None
