"""One simulated vehicle: dynamics + wind + autopilot + sensors + battery, with a direct API.

:class:`SimVehicle` is what both harnesses drive. The MAVLink endpoint
(:mod:`sim_vehicles.mavlink_endpoint`) calls the same methods a lockstep harness calls:
:meth:`~SimVehicle.arm`, :meth:`~SimVehicle.set_mode`, :meth:`~SimVehicle.takeoff`, ...
return the :class:`~sim_vehicles.px4.MavResult` a COMMAND_ACK carries;
:meth:`~SimVehicle.submit_setpoint` takes the typed setpoints of :mod:`tcpf_core.setpoints`;
:meth:`~SimVehicle.telemetry` returns a :class:`TelemetrySnapshot`.

Frames. The vehicle's LOCAL_NED origin, EKF origin and home are its spawn point on the
ground (:func:`spawn_point_enu`), converted to geodetic with PX4's local projection about the
scenario origin; GLOBAL_POSITION_INT and friends are reprojected from LOCAL_NED about the EKF
origin, as PX4 does. The estimate is the true state (a perfect EKF); the IMU is noiseless.

Time. :attr:`SimVehicle.time_s` is simulation time since boot, ``k · dt`` after ``k`` fixed
steps; nothing here reads a clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any

from sim_vehicles.autopilot import Autopilot, Estimate, SetpointResult
from sim_vehicles.battery import Battery, BatteryState
from sim_vehicles.dynamics import (
    GRAVITY_M_S2,
    RigidBodyState,
    hover_rotor_speed_rad_s,
    hover_thrust_fraction,
    model_constants,
    step_flat,
)
from sim_vehicles.parameters import ParameterStore, ParamSetResult, default_param_specs
from sim_vehicles.px4 import FlightMode, LandedState, MavResult, MavSeverity
from sim_vehicles.rotations import Quat, Vec3, quat_from_yaw, quat_to_euler, rotate_inverse
from sim_vehicles.wind import WindField
from tcpf_core.frames import Geodetic, LocalProjection
from tcpf_core.scenario import Scenario
from tcpf_core.setpoints import AttitudeTarget, PositionTarget
from tcpf_core.vehicle_model import QuadrotorParams, WindParams

__all__ = [
    "EARTH_FIELD_NED_GAUSS",
    "PX4_SITL_HOME",
    "ImuSample",
    "SimVehicle",
    "TelemetrySnapshot",
    "TelemetryView",
    "spawn_point_enu",
]

_BATTERY_EVERY_STEPS = 4

PX4_SITL_HOME = Geodetic(47.397742, 8.545594, 488.0)
"""PX4 SITL's default home (Zurich), the origin used without a scenario."""

EARTH_FIELD_NED_GAUSS: Vec3 = (0.21, 0.015, 0.43)
"""Geomagnetic field used by the simulated magnetometer (near Zurich), gauss."""


