"""An independent client: MAVSDK 4.x (asyncio API) flies a tcpf-sim-vehicle as it would PX4 SITL.

MAVSDK binds ``udpin://127.0.0.1:<14540 + offset + i>``, the vehicle's default remote on
the offboard/API link, exactly as ``udpin://0.0.0.0:14540`` for PX4 SITL (loopback works,
so nothing listens beyond 127.0.0.1).
"""

from __future__ import annotations

import asyncio
import math

import pytest
from sim_process import random_plan

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import (  # noqa: E402
    OffboardAsync,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402


async def _first(gen, predicate, timeout_s: float):
    async def run():
        async for item in gen:
            if predicate(item):
                return item
        raise AssertionError("stream ended")

    return await asyncio.wait_for(run(), timeout_s)


async def _fly(port: int) -> dict[str, object]:
    seen: dict[str, object] = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(timeout_s=15.0)
        assert system is not None
        seen["sysid"] = await system.get_system_id()
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

        health = await _first(
            tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok, 20
        )
        seen["armable"] = health.is_armable
        seen["home"] = await tel.home()
        await act.set_takeoff_altitude(3.0)
        seen["takeoff_alt"] = await act.get_takeoff_altitude()

        await act.arm()
        await _first(tel.subscribe_armed(), bool, 10)
        await act.takeoff()
        await _first(tel.subscribe_in_air(), bool, 20)
        await _first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 2.85, 30)
        await _first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.HOLD, 20)

        # Offboard: a setpoint first, then start (MAVSDK then streams it at 20 Hz).
        await off.set_position_ned(PositionNedYaw(6.0, -3.0, -4.0, 0.0))
        await off.start()
        await _first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.OFFBOARD, 10)
        pv = await _first(
            tel.subscribe_position_velocity_ned(),
            lambda x: (
                math.dist(
                    (x.position.north_m, x.position.east_m, x.position.down_m), (6.0, -3.0, -4.0)
                )
                < 0.15
            ),
            30,
        )
        seen["position_reached"] = pv.position
        await off.set_velocity_ned(VelocityNedYaw(0.0, 2.0, 0.0, 0.0))
        pv = await _first(
            tel.subscribe_position_velocity_ned(),
            lambda x: abs(x.velocity.east_m_s - 2.0) < 0.1 and x.position.east_m > 1.0,
            20,
        )
        seen["velocity"] = pv.velocity
        await off.stop()
        await _first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.HOLD, 10)

        await act.land()
        await _first(tel.subscribe_in_air(), lambda a: not a, 60)
        await _first(tel.subscribe_armed(), lambda a: not a, 20)
        seen["landed"] = await tel.position()
    return seen


def test_mavsdk_flies_it_like_px4_sitl(start_sim) -> None:
    plan = random_plan(1)
    # COM_OF_LOSS_T = 4.5 s (1.5 s of wall time at 3x): MAVSDK's 20 Hz setpoint thread must
    # not trip the offboard failsafe when this shared machine stalls it (the failsafe itself
    # is tested elsewhere).
    proc = start_sim(
        "--instance",
        "0",
        "--port-offset",
        str(plan.offset),
        "--speedup",
        "3",
        "--param",
        "COM_OF_LOSS_T=4.5",
    )
    seen = asyncio.run(asyncio.wait_for(_fly(proc.ports.offboard_remote), 180))
    assert seen["sysid"] == 1
    assert seen["armable"] is True
    assert seen["takeoff_alt"] == pytest.approx(3.0)
    assert seen["home"].absolute_altitude_m == pytest.approx(488.0, abs=0.01)
    assert seen["velocity"].north_m_s == pytest.approx(0.0, abs=0.2)
    assert seen["landed"].relative_altitude_m == pytest.approx(0.0, abs=0.05)
    assert proc.stop() == 0
    counters = proc.stats()[1]
    assert counters["commands"] > 0 and counters["handler_errors"] == 0
