"""The autopilot through the direct API of SimVehicle (no sockets): modes, control, failsafes."""

from __future__ import annotations

import math

import pytest

from sim_vehicles.autopilot import SetpointResult, TakeoffState
from sim_vehicles.parameters import ParamSetResult
from sim_vehicles.px4 import FlightMode, LandedState, MavResult, custom_mode, decode_custom_mode
from sim_vehicles.rotations import quat_from_euler, quat_to_euler
from sim_vehicles.vehicle import PX4_SITL_HOME, SimVehicle, spawn_point_enu
from tcpf_core.frames import Geodetic, LocalProjection
from tcpf_core.scenario import loads_scenario
from tcpf_core.setpoints import AttitudeTarget, PositionTarget
from tcpf_core.vehicle_model import QuadrotorParams, WindParams

HOVER = (0.0, 0.0, -10.0)


def hovering(**kwargs) -> SimVehicle:
    v = SimVehicle(1, **kwargs)
    v.reset_hovering(HOVER)
    return v


def stream(v: SimVehicle, sp, seconds: float, every_steps: int = 8, probe=None) -> None:
    """Fly ``seconds`` with ``sp`` re-sent every ``every_steps`` steps (50 Hz at 400 Hz)."""
    for k in range(round(seconds / v.dt_s)):
        if k % every_steps == 0:
            value = sp(v.time_s) if callable(sp) else sp
            assert v.submit_setpoint(value) is SetpointResult.ACCEPTED
        v.step()
        if probe is not None:
            probe(v)


def test_px4_custom_mode_encoding() -> None:
    assert FlightMode.OFFBOARD == 6 << 16
    assert FlightMode.POSCTL == 3 << 16
    assert FlightMode.AUTO_TAKEOFF == 4 << 16 | 2 << 24
    assert FlightMode.AUTO_LOITER == 4 << 16 | 3 << 24
    assert FlightMode.AUTO_RTL == 4 << 16 | 5 << 24
    assert FlightMode.AUTO_LAND == 4 << 16 | 6 << 24
    assert decode_custom_mode(custom_mode(4, 6)) == (4, 6)
    assert FlightMode.from_main_sub(4, 3) is FlightMode.AUTO_LOITER
    assert FlightMode.from_main_sub(4, 4) is None  # AUTO.MISSION is not implemented


def test_hover_holds_position_without_wind() -> None:
    v = hovering()
    worst = 0.0
    for _ in range(round(20.0 / v.dt_s)):
        v.step()
        worst = max(worst, math.dist(v.state.position_ned_m, HOVER))
    assert worst < 0.02  # the requirement is 0.1 m
    assert v.telemetry().landed_state is LandedState.IN_AIR


def test_hover_in_steady_wind_leans_into_it_and_holds() -> None:
    v = hovering(wind=WindParams(steady_enu_m_s=(6.0, 0.0, 0.0)))  # towards the east
    v.run_for(15.0)
    roll, _, _ = quat_to_euler(v.state.q_wxyz)
    assert roll < -0.03  # the air pushes east: lean west (negative roll)
    assert math.dist(v.state.position_ned_m, HOVER) < 0.1


def test_reset_hovering_starts_without_transient() -> None:
    v = hovering()
    a = v.autopilot
    assert a.armed and not a.landed and a.takeoff_state is TakeoffState.FLIGHT
    assert v.telemetry().flight_mode is FlightMode.AUTO_LOITER
    v.run_for(2.0)
    assert math.dist(v.state.position_ned_m, HOVER) < 2e-3