def spawn_point_enu(scenario: Scenario | None, vehicle_id: int) -> Vec3:
    """Where vehicle ``vehicle_id`` starts, in the scenario ENU frame, on the ground.

    With a trajectory for the vehicle: the horizontal position of ``p_d(0)`` (the first
    Bézier control point) plus the vehicle's ``initial_offset_enu_m``, at z = 0. Otherwise
    (no scenario, or no trajectory yet): ``(5 · instance, 0, 0)``, instance = id − 1.
    """
    if not 1 <= vehicle_id <= 255:
        raise ValueError(f"vehicle_id must be in 1..255, got {vehicle_id}")
    if scenario is not None:
        vc = scenario.vehicle(vehicle_id)
        try:
            tr = scenario.trajectory(vehicle_id)
        except KeyError:
            tr = None
        if tr is not None:
            p0 = tr.control_points_enu_m[0]
            off = vc.initial_offset_enu_m
            return (float(p0[0] + off[0]), float(p0[1] + off[1]), 0.0)
    return (5.0 * (vehicle_id - 1), 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class ImuSample:
    """Noiseless IMU, magnetometer and barometer (HIGHRES_IMU)."""

    accel_frd_m_s2: Vec3
    """Specific force in body axes, m/s² (−g on z at rest)."""
    gyro_frd_rad_s: Vec3
    """Angular rate, rad/s."""
    mag_frd_gauss: Vec3
    """Magnetic field in body axes, gauss."""
    abs_pressure_hpa: float
    """Static pressure (ISA), hPa."""
    pressure_alt_m: float
    """Altitude from pressure, m."""
    temperature_c: float
    """Air temperature (ISA), °C."""


@dataclass(frozen=True, slots=True)
class TelemetrySnapshot:
    """Everything the vehicle reports, at one instant."""

    time_boot_s: float
    """Simulation time since boot, s."""
    position_ned_m: Vec3
    """LOCAL_NED position (origin = EKF origin = spawn point), m."""
    velocity_ned_m_s: Vec3
    """Velocity NED, m/s."""
    q_wxyz: Quat
    """Attitude, body FRD → NED."""
    euler_rad: Vec3
    """(roll, pitch, yaw), rad."""
    rates_frd_rad_s: Vec3
    """Body rates, rad/s."""
    global_position: Geodetic
    """Geodetic position (reprojected about the EKF origin)."""
    relative_alt_m: float
    """Altitude above home, m."""
    armed: bool
    """Motors armed."""
    flight_mode: FlightMode
    """The mode being flown (a failsafe shows here)."""
    custom_mode: int
    """PX4 ``custom_mode`` of :attr:`flight_mode`."""
    landed_state: LandedState
    """MAV_LANDED_STATE."""
    in_failsafe: bool
    """A failsafe is active."""
    prearm_ok: bool
    """Arming would pass the pre-arm checks in the current mode."""
    battery: BatteryState
    """Battery reading."""
    home: Geodetic
    """Home position."""
    home_ned_m: Vec3
    """Home in LOCAL_NED, m."""
    ekf_origin: Geodetic
    """EKF (LOCAL_NED) origin: the spawn point."""
    imu: ImuSample
    """IMU reading."""
    attitude_sp_q_wxyz: Quat
    """Attitude setpoint."""
    rates_sp_frd_rad_s: Vec3
    """Body-rate setpoint, rad/s."""
    thrust_sp: float
    """Normalised collective thrust setpoint."""
    position_sp_ned_m: Vec3
    """Position setpoint (nan = uncontrolled), m."""
    velocity_sp_ned_m_s: Vec3
    """Velocity setpoint (nan = uncontrolled), m/s."""
    accel_sp_ned_m_s2: Vec3
    """Acceleration feed-forward (nan = none), m/s²."""
    yaw_sp_rad: float
    """Heading setpoint, rad."""
    rotor_speeds_rad_s: tuple[float, float, float, float]
    """Rotor speeds, rad/s."""
    wind_ned_m_s: Vec3
    """Wind at the vehicle, m/s."""


class SimVehicle:
    """A simulated quadrotor and its PX4-like autopilot.

    Parameters
    ----------
    vehicle_id
        MAVLink system id, 1..255 (PX4 SITL instance = id − 1).
    spawn_enu_m
        Spawn point in the scenario ENU frame (z ignored: vehicles start on the ground).
    scenario_origin
        Geodetic origin of the scenario ENU frame.
    model
        Airframe parameters.
    wind
        Wind parameters (turbulence seeded by ``(wind.seed, vehicle_id)``).
    physics_hz
        Fixed physics rate, Hz (≥ 400 recommended).
    position_loop_hz
        Rate of the position controller and mode logic, Hz.
    wind_time_offset_s
        Added to :attr:`time_s` to evaluate the wind (gust times are in that clock).
    param_overrides
        Initial parameter values (PX4 names), e.g. ``{"COM_OBL_RC_ACT": 4}``.
    """

    def __init__(
        self,
        vehicle_id: int,
        *,
        spawn_enu_m: Vec3 | None = None,
        scenario_origin: Geodetic = PX4_SITL_HOME,
        model: QuadrotorParams | None = None,
        wind: WindParams | None = None,
        physics_hz: float = 400.0,
        position_loop_hz: float = 100.0,
        wind_time_offset_s: float = 0.0,
        param_overrides: dict[str, float] | None = None,
    ) -> None:
        if not 1 <= vehicle_id <= 255:
            raise ValueError(f"vehicle_id must be in 1..255, got {vehicle_id}")
        if not physics_hz > 0.0:
            raise ValueError(f"physics_hz must be > 0, got {physics_hz}")
        self.vehicle_id = vehicle_id
        self.model = model if model is not None else QuadrotorParams()
        self._consts = model_constants(self.model)
        spawn = spawn_enu_m if spawn_enu_m is not None else (5.0 * (vehicle_id - 1), 0.0, 0.0)
        self.spawn_enu_m: Vec3 = (float(spawn[0]), float(spawn[1]), 0.0)
        self.scenario_origin = scenario_origin
        self.ekf_origin = LocalProjection(scenario_origin).enu_to_geodetic(self.spawn_enu_m)
        self._proj = LocalProjection(self.ekf_origin)
        self.home = self.ekf_origin
        self.dt_s = 1.0 / physics_hz
        self._k = 0
        self.params = ParameterStore(
            default_param_specs(self.model, vehicle_id), overrides=param_overrides
        )
        self.autopilot = Autopilot(self.params, self.model, position_loop_hz=position_loop_hz)
        self.wind_field = WindField(wind if wind is not None else WindParams(), vehicle_id)
        self._wind_offset = wind_time_offset_s
        self.battery = Battery(self.model)
        self._x: tuple[float, ...] = RigidBodyState().to_flat()
        self._x_prev = self._x
        self._inv_weight = 1.0 / (self.model.mass_kg * GRAVITY_M_S2)
        self._wind_ned: Vec3 = (0.0, 0.0, 0.0)
        self._wind_const = self.wind_field.constant_ned_m_s

    @classmethod
    def from_scenario(cls, scenario: Scenario, vehicle_id: int, **kwargs: object) -> SimVehicle:
        """The vehicle ``vehicle_id`` of a scenario: its spawn point, model and wind."""
        return cls(
            vehicle_id,
            spawn_enu_m=spawn_point_enu(scenario, vehicle_id),
            scenario_origin=scenario.mission.origin.geodetic,
            model=scenario.vehicle_model,
            wind=scenario.wind,
            **kwargs,  # type: ignore[arg-type]
        )

    # ------------------------------------------------------------------ time and state

    @property
    def time_s(self) -> float:
        """Simulation time since boot, s."""
        return self._k * self.dt_s

    @property
    def instance(self) -> int:
        """PX4 SITL instance (id − 1)."""
        return self.vehicle_id - 1

    @property
    def state(self) -> RigidBodyState:
        """The true rigid-body state."""
        return RigidBodyState.from_flat(self._x)

    @property
    def wind_ned_m_s(self) -> Vec3:
        """Wind at the vehicle during the last step, NED m/s."""
        return self._wind_ned

    @property
    def local_projection(self) -> LocalProjection:
        """PX4's projection about the EKF origin (LOCAL_NED ↔ geodetic)."""
        return self._proj

    @property
    def flat_state(self) -> tuple[float, ...]:
        """The true state as 17 floats (see :mod:`sim_vehicles.dynamics`)."""
        return self._x

    def estimate(self) -> Estimate:
        """The estimate the autopilot sees (the true state)."""
        x = self._x
        return Estimate(
            (x[0], x[1], x[2]), (x[3], x[4], x[5]), (x[6], x[7], x[8], x[9]), (x[10], x[11], x[12])
        )

    def prepare_step(self) -> tuple[tuple[float, float, float, float], Vec3]:
        """Run the autopilot for the coming step: (rotor commands rad/s, wind NED m/s).

        For harnesses that integrate many vehicles at once (:class:`BatchedDynamics`):
        call this, integrate, then :meth:`finish_step`. :meth:`step` does all three.
        """
        t = self._k * self.dt_s
        cmd = self.autopilot.update_flat(t, self._x)  # held between rate-loop samples
        w = self._wind_const
        if w is None:
            w = self.wind_field.wind_ned_m_s(t + self._wind_offset)
        self._wind_ned = w
        return cmd, w

    def finish_step(self, new_state: tuple[float, ...]) -> None:
        """Accept the integrated state of the step prepared by :meth:`prepare_step`."""
        self._x_prev = self._x
        self._x = new_state if type(new_state) is tuple else tuple(new_state)
        self._k = k = self._k + 1
        if k % _BATTERY_EVERY_STEPS == 0:
            self._battery_step(new_state)

    def _battery_step(self, x: Sequence[float]) -> None:
        # The battery integrates slowly: every few steps, over their duration. The
        # autopilot's pre-arm check reads the charge, which changes only here.
        o1, o2, o3, o4 = x[13], x[14], x[15], x[16]
        thrust = self._consts.thrust_coeff * (o1 * o1 + o2 * o2 + o3 * o3 + o4 * o4)
        b = self.battery
        b.step(self.dt_s * _BATTERY_EVERY_STEPS, thrust * self._inv_weight, self.autopilot.armed)
        self.autopilot.battery_remaining = b.remaining

    def step(self) -> None:
        """Advance one fixed physics step (autopilot, wind, RK4, battery).

        :meth:`prepare_step`, :func:`~sim_vehicles.dynamics.step_flat` and
        :meth:`finish_step` written out (this is the hot path of both harnesses).
        """
        k = self._k
        dt = self.dt_s
        t = k * dt
        x = self._x
        ap = self.autopilot
        cmd = ap.update_flat(t, x) if t >= ap._next_inner - 1e-9 else ap.rotor_commands_rad_s
        w = self._wind_const
        if w is None:
            w = self.wind_field.wind_ned_m_s(t + self._wind_offset)
        self._wind_ned = w
        self._x_prev = x
        self._x = x = step_flat(x, cmd, w, dt, self._consts)
        self._k = k = k + 1
        if k % _BATTERY_EVERY_STEPS == 0:
            self._battery_step(x)

    def run_for(self, duration_s: float) -> None:
        """Step for ``duration_s`` of simulation time (rounded to whole steps)."""
        for _ in range(round(duration_s / self.dt_s)):
            self.step()

    # ------------------------------------------------------------------ direct API

    def arm(self) -> MavResult:
        """Arm (pre-arm checks run)."""
        return self.autopilot.arm(self.time_s)

    def disarm(self, *, force: bool = False) -> MavResult:
        """Disarm (refused in the air unless ``force``)."""
        return self.autopilot.disarm(self.time_s, force=force)

    def set_mode(self, mode: FlightMode | int) -> MavResult:
        """Switch mode; an int is a PX4 ``custom_mode`` word (UNSUPPORTED if unknown)."""
        if not isinstance(mode, FlightMode):
            try:
                mode = FlightMode(mode)
            except ValueError:
                return MavResult.UNSUPPORTED
        return self.autopilot.set_mode(mode, self.time_s)

    def takeoff(
        self, altitude_amsl_m: float | None = None, yaw_rad: float | None = None
    ) -> MavResult:
        """AUTO.TAKEOFF to an AMSL altitude (``None``/nan: ``MIS_TAKEOFF_ALT`` above home)."""
        rel = None
        if altitude_amsl_m is not None and not math.isnan(altitude_amsl_m):
            rel = altitude_amsl_m - self.home.alt_m
        yaw = None if yaw_rad is None or math.isnan(yaw_rad) else yaw_rad
        return self.autopilot.takeoff(self.time_s, rel, yaw)

    def land(self) -> MavResult:
        """AUTO.LAND here."""
        return self.autopilot.land(self.time_s)

    def return_to_launch(self) -> MavResult:
        """AUTO.RTL."""
        return self.autopilot.return_to_launch(self.time_s)

    def terminate(self) -> MavResult:
        """Flight termination (motors off)."""
        return self.autopilot.terminate(self.time_s)

    def reposition(self, target: Geodetic, yaw_rad: float | None = None) -> MavResult:
        """Fly to and hold at a geodetic point (DO_REPOSITION)."""
        ned = self._proj.project(target)
        return self.autopilot.reposition(self.time_s, ned, yaw_rad)

    def set_home(self, home: Geodetic | None = None) -> MavResult:
        """Move home (not the EKF origin) to ``home`` or, if ``None``, to here."""
        if home is None:
            x = self._x
            home = self._proj.reproject(x[0], x[1], x[2])
        vals = (home.lat_deg, home.lon_deg, home.alt_m)
        if not all(math.isfinite(v) for v in vals) or abs(home.lat_deg) > 90.0:
            return MavResult.DENIED
        self.home = home
        self.autopilot.home_ned_m = self._proj.project(home)
        return MavResult.ACCEPTED

    def submit_setpoint(
        self, setpoint: PositionTarget | AttitudeTarget, now_s: float | None = None
    ) -> SetpointResult:
        """Offboard setpoint received at ``now_s`` (default: now)."""
        t = self.time_s if now_s is None else now_s
        return self.autopilot.submit_setpoint(setpoint, t)

    def get_param(self, name: str) -> float:
        """Current value of a parameter (KeyError if unknown)."""
        return self.params.get(name)

    def set_param(self, name: str, value: float) -> ParamSetResult:
        """Set a parameter (validated; read-only ones refused)."""
        return self.params.set(name, value)

    def drain_events(self) -> list[tuple[MavSeverity, str]]:
        """Events since the last call (for STATUSTEXT)."""
        ev = self.autopilot.events
        self.autopilot.events = []
        return ev

    def reset_hovering(
        self,
        position_ned_m: Vec3,
        yaw_rad: float = 0.0,
        mode: FlightMode = FlightMode.AUTO_LOITER,
    ) -> None:
        """Teleport to a hover at ``position_ned_m`` (LOCAL_NED), armed, in ``mode``.

        The rigid body is put in hover equilibrium (level, at rest, rotors at hover speed)
        and the autopilot in the state a completed takeoff ends in
        (:meth:`Autopilot.reset_hovering`). Time is not reset.
        """
        if position_ned_m[2] > 0.0:
            raise ValueError(
                f"hover position must be above the ground (down <= 0), got {position_ned_m}"
            )
        w = hover_rotor_speed_rad_s(self.model)
        self._x = RigidBodyState(
            position_ned_m=tuple(float(v) for v in position_ned_m),  # type: ignore[arg-type]
            q_wxyz=quat_from_yaw(yaw_rad),
            rotor_speeds_rad_s=(w, w, w, w),
        ).to_flat()
        self._x_prev = self._x
        self.autopilot.reset_hovering(
            self.time_s, self.estimate(), mode, true_hover_thrust=hover_thrust_fraction(self.model)
        )

    # ------------------------------------------------------------------ telemetry

    def imu(self) -> ImuSample:
        """The IMU reading of the last step."""
        x = self._x
        q = (x[6], x[7], x[8], x[9])
        x0, dt = self._x_prev, self.dt_s
        a = ((x[3] - x0[3]) / dt, (x[4] - x0[4]) / dt, (x[5] - x0[5]) / dt)
        f = rotate_inverse(q, (a[0], a[1], a[2] - GRAVITY_M_S2))
        alt = self.ekf_origin.alt_m - x[2]
        pressure = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        return ImuSample(
            accel_frd_m_s2=f,
            gyro_frd_rad_s=(x[10], x[11], x[12]),
            mag_frd_gauss=rotate_inverse(q, EARTH_FIELD_NED_GAUSS),
            abs_pressure_hpa=pressure,
            pressure_alt_m=alt,
            temperature_c=15.0 - 0.0065 * alt,
        )

    def telemetry_view(self) -> TelemetryView:
        """A lazy view of now with the fields of :class:`TelemetrySnapshot` (cheap to make;
        each field is computed on first access). Valid until the next step."""
        return TelemetryView(self)

    def telemetry(self) -> TelemetrySnapshot:
        """A :class:`TelemetrySnapshot` of now."""
        view = TelemetryView(self)
        return TelemetrySnapshot(**{name: getattr(view, name) for name in _SNAPSHOT_FIELDS})


class _lazy:
    """Compute an attribute on first access and store it on the instance (no lock, unlike
    :func:`functools.cached_property` on Python 3.11)."""

    def __init__(self, fn: Callable[[Any], Any]) -> None:
        self.fn = fn
        self.name = fn.__name__
        self.__doc__ = fn.__doc__

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        if obj is None:
            return self
        value = self.fn(obj)
        obj.__dict__[self.name] = value
        return value


class TelemetryView:
    """The fields of :class:`TelemetrySnapshot`, computed on demand for one instant.

    The MAVLink endpoint builds each message from such a view, so that a 100 Hz ATTITUDE
    does not pay for the geodesy of GLOBAL_POSITION_INT.
    """

    def __init__(self, vehicle: SimVehicle) -> None:
        self._v = vehicle
        self._ap = vehicle.autopilot
        x = vehicle.flat_state
        self._x = x
        self.time_boot_s: float = vehicle.time_s
        self.position_ned_m: Vec3 = (x[0], x[1], x[2])
        self.velocity_ned_m_s: Vec3 = (x[3], x[4], x[5])
        self.q_wxyz: Quat = (x[6], x[7], x[8], x[9])
        self.rates_frd_rad_s: Vec3 = (x[10], x[11], x[12])
        self.rotor_speeds_rad_s = (x[13], x[14], x[15], x[16])
        ap = self._ap
        self.armed: bool = ap.armed
        self.flight_mode: FlightMode = ap.mode
        self.custom_mode: int = int(ap.mode)
        self.in_failsafe: bool = ap.in_failsafe
        self.home: Geodetic = vehicle.home
        self.home_ned_m: Vec3 = ap.home_ned_m
        self.ekf_origin: Geodetic = vehicle.ekf_origin
        self.attitude_sp_q_wxyz: Quat = ap.q_sp
        self.rates_sp_frd_rad_s: Vec3 = ap.rates_sp
        self.thrust_sp: float = ap.collective_thrust
        self.position_sp_ned_m: Vec3 = ap.position_sp
        self.velocity_sp_ned_m_s: Vec3 = ap.velocity_sp
        self.accel_sp_ned_m_s2: Vec3 = ap.accel_sp
        self.yaw_sp_rad: float = ap.yaw_sp_rad
        self.wind_ned_m_s: Vec3 = vehicle.wind_ned_m_s
        self.relative_alt_m: float = self.home_ned_m[2] - x[2]

    @_lazy
    def euler_rad(self) -> Vec3:
        """(roll, pitch, yaw), rad."""
        return quat_to_euler(self.q_wxyz)

    @_lazy
    def global_position(self) -> Geodetic:
        """Geodetic position (reprojected about the EKF origin)."""
        x = self._x
        return self._v.local_projection.reproject(x[0], x[1], x[2])

    @_lazy
    def landed_state(self) -> LandedState:
        """MAV_LANDED_STATE."""
        return self._ap.landed_state

    @_lazy
    def prearm_ok(self) -> bool:
        """Arming would pass the pre-arm checks."""
        return self._ap.prearm_failure(self.time_boot_s) is None

    @_lazy
    def battery(self) -> BatteryState:
        """Battery reading."""
        return self._v.battery.state

    @_lazy
    def imu(self) -> ImuSample:
        """IMU reading."""
        return self._v.imu()


_SNAPSHOT_FIELDS = tuple(f.name for f in fields(TelemetrySnapshot))
