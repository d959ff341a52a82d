"""The optimised vehicle step flies exactly the flight of the reference implementation.

``sim_reference`` holds the ``SimVehicle`` code as it was before the hot paths were optimised.
Both vehicles fly the same scripted flight — takeoff, hold, offboard position, velocity and
acceleration, attitude and body-rate setpoints, a parameter change, the offboard-loss
failsafe, RTL and landing to auto-disarm — in steady wind with a gust and Dryden turbulence;
after every physics step their states, rotor commands and mode logic must agree to 1e-9
(relative to the magnitude, absolute below 1).
"""

from __future__ import annotations

import math

from sim_reference.vehicle import SimVehicle as ReferenceVehicle

from sim_vehicles.dynamics import model_constants, step_flat
from sim_vehicles.px4 import FlightMode
from sim_vehicles.vehicle import SimVehicle
from tcpf_core.setpoints import AttitudeTarget, PositionTarget
from tcpf_core.vehicle_model import Gust, QuadrotorParams, TurbulenceParams, WindParams

TOL = 1e-9

WIND = WindParams(
    steady_enu_m_s=(3.0, 1.0, 0.0),
    gusts=(Gust(start_s=9.0, duration_s=2.0, peak_enu_m_s=(2.0, -1.0, 0.5)),),
    turbulence=TurbulenceParams(intensity_m_s=1.0, length_scale_m=50.0),
    seed=7,
)


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= TOL * max(1.0, abs(a), abs(b)) or (a != a and b != b)


def _assert_same(new: SimVehicle, ref: ReferenceVehicle, what: str) -> None:
    xs, xr = new.flat_state, ref.flat_state
    bad = [i for i in range(17) if not _close(xs[i], xr[i])]
    assert not bad, f"{what}: state {bad} differs: {[(xs[i], xr[i]) for i in bad]}"
    a, b = new.autopilot, ref.autopilot
    assert all(
        _close(u, v) for u, v in zip(a.rotor_commands_rad_s, b.rotor_commands_rad_s, strict=True)
    )
    assert (int(a.mode), a.armed, a.landed, a.in_failsafe, int(a.takeoff_state)) == (
        int(b.mode),
        b.armed,
        b.landed,
        b.in_failsafe,
        int(b.takeoff_state),
    ), what


def _fly(vehicles: tuple[SimVehicle, ReferenceVehicle], seconds: float, what: str, sp=None):
    new, ref = vehicles
    for k in range(round(seconds / new.dt_s)):
        if sp is not None and k % 8 == 0:  # setpoints at 50 Hz
            assert new.submit_setpoint(sp).value == ref.submit_setpoint(sp).value
        new.step()
        ref.step()
        _assert_same(new, ref, f"{what}, step {k}")


def test_optimised_vehicle_flies_the_reference_flight() -> None:
    kw = {"wind": WIND, "param_overrides": {"COM_OF_LOSS_T": 0.5, "RTL_RETURN_ALT": 4.0}}
    vs = (SimVehicle(2, **kw), ReferenceVehicle(2, **kw))
    new, ref = vs
    for v in vs:
        assert v.arm() == 0 and v.takeoff() == 0
    _fly(vs, 7.0, "takeoff")
    assert new.autopilot.mode is FlightMode.AUTO_LOITER
    position = PositionTarget(position_ned_m=(4.0, -2.0, -3.5), yaw_rad=0.6)
    for v in vs:
        v.submit_setpoint(position)
        assert v.set_mode(FlightMode.OFFBOARD) == 0
    _fly(vs, 3.0, "offboard position", position)
    velocity = PositionTarget(
        velocity_ned_m_s=(1.5, 1.0, -0.2), accel_ned_m_s2=(0.2, 0.0, 0.0), yaw_rate_rad_s=0.3
    )
    _fly(vs, 2.0, "offboard velocity", velocity)
    for v in vs:
        v.set_param("MPC_XY_P", 1.2)  # gains refreshed mid-flight
    tilt = AttitudeTarget(thrust=0.53, q_wxyz=(math.cos(0.05), math.sin(0.05), 0.0, 0.0))
    _fly(vs, 0.8, "offboard attitude", tilt)
    rates = AttitudeTarget(thrust=0.55, body_rates_rad_s=(0.0, -0.3, 0.2))
    _fly(vs, 0.4, "offboard rates", rates)
    _fly(vs, 1.5, "offboard loss")  # no setpoints: failsafe to hold
    assert new.autopilot.in_failsafe and new.autopilot.mode is FlightMode.AUTO_LOITER
    for v in vs:
        assert v.return_to_launch() == 0
    _fly(vs, 25.0, "return and land")
    assert not new.autopilot.armed  # landed and auto-disarmed
    s, r = new.telemetry(), ref.telemetry()
    assert _close(s.battery.consumed_mah, r.battery.consumed_mah)
    assert s.landed_state == r.landed_state


def test_optimised_rk4_step_matches_the_reference_on_random_states() -> None:
    import random

    from sim_reference.dynamics import model_constants as ref_constants
    from sim_reference.dynamics import step_flat as ref_step_flat

    rng = random.Random(4)
    p = QuadrotorParams()
    c, cr = model_constants(p), ref_constants(p)
    for _ in range(300):
        q = [rng.gauss(0.0, 1.0) for _ in range(4)]
        n = math.sqrt(sum(v * v for v in q))
        x = (
            *(rng.uniform(-50.0, 50.0) for _ in range(2)),
            rng.uniform(-50.0, 0.01),
            *(rng.uniform(-10.0, 10.0) for _ in range(3)),
            *(v / n for v in q),
            *(rng.uniform(-5.0, 5.0) for _ in range(3)),
            *(rng.uniform(0.0, 1100.0) for _ in range(4)),
        )
        cmd = tuple(rng.uniform(-100.0, 1300.0) for _ in range(4))
        wind = tuple(rng.uniform(-8.0, 8.0) for _ in range(3))
        a = step_flat(x, cmd, wind, 0.0025, c)
        b = ref_step_flat(x, cmd, wind, 0.0025, cr)
        assert all(_close(u, v) for u, v in zip(a, b, strict=True)), (x, cmd, wind)