def test_takeoff_hold_land_and_auto_disarm() -> None:
    v = SimVehicle(1)
    assert v.arm() is MavResult.ACCEPTED
    assert v.takeoff() is MavResult.ACCEPTED
    states = set()
    lowest = 0.0

    def probe(s):
        nonlocal lowest
        states.add(s.telemetry().landed_state)
        lowest = max(lowest, s.state.position_ned_m[2])

    for _ in range(round(15.0 / v.dt_s)):
        v.step()
        probe(v)
    t = v.telemetry()
    assert t.flight_mode is FlightMode.AUTO_LOITER
    assert t.relative_alt_m == pytest.approx(2.5, abs=0.1)
    assert {LandedState.ON_GROUND, LandedState.TAKEOFF, LandedState.IN_AIR} <= states
    assert v.land() is MavResult.ACCEPTED
    for _ in range(round(15.0 / v.dt_s)):
        v.step()
        probe(v)
        if not v.autopilot.armed:
            break
    t = v.telemetry()
    assert not t.armed and t.landed_state is LandedState.ON_GROUND
    assert t.flight_mode is FlightMode.AUTO_LOITER  # LAND reverts to Hold on disarm
    assert lowest == 0.0  # never below the ground
    events = [text for _, text in v.drain_events()]
    assert "Landing detected" in events and "Disarmed by auto disarm after landing" in events


def test_takeoff_altitude_parameter_changes_behaviour() -> None:
    v = SimVehicle(1)
    assert v.set_param("MIS_TAKEOFF_ALT", 6.0) is ParamSetResult.OK
    v.arm()
    v.takeoff()
    v.run_for(16.0)
    assert v.telemetry().relative_alt_m == pytest.approx(6.0, abs=0.1)


def test_takeoff_to_an_amsl_altitude() -> None:
    v = SimVehicle(1)
    v.arm()
    v.takeoff(altitude_amsl_m=PX4_SITL_HOME.alt_m + 4.0)
    v.run_for(14.0)
    assert v.telemetry().global_position.alt_m == pytest.approx(PX4_SITL_HOME.alt_m + 4.0, abs=0.1)


def test_position_step_response() -> None:
    v = hovering()
    target = (2.0, 0.0, -10.0)
    v.submit_setpoint(PositionTarget(position_ned_m=target, yaw_rad=0.0))
    assert v.set_mode(FlightMode.OFFBOARD) is MavResult.ACCEPTED
    xs = []
    stream(
        v,
        PositionTarget(position_ned_m=target, yaw_rad=0.0),
        8.0,
        probe=lambda s: xs.append(s.state.position_ned_m[0]),
    )
    dt = v.dt_s
    assert (max(xs) - 2.0) / 2.0 < 0.10  # overshoot
    t90 = next(k for k, x in enumerate(xs) if x > 1.8) * dt
    assert t90 < 2.0
    settled = max(k for k, x in enumerate(xs) if abs(x - 2.0) > 0.04) * dt
    assert settled < 4.0
    assert math.dist(v.state.position_ned_m, target) < 0.01


def test_velocity_step_response() -> None:
    v = hovering()
    sp = PositionTarget(velocity_ned_m_s=(3.0, 0.0, 0.0), yaw_rad=0.0)
    v.submit_setpoint(sp)
    v.set_mode(FlightMode.OFFBOARD)
    stream(v, sp, 3.0)
    vel = v.state.velocity_ned_m_s
    assert vel[0] == pytest.approx(3.0, abs=0.15)
    stream(v, sp, 3.0)
    assert v.state.velocity_ned_m_s[0] == pytest.approx(3.0, abs=0.05)
    assert abs(v.state.position_ned_m[2] - HOVER[2]) < 0.2  # altitude held by velocity 0


def _trajectory(t: float):
    """11 m/s along north after a smooth 4 s ramp, weaving ±4 m east and ±2 m in height."""
    ramp = 4.0
    if t < ramp:
        n = 5.5 * (t - ramp / math.pi * math.sin(math.pi * t / ramp))
        vn = 5.5 * (1 - math.cos(math.pi * t / ramp))
        an = 5.5 * math.pi / ramp * math.sin(math.pi * t / ramp)
    else:
        n, vn, an = 5.5 * ramp + 11.0 * (t - ramp), 11.0, 0.0
    w = 2 * math.pi / 8
    e, ve, ae = 4 * math.sin(w * t), 4 * w * math.cos(w * t), -4 * w * w * math.sin(w * t)
    d = -10 - 2 * math.sin(w * t / 2)
    vd = -2 * (w / 2) * math.cos(w * t / 2)
    ad = 2 * (w / 2) ** 2 * math.sin(w * t / 2)
    return (n, e, d), (vn, ve, vd), (an, ae, ad)


