"""The real-time loop's schedule against an injected clock: catching up keeps reading input."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

from sim_vehicles.runner import VehicleHost

DT_S = 0.0025
STEPS_PER_TICK = 4
PERIOD_S = DT_S * STEPS_PER_TICK
STALL_AT_STEP, STALL_S = 40, 0.3


class FakeClock:
    """Wall time that moves only when the loop waits, or when the process is 'descheduled'."""

    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s

    def wait(self, socks: Sequence[object], timeout_s: float) -> Sequence[object]:
        self.t_s += max(timeout_s, 0.0)
        return list(socks)  # input is always waiting


class FakeVehicle:
    """What the host needs of a vehicle; one step stalls the process for STALL_S."""

    model = "fake"
    dt_s = DT_S

    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock
        self.time_s = 0.0
        self.steps = 0

    def step(self) -> None:
        self.steps += 1
        self.time_s = self.steps * DT_S
        if self.steps == STALL_AT_STEP:
            self.clock.t_s += STALL_S


class FakeEndpoint:
    """Records the simulated time at which its socket was read."""

    def __init__(self, vehicle: FakeVehicle) -> None:
        self.vehicle = vehicle
        self.sock = object()
        self.polled_at_sim_s: list[float] = []
        self.load_permille = 0

    def sockets(self) -> list[object]:
        return [self.sock]

    def poll(self, _sock: object) -> None:
        self.polled_at_sim_s.append(self.vehicle.time_s)

    def send_due(self, flush: bool = True) -> None:
        pass

    def flush(self) -> None:
        pass


def test_a_late_loop_reads_its_sockets_between_catch_up_ticks() -> None:
    clock = FakeClock()
    vehicle = FakeVehicle(clock)
    ep = FakeEndpoint(vehicle)
    host = VehicleHost(
        [vehicle],  # type: ignore[list-item]
        [ep],  # type: ignore[list-item]
        clock=clock,
        wait=clock.wait,
        steps_per_tick=STEPS_PER_TICK,
        max_lag_s=0.5,
    )
    stats = host.run(lambda: False, duration_s=1.0)
    late_ticks = round(STALL_S / PERIOD_S)
    assert stats.missed_deadlines >= late_ticks - 2, stats
    assert host.catch_up_ticks_max >= late_ticks - 2
    # Input was read before every tick, on time or catching up: no simulated gap between two
    # reads is longer than one tick (without the reads, the catch-up would be a 0.3 s gap in
    # which no setpoint arrives, and the vehicle's offboard-loss timer runs on simulated time).
    polls = ep.polled_at_sim_s
    gaps = [b - a for a, b in itertools.pairwise(polls)]
    assert max(gaps) <= PERIOD_S + 1e-9, max(gaps)
    assert vehicle.time_s >= 1.0 - 1e-9
