"""A LiPo battery drained by the rotors: the numbers BATTERY_STATUS and SYS_STATUS report.

Current = avionics current + (while armed) ``battery_hover_current_a · (T / m g)^1.5`` (the
momentum-theory scaling of induced power with thrust ``T``). The open-circuit cell voltage
falls linearly from 4.2 V (full) to 3.5 V (empty) with the state of charge; the pack
voltage sags by ``I · battery_resistance_ohm``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tcpf_core.vehicle_model import QuadrotorParams

__all__ = ["Battery", "BatteryState"]

CELL_FULL_V = 4.2
"""Open-circuit voltage of a full cell, V."""
CELL_EMPTY_V = 3.5
"""Open-circuit voltage of an empty cell, V."""


@dataclass(frozen=True, slots=True)
class BatteryState:
    """A battery reading."""

    remaining: float
    """State of charge in [0, 1]."""
    voltage_v: float
    """Pack voltage under load, V."""
    current_a: float
    """Current drawn, A."""
    consumed_mah: float
    """Charge drawn since boot, mAh."""
    time_remaining_s: float
    """Time to empty at the present current, s."""
    cells: int
    """Series cells."""


class Battery:
    """State of charge integrated over the simulation."""

    def __init__(self, params: QuadrotorParams) -> None:
        self._p = params
        self._consumed_mah = 0.0
        self._current_a = params.battery_avionics_current_a

    def step(self, dt_s: float, thrust_to_weight: float, armed: bool) -> None:
        """Drain the battery over ``dt_s`` at the given thrust (fraction of the weight)."""
        p = self._p
        current = p.battery_avionics_current_a
        if armed and thrust_to_weight > 0.0:
            current += p.battery_hover_current_a * thrust_to_weight * math.sqrt(thrust_to_weight)
        self._current_a = current
        self._consumed_mah = min(self._consumed_mah + current * dt_s / 3.6, p.battery_capacity_mah)

    @property
    def remaining(self) -> float:
        """State of charge in [0, 1]."""
        return max(0.0, 1.0 - self._consumed_mah / self._p.battery_capacity_mah)

    @property
    def state(self) -> BatteryState:
        """The current reading."""
        p = self._p
        remaining = max(0.0, 1.0 - self._consumed_mah / p.battery_capacity_mah)
        ocv = p.battery_cells * (CELL_EMPTY_V + (CELL_FULL_V - CELL_EMPTY_V) * remaining)
        current = self._current_a
        left_mah = p.battery_capacity_mah - self._consumed_mah
        return BatteryState(
            remaining=remaining,
            voltage_v=max(ocv - current * p.battery_resistance_ohm, 0.0),
            current_a=current,
            consumed_mah=self._consumed_mah,
            time_remaining_s=left_mah * 3.6 / current if current > 0.0 else float("inf"),
            cells=p.battery_cells,
        )