def test_tracks_a_fast_setpoint_stream_with_small_lag() -> None:
    v = hovering()
    t0 = v.time_s

    def sp(t):
        p, vel, acc = _trajectory(t - t0)
        return PositionTarget(p, vel, acc, 0.0)

    v.submit_setpoint(sp(t0))
    v.set_mode(FlightMode.OFFBOARD)
    errors = []

    def probe(s):
        if s.time_s - t0 > 6.0:
            errors.append(math.dist(s.state.position_ned_m, _trajectory(s.time_s - t0)[0]))

    stream(v, sp, 16.0, probe=probe)
    assert max(errors) < 0.3
    assert sum(errors) / len(errors) < 0.2


def test_attitude_setpoint_with_thrust() -> None:
    v = hovering()
    hover = v.get_param("MPC_THR_HOVER")
    q = quat_from_euler(math.radians(10.0), 0.0, 0.0)
    sp = AttitudeTarget(thrust=hover, q_wxyz=q)
    v.submit_setpoint(sp)
    v.set_mode(FlightMode.OFFBOARD)
    stream(v, sp, 1.0)
    roll, pitch, yaw = quat_to_euler(v.state.q_wxyz)
    assert math.degrees(roll) == pytest.approx(10.0, abs=0.5)
    assert abs(math.degrees(pitch)) < 0.5 and abs(math.degrees(yaw)) < 0.5
    assert v.state.velocity_ned_m_s[1] > 0.5  # rolled right: accelerates east


def test_body_rate_setpoint_with_thrust() -> None:
    v = hovering()
    hover = v.get_param("MPC_THR_HOVER")
    sp = AttitudeTarget(thrust=hover, body_rates_rad_s=(0.0, 0.0, 1.0))
    v.submit_setpoint(sp)
    v.set_mode(FlightMode.OFFBOARD)
    stream(v, sp, 1.5)
    assert v.state.rates_frd_rad_s[2] == pytest.approx(1.0, rel=0.05)
    assert abs(v.state.rates_frd_rad_s[0]) < 0.05


def test_offboard_is_refused_until_setpoints_stream() -> None:
    v = hovering()
    assert v.set_mode(FlightMode.OFFBOARD) is MavResult.TEMPORARILY_REJECTED
    assert v.telemetry().flight_mode is FlightMode.AUTO_LOITER
    sp = PositionTarget(position_ned_m=HOVER)
    v.submit_setpoint(sp)
    v.run_for(v.get_param("COM_OF_LOSS_T") + 0.05)  # the setpoint went stale
    assert v.set_mode(FlightMode.OFFBOARD) is MavResult.TEMPORARILY_REJECTED
    v.submit_setpoint(sp)
    assert v.set_mode(FlightMode.OFFBOARD) is MavResult.ACCEPTED
    assert v.telemetry().flight_mode is FlightMode.OFFBOARD


@pytest.mark.parametrize(
    ("action", "final_mode"),
    [(0, FlightMode.AUTO_LOITER), (4, FlightMode.AUTO_LAND), (3, FlightMode.AUTO_RTL)],
)
def test_offboard_loss_failsafe(action: int, final_mode: FlightMode) -> None:
    v = hovering(param_overrides={"COM_OBL_RC_ACT": action, "RTL_RETURN_ALT": 12.0})
    sp = PositionTarget(position_ned_m=(3.0, 0.0, -10.0))
    v.submit_setpoint(sp)
    v.set_mode(FlightMode.OFFBOARD)
    stream(v, sp, 4.0)
    last = v.time_s
    loss_t = v.get_param("COM_OF_LOSS_T")
    while v.telemetry().flight_mode is FlightMode.OFFBOARD:
        v.step()
    assert v.time_s - last == pytest.approx(loss_t, abs=0.02)
    t = v.telemetry()
    assert t.flight_mode is FlightMode.AUTO_LOITER and t.in_failsafe
    held = v.state.position_ned_m
    v.run_for(v.get_param("COM_FAIL_ACT_T") - 0.1)
    assert math.dist(v.state.position_ned_m, held) < 0.5  # holding
    assert v.telemetry().flight_mode is FlightMode.AUTO_LOITER
    v.run_for(0.2)
    assert v.telemetry().flight_mode is final_mode
    if final_mode is FlightMode.AUTO_LAND:
        v.run_for(25.0)
        assert not v.telemetry().armed
        assert v.state.position_ned_m[2] == 0.0
    # A stream resuming does not re-enter OFFBOARD by itself (PX4's user intention changed).
    v.submit_setpoint(sp)
    v.step()
    assert v.telemetry().flight_mode is not FlightMode.OFFBOARD


def test_return_to_launch_climbs_returns_and_lands() -> None:
    v = SimVehicle(1, param_overrides={"RTL_RETURN_ALT": 8.0, "RTL_DESCEND_ALT": 4.0})
    v.reset_hovering((20.0, -10.0, -5.0))
    assert v.return_to_launch() is MavResult.ACCEPTED
    top = 0.0
    for _ in range(round(60.0 / v.dt_s)):
        v.step()
        top = max(top, -v.state.position_ned_m[2])
        if not v.telemetry().armed:
            break
    assert top == pytest.approx(8.0, abs=0.3)
    assert not v.telemetry().armed
    assert math.hypot(*v.state.position_ned_m[:2]) < 0.5


def test_reposition_flies_to_a_geodetic_point() -> None:
    v = hovering()
    target = LocalProjection(v.ekf_origin).reproject(15.0, 5.0, -12.0)
    assert v.reposition(target) is MavResult.ACCEPTED
    v.run_for(12.0)
    assert math.dist(v.state.position_ned_m, (15.0, 5.0, -12.0)) < 0.1
    assert v.telemetry().flight_mode is FlightMode.AUTO_LOITER


def test_arming_checks_and_disarm_rules() -> None:
    v = SimVehicle(1)
    assert v.set_mode(FlightMode.AUTO_LAND) is MavResult.ACCEPTED  # any mode while disarmed
    assert v.arm() is MavResult.TEMPORARILY_REJECTED
    assert v.set_mode(FlightMode.OFFBOARD) is MavResult.ACCEPTED
    assert v.arm() is MavResult.TEMPORARILY_REJECTED  # no offboard signal
    assert v.set_mode(FlightMode.AUTO_LOITER) is MavResult.ACCEPTED
    assert v.arm() is MavResult.ACCEPTED
    assert v.arm() is MavResult.ACCEPTED  # already armed
    assert v.disarm() is MavResult.ACCEPTED  # on the ground
    assert v.disarm() is MavResult.ACCEPTED  # already disarmed
    h = hovering()
    assert h.disarm() is MavResult.TEMPORARILY_REJECTED  # in the air
    assert h.disarm(force=True) is MavResult.ACCEPTED
    h.run_for(3.0)
    assert h.state.position_ned_m[2] == 0.0  # fell, and rests on the ground
    assert h.set_mode(12345) is MavResult.UNSUPPORTED


def test_auto_disarm_when_no_takeoff() -> None:
    v = SimVehicle(1)
    v.arm()
    v.run_for(v.get_param("COM_DISARM_PRFLT") - 0.1)
    assert v.telemetry().armed
    v.run_for(0.2)
    assert not v.telemetry().armed


def test_battery_drains_and_a_critical_battery_refuses_arming() -> None:
    v = SimVehicle(1, model=QuadrotorParams(battery_capacity_mah=5.0))
    b0 = v.telemetry().battery
    assert b0.remaining == 1.0 and b0.voltage_v == pytest.approx(16.8, abs=0.1)
    v.run_for(40.0)  # avionics current alone drains 5 mAh in 36 s
    b = v.telemetry().battery
    assert b.remaining < v.get_param("BAT_CRIT_THR")
    assert b.voltage_v < b0.voltage_v
    assert v.arm() is MavResult.TEMPORARILY_REJECTED
    assert not v.telemetry().prearm_ok


@pytest.mark.parametrize(
    ("sp", "result"),
    [
        (PositionTarget(position_ned_m=(math.nan, 0.0, -10.0)), SetpointResult.NOT_FINITE),
        (PositionTarget(velocity_ned_m_s=(math.inf, 0.0, 0.0)), SetpointResult.NOT_FINITE),
        (PositionTarget(position_ned_m=(1e6, 0.0, -10.0)), SetpointResult.OUT_OF_RANGE),
        (PositionTarget(velocity_ned_m_s=(0.0, 80.0, 0.0)), SetpointResult.OUT_OF_RANGE),
        (PositionTarget(yaw_rad=1.0), SetpointResult.EMPTY),
        (AttitudeTarget(thrust=1.5, q_wxyz=(1.0, 0.0, 0.0, 0.0)), SetpointResult.NOT_FINITE),
        (AttitudeTarget(thrust=0.5, q_wxyz=(2.0, 0.0, 0.0, 0.0)), SetpointResult.OUT_OF_RANGE),
        (AttitudeTarget(thrust=0.5, body_rates_rad_s=(100.0, 0, 0)), SetpointResult.OUT_OF_RANGE),
        (AttitudeTarget(thrust=0.5), SetpointResult.EMPTY),
    ],
)
def test_bad_setpoints_are_refused_and_do_not_feed_offboard(sp, result) -> None:
    v = hovering()
    assert v.submit_setpoint(sp) is result
    assert v.set_mode(FlightMode.OFFBOARD) is MavResult.TEMPORARILY_REJECTED
    v.run_for(1.0)
    assert all(math.isfinite(x) for x in v.flat_state)
    assert math.dist(v.state.position_ned_m, HOVER) < 0.02


def test_parameters_are_validated() -> None:
    v = SimVehicle(3)
    assert v.get_param("MAV_SYS_ID") == 3
    assert v.set_param("MAV_SYS_ID", 7) is ParamSetResult.READ_ONLY
    assert v.set_param("NO_SUCH_PARAM", 1) is ParamSetResult.UNKNOWN
    assert v.set_param("MPC_XY_P", math.nan) is ParamSetResult.NOT_FINITE
    assert v.set_param("MPC_XY_P", 50.0) is ParamSetResult.OUT_OF_RANGE
    assert v.set_param("COM_OBL_RC_ACT", 2.5) is ParamSetResult.NOT_INTEGER
    assert v.get_param("MPC_XY_P") == 1.5
    with pytest.raises(ValueError, match="MAV_SYS_ID"):
        SimVehicle(1, param_overrides={"MAV_SYS_ID": 0})


SCENARIO = """
[mission]
fleet = "t"
t_f_s = 10.0
[mission.origin]
lat_deg = 47.0
lon_deg = 8.0
alt_m = 400.0
[mission.gains]
a = 1.0
b = 1.0
epsilon_m_s = 1.0
[network]
[[network.slots]]
edges = [[1, 2], [2, 1]]
duration_s = 1.0
[[vehicles]]
id = 1
initial_offset_enu_m = [1.0, 2.0, 3.0]
[[vehicles]]
id = 2
[[trajectories]]
vehicle = 1
control_points_enu_m = [[10.0, 20.0, 5.0], [10.0, 120.0, 5.0]]
"""


def test_spawn_points_home_and_ekf_origin() -> None:
    sc = loads_scenario(SCENARIO)
    assert spawn_point_enu(sc, 1) == (11.0, 22.0, 0.0)  # p_d(0) + offset, on the ground
    assert spawn_point_enu(sc, 2) == (5.0, 0.0, 0.0)  # no trajectory: 5 m per instance
    assert spawn_point_enu(None, 4) == (15.0, 0.0, 0.0)
    v = SimVehicle.from_scenario(sc, 1)
    want = LocalProjection(Geodetic(47.0, 8.0, 400.0)).enu_to_geodetic((11.0, 22.0, 0.0))
    t = v.telemetry()
    assert t.ekf_origin == want and t.home == want
    assert t.global_position.alt_m == pytest.approx(400.0)
    assert t.position_ned_m == (0.0, 0.0, 0.0)


def test_telemetry_view_and_snapshot_agree() -> None:
    v = hovering()
    v.run_for(0.5)
    snap = v.telemetry()
    view = v.telemetry_view()
    for name in snap.__dataclass_fields__:
        assert getattr(view, name) == getattr(snap, name), name
    assert snap.imu.accel_frd_m_s2[2] == pytest.approx(-9.80665, abs=0.01)  # hover: -g
