"""A PX4-like multicopter autopilot, steppable with an injected time.

:class:`Autopilot` composes, as PX4 does,

* a **commander**: arming with pre-arm checks, the flight-mode state machine in PX4's
  ``custom_mode`` encoding, the offboard-loss failsafe (``COM_OF_LOSS_T``, then Hold, then
  ``COM_OBL_RC_ACT`` after ``COM_FAIL_ACT_T``), auto-disarm (``COM_DISARM_LAND``,
  ``COM_DISARM_PRFLT``);
* a **navigator** for the AUTO modes (takeoff, hold, land, return), which feeds the position
  controller a smooth, velocity- and acceleration-limited reference;
* a **land detector** (low thrust and small velocity for ``LNDMC_TRIG_TIME``) and PX4's
  takeoff state machine (spool-up, ready, thrust ramp, flight);
* the **controllers** of :mod:`sim_vehicles.controllers`: position/velocity at
  ``position_loop_hz`` (PX4 runs them on each EKF output, ~100 Hz), attitude, rates and
  the quad-X mixer at ``attitude_loop_hz`` / ``rate_loop_hz`` (200 Hz; PX4 SITL's gyro
  runs at 250 Hz), the rotor commands being held in between; rotor thrust fractions become
  rotor speed commands (thrust ∝ speed², i.e. PX4 with ``THR_MDL_FAC = 1``).

No wall clock is read: every method takes the time ``now_s`` (simulation seconds since
boot). Commands return :class:`~sim_vehicles.px4.MavResult`, the value a COMMAND_ACK carries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, IntEnum

from sim_vehicles.parameters import ParameterStore
from sim_vehicles.px4 import FlightMode, LandedState, MavResult, MavSeverity
from sim_vehicles.rotations import Quat, Vec3, quat_from_yaw, quat_to_euler, wrap_pi
from tcpf_core.setpoints import AttitudeTarget, PositionTarget
from tcpf_core.vehicle_model import QuadrotorParams

from .controllers import (
    AttitudeGains,
    PositionControlGains,
    PositionController,
    RateController,
    RateGains,
    attitude_rate_setpoint,
    mix_quad_x,
    thrust_to_attitude,
)
from .dynamics import GRAVITY_M_S2

__all__ = [
    "SETPOINT_LIMITS",
    "Autopilot",
    "Estimate",
    "SetpointLimits",
    "SetpointResult",
    "TakeoffState",
]

NAN = float("nan")


def _finite(v: float) -> bool:
    return v == v and v not in (math.inf, -math.inf)


@dataclass(frozen=True, slots=True)
class Estimate:
    """The state estimate the autopilot controls with (the EKF output)."""

    position_ned_m: Vec3
    """Position in the vehicle's LOCAL_NED frame, m."""
    velocity_ned_m_s: Vec3
    """Velocity NED, m/s."""
    q_wxyz: Quat
    """Attitude, body FRD → NED."""
    rates_frd_rad_s: Vec3
    """Body rates, rad/s."""


@dataclass(frozen=True)
class SetpointLimits:
    """Bounds outside which an offboard setpoint is refused as out of range."""

    position_m: float = 10_000.0
    """Largest |component| of a position setpoint, m."""
    velocity_m_s: float = 50.0
    """Largest |component| of a velocity setpoint, m/s."""
    accel_m_s2: float = 50.0
    """Largest |component| of an acceleration setpoint, m/s²."""
    angle_rad: float = 100.0
    """Largest |yaw| setpoint, rad."""
    rate_rad_s: float = 20.0
    """Largest |yaw rate| or |body rate| setpoint, rad/s."""
    quat_norm_tolerance: float = 0.1
    """Largest | |q| − 1 | of an attitude quaternion (it is then normalised)."""


SETPOINT_LIMITS = SetpointLimits()
"""The limits used by :meth:`Autopilot.submit_setpoint`."""


class SetpointResult(Enum):
    """Outcome of :meth:`Autopilot.submit_setpoint`."""

    ACCEPTED = "accepted"
    NOT_FINITE = "a component is NaN or infinite"
    OUT_OF_RANGE = "a component is out of range"
    EMPTY = "no component to control"


class TakeoffState(IntEnum):
    """PX4's ``TakeoffState``."""

    DISARMED = 0
    SPOOLUP = 1
    READY_FOR_TAKEOFF = 2
    RAMPUP = 3
    FLIGHT = 4


class _Reference:
    """Velocity- and acceleration-limited kinematic reference for the AUTO modes."""

    __slots__ = ("pos", "vel")

    def __init__(self) -> None:
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]

    def reset(self, pos: Vec3, vel: Vec3) -> None:
        self.pos = [pos[0], pos[1], pos[2]]
        self.vel = [vel[0], vel[1], vel[2]]

    def step(
        self,
        target: Vec3,
        vz_target: float,
        v_xy: float,
        a_xy: float,
        v_up: float,
        v_down: float,
        a_up: float,
        a_down: float,
        dt: float,
    ) -> tuple[Vec3, Vec3, Vec3]:
        """Advance towards ``target``; ``target[2]`` nan means follow ``vz_target`` instead."""
        p, v = self.pos, self.vel
        # Horizontal: braking-curve speed towards the target, slew-limited.
        ex, ey = target[0] - p[0], target[1] - p[1]
        d = math.hypot(ex, ey)
        if d > 1e-9:
            s = min(v_xy, math.sqrt(2.0 * a_xy * d), 2.0 * d)
            dvx, dvy = s * ex / d - v[0], s * ey / d - v[1]
        else:
            dvx, dvy = -v[0], -v[1]
        dn = math.hypot(dvx, dvy)
        lim = a_xy * dt
        if dn > lim:
            dvx, dvy = dvx * lim / dn, dvy * lim / dn
        # Vertical: same in down, with separate up/down limits, or a velocity target.
        if _finite(target[2]):
            ez = target[2] - p[2]
            a = a_down if ez > 0.0 else a_up
            vmax = v_down if ez > 0.0 else v_up
            sz = min(vmax, math.sqrt(2.0 * a * abs(ez)), 2.0 * abs(ez))
            vz_des = math.copysign(sz, ez)
        else:
            vz_des = vz_target
        dvz = vz_des - v[2]
        # Accelerating downwards (dvz > 0) is limited by a_down, upwards by a_up.
        lz = (a_down if dvz > 0.0 else a_up) * dt
        dvz = min(max(dvz, -lz), lz)
        acc = (dvx / dt, dvy / dt, dvz / dt) if dt > 0.0 else (0.0, 0.0, 0.0)
        v[0] += dvx
        v[1] += dvy
        v[2] += dvz
        p[0] += v[0] * dt
        p[1] += v[1] * dt
        p[2] += v[2] * dt
        if d < 1e-4 and abs(v[0]) + abs(v[1]) < 1e-4:
            p[0], p[1], v[0], v[1] = target[0], target[1], 0.0, 0.0
        if _finite(target[2]) and abs(target[2] - p[2]) < 1e-4 and abs(v[2]) < 1e-4:
            p[2], v[2] = target[2], 0.0
        return (p[0], p[1], p[2]), (v[0], v[1], v[2]), acc


class _RtlPhase(IntEnum):
    CLIMB = 0
    RETURN = 1
    DESCEND = 2
    LOITER = 3
    LAND = 4


_ARMING_PREVENTED = (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL)
_GYRO_D_TAU_S = 1.0 / (2.0 * math.pi * 30.0)  # angular-acceleration filter (30 Hz)
_MAX_EVENTS = 100
_FAILSAFE_HOLD_ACTIONS = (0, 1, 2, 5)


class Autopilot:
    """The simulated PX4 autopilot of one vehicle.

    Parameters
    ----------
    params
        The parameter store (PX4 names); sets take effect at the next :meth:`update`.
    model
        The airframe: rotor speed limits map thrust fractions to rotor speed commands.
    position_loop_hz
        Rate of the position/velocity controller, the land detector and the mode logic.
    attitude_loop_hz
        Rate of the attitude controller (PX4 runs it on each attitude estimate).
    rate_loop_hz
        Rate of the rate controller and mixer (PX4 runs them on each gyro sample: 250 Hz in
        Gazebo SITL, ``IMU_GYRO_RATEMAX`` = 400 Hz on hardware); between runs the rotor
        commands are held. :meth:`update` may be called faster (at the physics rate).
    """

    def __init__(
        self,
        params: ParameterStore,
        model: QuadrotorParams,
        *,
        position_loop_hz: float = 100.0,
        attitude_loop_hz: float = 200.0,
        rate_loop_hz: float = 200.0,
    ) -> None:
        for name, hz in (
            ("position", position_loop_hz),
            ("attitude", attitude_loop_hz),
            ("rate", rate_loop_hz),
        ):
            if not hz > 0.0:
                raise ValueError(f"{name}_loop_hz must be > 0, got {hz}")
        self.params = params
        self._outer_dt = 1.0 / position_loop_hz
        self._att_dt = 1.0 / attitude_loop_hz
        self._inner_dt = 1.0 / rate_loop_hz
        self._w_max = model.rotor_speed_max_rad_s
        self._w_idle = model.rotor_speed_min_rad_s
        self._version = -1
        self._pos_ctl = PositionController()
        self._rate_ctl = RateController()
        self._ref = _Reference()
        self.events: list[tuple[MavSeverity, str]] = []
        """STATUSTEXT-worthy events (severity, text), drained by the owner."""
        self.battery_remaining = 1.0
        """Battery state of charge in [0, 1], set by the owner (pre-arm check)."""
        self.home_ned_m: Vec3 = (0.0, 0.0, 0.0)
        """Home in LOCAL_NED (the spawn point unless DO_SET_HOME moved it), m."""
        self._reset_state()
        self._refresh()

    # ------------------------------------------------------------------ state and params

    def _reset_state(self) -> None:
        self.armed = False
        self.mode = FlightMode.AUTO_LOITER
        self.in_failsafe = False
        self.landed = True
        self.has_taken_off = False
        self.takeoff_state = TakeoffState.DISARMED
        self._armed_at = 0.0
        self._landed_since = 0.0
        self._contact_since: float | None = None
        self._air_since: float | None = None
        self._spoolup_at = 0.0
        self._ramp_progress = 0.0
        self._pending: tuple[int, float] | None = None
        self._sp: PositionTarget | AttitudeTarget | None = None
        self._sp_time = -math.inf
        self._target: Vec3 = (0.0, 0.0, 0.0)
        self._yaw_sp = 0.0
        self._rtl_phase = _RtlPhase.CLIMB
        self._rtl_phase_since = 0.0
        self._takeoff_alt: float | None = None
        self._takeoff_yaw: float | None = None
        self._reposition: tuple[Vec3, float | None] | None = None
        self._land_vz = 0.0
        self._next_outer = -math.inf
        self._next_att = -math.inf
        self._next_inner = -math.inf
        self._last_outer: float | None = None
        self._last_inner: float | None = None
        self._prev_vel: Vec3 | None = None
        self._vel_dot = [0.0, 0.0, 0.0]
        self._prev_rates: Vec3 | None = None
        self._ang_acc = [0.0, 0.0, 0.0]
        self._rate_mode = False
        self._sat_pos = (False, False, False)
        self._sat_neg = (False, False, False)
        self._needs_entry = True
        # Outputs (also telemetry).
        self.q_sp: Quat = (1.0, 0.0, 0.0, 0.0)
        self.collective_thrust = 0.0
        self.yawspeed_ff = NAN
        self.rates_sp: Vec3 = (0.0, 0.0, 0.0)
        self.torque_sp: Vec3 = (0.0, 0.0, 0.0)
        self.position_sp: Vec3 = (NAN, NAN, NAN)
        self.velocity_sp: Vec3 = (NAN, NAN, NAN)
        self.accel_sp: Vec3 = (NAN, NAN, NAN)
        self.rotor_commands_rad_s: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def _refresh(self) -> None:
        p = self.params
        self._version = p.version
        rk = (p["MC_ROLLRATE_K"], p["MC_PITCHRATE_K"], p["MC_YAWRATE_K"])
        self._rate_gains = RateGains(
            p=(rk[0] * p["MC_ROLLRATE_P"], rk[1] * p["MC_PITCHRATE_P"], rk[2] * p["MC_YAWRATE_P"]),
            i=(rk[0] * p["MC_ROLLRATE_I"], rk[1] * p["MC_PITCHRATE_I"], rk[2] * p["MC_YAWRATE_I"]),
            d=(rk[0] * p["MC_ROLLRATE_D"], rk[1] * p["MC_PITCHRATE_D"], rk[2] * p["MC_YAWRATE_D"]),
            int_lim=(p["MC_RR_INT_LIM"], p["MC_PR_INT_LIM"], p["MC_YR_INT_LIM"]),
        )
        yw = max(p["MC_YAW_WEIGHT"], 1e-4)
        self._att_gains = AttitudeGains(
            p=(p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"] / yw),
            yaw_weight=p["MC_YAW_WEIGHT"],
            rate_max=(
                math.radians(p["MC_ROLLRATE_MAX"]),
                math.radians(p["MC_PITCHRATE_MAX"]),
                math.radians(p["MC_YAWRATE_MAX"]),
            ),
        )
        self._pos_gains = PositionControlGains(
            pos_p=(p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"]),
            vel_p=(p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_P_ACC"], p["MPC_Z_VEL_P_ACC"]),
            vel_i=(p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_Z_VEL_I_ACC"]),
            vel_d=(p["MPC_XY_VEL_D_ACC"], p["MPC_XY_VEL_D_ACC"], p["MPC_Z_VEL_D_ACC"]),
            hover_thrust=p["MPC_THR_HOVER"],
            thr_max=p["MPC_THR_MAX"],
            thr_xy_margin=p["MPC_THR_XY_MARG"],
            tilt_max_rad=math.radians(p["MPC_TILTMAX_AIR"]),
        )

    def _event(self, severity: MavSeverity, text: str) -> None:
        self.events.append((severity, text))
        if len(self.events) > _MAX_EVENTS:  # nobody drains them (e.g. a lockstep harness)
            del self.events[: len(self.events) - _MAX_EVENTS]

    # ------------------------------------------------------------------ queries

    def offboard_signal_ok(self, now_s: float) -> bool:
        """Whether an accepted offboard setpoint is younger than ``COM_OF_LOSS_T``."""
        return self._sp is not None and now_s - self._sp_time <= self.params["COM_OF_LOSS_T"]

    def prearm_failure(self, now_s: float) -> str | None:
        """The first failing pre-arm check for the current mode, ``None`` if arming is allowed."""
        if self.battery_remaining < self.params["BAT_CRIT_THR"]:
            return "battery critically low"
        if self.mode in _ARMING_PREVENTED:
            return f"mode {self.mode.label} does not allow arming"
        if self.mode == FlightMode.OFFBOARD and not self.offboard_signal_ok(now_s):
            return "no offboard signal"
        return None

    @property
    def yaw_sp_rad(self) -> float:
        """Heading setpoint, rad."""
        return self._yaw_sp

    @property
    def landed_state(self) -> LandedState:
        """MAV_LANDED_STATE as EXTENDED_SYS_STATE reports it."""
        if self.landed:
            return LandedState.ON_GROUND
        if self.mode == FlightMode.AUTO_TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode == FlightMode.AUTO_LAND or (
            self.mode == FlightMode.AUTO_RTL and self._rtl_phase == _RtlPhase.LAND
        ):
            return LandedState.LANDING
        return LandedState.IN_AIR

    # ------------------------------------------------------------------ commands

    def arm(self, now_s: float) -> MavResult:
        """Arm after the pre-arm checks (PX4 runs them for every external arm request)."""
        if self.armed:
            return MavResult.ACCEPTED
        reason = self.prearm_failure(now_s)
        if reason is not None:
            self._event(MavSeverity.CRITICAL, f"Arming denied: {reason}")
            return MavResult.TEMPORARILY_REJECTED
        self.armed = True
        self._armed_at = now_s
        self.has_taken_off = False
        self.landed = True
        self._landed_since = now_s
        self.takeoff_state = TakeoffState.DISARMED
        self._pos_ctl.reset()
        self._rate_ctl.reset()
        self._needs_entry = True
        self._event(MavSeverity.INFO, "Armed by external command")
        return MavResult.ACCEPTED

    def disarm(
        self, now_s: float, *, force: bool = False, reason: str = "external command"
    ) -> MavResult:
        """Disarm; refused in the air unless ``force`` (PX4's magic 21196)."""
        if not self.armed:
            return MavResult.ACCEPTED
        if not force and not self.landed:
            self._event(MavSeverity.CRITICAL, "Disarming denied: not landed")
            return MavResult.TEMPORARILY_REJECTED
        self._do_disarm(now_s, reason)
        return MavResult.ACCEPTED

    def _do_disarm(self, now_s: float, reason: str) -> None:
        self.armed = False
        self.takeoff_state = TakeoffState.DISARMED
        self.in_failsafe = False
        self._pending = None
        self.rotor_commands_rad_s = (0.0, 0.0, 0.0, 0.0)
        self.collective_thrust = 0.0
        if self.mode in (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL):
            self.mode = FlightMode.AUTO_LOITER
            self._needs_entry = True
        self._event(MavSeverity.INFO, f"Disarmed by {reason}")

    def terminate(self, now_s: float) -> MavResult:
        """Flight termination: motors off now (DENIED when disarmed, as PX4)."""
        if not self.armed:
            return MavResult.DENIED
        self._do_disarm(now_s, "flight termination")
        return MavResult.ACCEPTED

    def set_mode(self, mode: FlightMode, now_s: float) -> MavResult:
        """Request a flight mode (PX4 allows any mode while disarmed)."""
        if self.armed and mode == FlightMode.OFFBOARD and not self.offboard_signal_ok(now_s):
            self._event(
                MavSeverity.CRITICAL,
                "Switching to mode 'Offboard' is currently not possible: no offboard signal",
            )
            return MavResult.TEMPORARILY_REJECTED
        if mode == FlightMode.AUTO_TAKEOFF:
            return self.takeoff(now_s, None)
        self._change_mode(mode)
        return MavResult.ACCEPTED

    def _change_mode(self, mode: FlightMode) -> None:
        self.mode = mode
        self.in_failsafe = False
        self._pending = None
        self._needs_entry = True

    def takeoff(
        self, now_s: float, altitude_m: float | None, yaw_rad: float | None = None
    ) -> MavResult:
        """AUTO.TAKEOFF to ``altitude_m`` above home (``MIS_TAKEOFF_ALT`` if ``None``)."""
        alt = self.params["MIS_TAKEOFF_ALT"] if altitude_m is None else altitude_m
        if not math.isfinite(alt):
            return MavResult.DENIED
        self._takeoff_alt = max(alt, 1.0)
        self._takeoff_yaw = yaw_rad
        self._change_mode(FlightMode.AUTO_TAKEOFF)
        return MavResult.ACCEPTED

    def land(self, now_s: float) -> MavResult:
        """AUTO.LAND at the current position."""
        self._change_mode(FlightMode.AUTO_LAND)
        return MavResult.ACCEPTED

    def return_to_launch(self, now_s: float) -> MavResult:
        """AUTO.RTL: climb to ``RTL_RETURN_ALT``, fly home, descend, land."""
        self._change_mode(FlightMode.AUTO_RTL)
        return MavResult.ACCEPTED

    def reposition(self, now_s: float, target_ned_m: Vec3, yaw_rad: float | None) -> MavResult:
        """DO_REPOSITION: hold (AUTO.LOITER) at a new point, flown to at cruise speed."""
        if not all(math.isfinite(v) for v in target_ned_m):
            return MavResult.DENIED
        self._change_mode(FlightMode.AUTO_LOITER)
        self._reposition = (target_ned_m, yaw_rad)
        return MavResult.ACCEPTED

    def submit_setpoint(
        self,
        sp: PositionTarget | AttitudeTarget,
        now_s: float,
        limits: SetpointLimits = SETPOINT_LIMITS,
    ) -> SetpointResult:
        """Record an offboard setpoint (any mode; used in OFFBOARD, refreshes the signal)."""
        if not sp.is_finite:
            return SetpointResult.NOT_FINITE
        if isinstance(sp, PositionTarget):
            groups = (
                (sp.position_ned_m, limits.position_m),
                (sp.velocity_ned_m_s, limits.velocity_m_s),
                (sp.accel_ned_m_s2, limits.accel_m_s2),
            )
            if all(g is None for g, _ in groups):
                return SetpointResult.EMPTY
            for g, lim in groups:
                if g is not None and any(abs(c) > lim for c in g):
                    return SetpointResult.OUT_OF_RANGE
            if sp.yaw_rad is not None and abs(sp.yaw_rad) > limits.angle_rad:
                return SetpointResult.OUT_OF_RANGE
            if sp.yaw_rate_rad_s is not None and abs(sp.yaw_rate_rad_s) > limits.rate_rad_s:
                return SetpointResult.OUT_OF_RANGE
        else:
            if sp.q_wxyz is None and sp.body_rates_rad_s is None:
                return SetpointResult.EMPTY
            if sp.q_wxyz is not None:
                n = math.sqrt(sum(c * c for c in sp.q_wxyz))
                if abs(n - 1.0) > limits.quat_norm_tolerance:
                    return SetpointResult.OUT_OF_RANGE
            if sp.body_rates_rad_s is not None and any(
                abs(c) > limits.rate_rad_s for c in sp.body_rates_rad_s
            ):
                return SetpointResult.OUT_OF_RANGE
        was_ok = self.offboard_signal_ok(now_s)
        self._sp = sp
        self._sp_time = now_s
        if self.mode == FlightMode.OFFBOARD and not was_ok:
            self._needs_entry = True
        return SetpointResult.ACCEPTED

    def reset_hovering(
        self,
        now_s: float,
        estimate: Estimate,
        mode: FlightMode = FlightMode.AUTO_LOITER,
        true_hover_thrust: float | None = None,
    ) -> None:
        """Put the autopilot in the state a completed takeoff ends in, at ``estimate``.

        Armed, in the air, takeoff state FLIGHT, holding the current position and heading in
        ``mode`` (in OFFBOARD, setpoints must then arrive within ``COM_OF_LOSS_T``). The
        vertical velocity integrator is preset so that the thrust equals
        ``true_hover_thrust`` (default ``MPC_THR_HOVER``): no transient.
        """
        self._reset_state()
        self._refresh()
        self.armed = True
        self._armed_at = now_s
        self.has_taken_off = True
        self.landed = False
        self.takeoff_state = TakeoffState.FLIGHT
        self.mode = mode
        pos, q = estimate.position_ned_m, estimate.q_wxyz
        self._target = pos
        self._yaw_sp = quat_to_euler(q)[2]
        self._ref.reset(pos, (0.0, 0.0, 0.0))
        self._needs_entry = False
        ht = self._pos_gains.hover_thrust
        t_true = ht if true_hover_thrust is None else true_hover_thrust
        self._pos_ctl.reset()
        self._pos_ctl.vel_int[2] = GRAVITY_M_S2 * (1.0 - t_true / ht)
        self.collective_thrust = t_true
        self.q_sp = quat_from_yaw(self._yaw_sp)

    # ------------------------------------------------------------------ the loop

    def due(self, now_s: float) -> bool:
        """Whether :meth:`update` at ``now_s`` would run a controller (else it holds)."""
        return now_s >= self._next_inner - 1e-9

    def update(self, now_s: float, est: Estimate) -> tuple[float, float, float, float]:
        """Run the controllers due at time ``now_s``; returns rotor speed commands, rad/s."""
        if now_s < self._next_inner - 1e-9:
            return self.rotor_commands_rad_s  # held between rate-loop samples
        self._next_inner = max(self._next_inner + self._inner_dt, now_s)
        if self.params.version != self._version:
            self._refresh()
        dt_in = 0.0 if self._last_inner is None else now_s - self._last_inner
        self._last_inner = now_s
        # Angular acceleration for the rate D term (finite difference, 30 Hz low-pass).
        rates = est.rates_frd_rad_s
        pr = self._prev_rates
        if pr is not None and dt_in > 0.0:
            alpha = dt_in / (dt_in + _GYRO_D_TAU_S)
            aa = self._ang_acc
            inv = 1.0 / dt_in
            aa[0] += alpha * ((rates[0] - pr[0]) * inv - aa[0])
            aa[1] += alpha * ((rates[1] - pr[1]) * inv - aa[1])
            aa[2] += alpha * ((rates[2] - pr[2]) * inv - aa[2])
        self._prev_rates = rates

        if now_s >= self._next_outer - 1e-9:
            dt_out = self._outer_dt if self._last_outer is None else now_s - self._last_outer
            self._last_outer = now_s
            if self._next_outer == -math.inf or now_s - self._next_outer > 10 * self._outer_dt:
                self._next_outer = now_s
            self._next_outer += self._outer_dt
            self._outer(now_s, est, max(dt_out, 1e-6))

        if not self.armed:
            self._rate_ctl.reset()
            self.rotor_commands_rad_s = (0.0, 0.0, 0.0, 0.0)
            return self.rotor_commands_rad_s
        if not self._rate_mode and now_s >= self._next_att - 1e-9:
            self._next_att = max(self._next_att + self._att_dt, now_s)
            self.rates_sp = attitude_rate_setpoint(
                est.q_wxyz, self.q_sp, self.yawspeed_ff, self._att_gains
            )
        idle = self.collective_thrust <= 0.0 and not self._rate_mode
        if idle:
            self._rate_ctl.reset()
            torque = (0.0, 0.0, 0.0)
        else:
            torque = self._rate_ctl.update(
                rates,
                self.rates_sp,
                self._ang_acc,
                self._rate_gains,
                dt_in,
                self.landed,
                self._sat_pos,
                self._sat_neg,
            )
        self.torque_sp = torque
        mix = mix_quad_x(self.collective_thrust, torque)
        self._sat_pos, self._sat_neg = mix.saturated_pos, mix.saturated_neg
        w_max, w_idle = self._w_max, self._w_idle
        f0, f1, f2, f3 = mix.thrust_fractions
        sq = math.sqrt
        self.rotor_commands_rad_s = cmd = (
            max(w_max * sq(f0), w_idle),
            max(w_max * sq(f1), w_idle),
            max(w_max * sq(f2), w_idle),
            max(w_max * sq(f3), w_idle),
        )
        return cmd

    # ------------------------------------------------------------------ outer loop

    def _outer(self, now: float, est: Estimate, dt: float) -> None:
        p = self.params
        vel = est.velocity_ned_m_s
        # Velocity derivative (PX4 MPC_VELD_LP low-pass).
        pv = self._prev_vel
        if pv is not None:
            fc = p["MPC_VELD_LP"]
            alpha = 1.0 if fc <= 0.0 else dt / (dt + 1.0 / (2.0 * math.pi * fc))
            vd = self._vel_dot
            inv = 1.0 / dt
            vd[0] += alpha * ((vel[0] - pv[0]) * inv - vd[0])
            vd[1] += alpha * ((vel[1] - pv[1]) * inv - vd[1])
            vd[2] += alpha * ((vel[2] - pv[2]) * inv - vd[2])
        self._prev_vel = vel

        self._land_detector(now, vel)
        if self.armed:
            self._auto_disarm(now)
        if self.armed:
            self._failsafe(now, est)
        if self._needs_entry:
            self._enter_mode(now, est)
            self._needs_entry = False

        if not self.armed:
            self.collective_thrust = 0.0
            self._pos_ctl.reset()
            self._rate_mode = False
            self.position_sp = self.velocity_sp = self.accel_sp = (NAN, NAN, NAN)
            return

        sp = self._sp if self.mode == FlightMode.OFFBOARD and self.offboard_signal_ok(now) else None
        if isinstance(sp, AttitudeTarget):
            self._attitude_offboard(sp, est)
            return
        self._rate_mode = False
        pos_sp, vel_sp, acc_sp, want_takeoff = self._navigate(now, est, sp, dt)
        self._takeoff_fsm(now, want_takeoff)
        g = self._pos_gains
        if self.takeoff_state < TakeoffState.RAMPUP:
            # On the ground, not taking off: idle thrust, level, integrators reset.
            self._pos_ctl.reset()
            self.collective_thrust = 0.0
            self.q_sp = quat_from_yaw(quat_to_euler(est.q_wxyz)[2])
            self.yawspeed_ff = NAN
            self.position_sp, self.velocity_sp, self.accel_sp = pos_sp, vel_sp, acc_sp
            return
        up = p["MPC_Z_VEL_MAX_UP"]
        if self.mode == FlightMode.AUTO_TAKEOFF:
            up = min(up, p["MPC_TKO_SPEED"])
        flying = self.takeoff_state == TakeoffState.FLIGHT
        if not flying:
            up = self._ramp(dt, up)
            if self.landed:
                # Still on the ground during the ramp: the velocity error cannot be acted
                # on, so it must not wind the integrator up (it would overshoot later).
                self._pos_ctl.reset()
        thr = self._pos_ctl.update(
            est.position_ned_m,
            vel,
            self._vel_dot,
            pos_sp,
            vel_sp,
            acc_sp,
            g,
            p["MPC_XY_VEL_MAX"],
            up,
            p["MPC_Z_VEL_MAX_DN"],
            p["MPC_THR_MIN"] if flying else 0.0,
            dt,
        )
        self.position_sp, self.velocity_sp, self.accel_sp = pos_sp, vel_sp, acc_sp
        self.q_sp, self.collective_thrust = thrust_to_attitude(thr, self._yaw_sp)

    def _attitude_offboard(self, sp: AttitudeTarget, est: Estimate) -> None:
        self.position_sp = self.velocity_sp = self.accel_sp = (NAN, NAN, NAN)
        if self.takeoff_state < TakeoffState.FLIGHT and sp.thrust > 0.0:
            self.takeoff_state = TakeoffState.FLIGHT
        self.collective_thrust = min(max(sp.thrust, 0.0), self.params["MPC_THR_MAX"])
        if sp.q_wxyz is not None:
            w, x, y, z = sp.q_wxyz
            n = math.sqrt(w * w + x * x + y * y + z * z)
            self.q_sp = (w / n, x / n, y / n, z / n)
            self.yawspeed_ff = NAN if sp.body_rates_rad_s is None else sp.body_rates_rad_s[2]
            self._rate_mode = False
            self._yaw_sp = quat_to_euler(self.q_sp)[2]
        else:
            assert sp.body_rates_rad_s is not None
            lim = self._att_gains.rate_max
            r = sp.body_rates_rad_s
            self.rates_sp = tuple(  # type: ignore[assignment]
                min(max(r[k], -lim[k]), lim[k]) for k in range(3)
            )
            self._rate_mode = True
            self._yaw_sp = quat_to_euler(est.q_wxyz)[2]

    def _ramp(self, dt: float, speed_up: float) -> float:
        """PX4 takeoff ramp: the upward speed limit rises from -g/MPC_Z_VEL_P_ACC."""
        init = -GRAVITY_M_S2 / self.params["MPC_Z_VEL_P_ACC"]
        ramp_t = self.params["MPC_TKO_RAMP_T"]
        if self.takeoff_state != TakeoffState.RAMPUP:
            return speed_up
        self._ramp_progress = 1.0 if ramp_t <= dt else self._ramp_progress + dt / ramp_t
        if self._ramp_progress >= 1.0:
            self.takeoff_state = TakeoffState.FLIGHT
            return speed_up
        return init + (speed_up - init) * self._ramp_progress

    def _takeoff_fsm(self, now: float, want_takeoff: bool) -> None:
        st = self.takeoff_state
        if not self.armed:
            self.takeoff_state = TakeoffState.DISARMED
            return
        if st == TakeoffState.DISARMED:
            self.takeoff_state = TakeoffState.SPOOLUP
            self._spoolup_at = now
            st = self.takeoff_state
        if st == TakeoffState.SPOOLUP and now - self._spoolup_at >= self.params["MPC_SPOOLUP_TIME"]:
            self.takeoff_state = st = TakeoffState.READY_FOR_TAKEOFF
        if st == TakeoffState.READY_FOR_TAKEOFF and want_takeoff:
            self.takeoff_state = TakeoffState.RAMPUP
            self._ramp_progress = 0.0
        elif st == TakeoffState.FLIGHT and self.landed:
            self.takeoff_state = TakeoffState.READY_FOR_TAKEOFF
        if self.takeoff_state < TakeoffState.RAMPUP and not self.landed:
            self.takeoff_state = TakeoffState.FLIGHT

    # ------------------------------------------------------------------ navigator

    def _enter_mode(self, now: float, est: Estimate) -> None:
        pos, vel = est.position_ned_m, est.velocity_ned_m_s
        yaw = quat_to_euler(est.q_wxyz)[2]
        self._yaw_sp = yaw
        self._ref.reset(pos, vel if not self.landed else (0.0, 0.0, 0.0))
        brake = self._braking_point(pos, vel)
        mode = self.mode
        self._land_vz = vel[2]
        if mode in (FlightMode.AUTO_LOITER, FlightMode.POSCTL, FlightMode.OFFBOARD):
            repo = self._reposition
            if mode == FlightMode.AUTO_LOITER and repo is not None:
                self._target = repo[0]
                if repo[1] is not None:
                    self._yaw_sp = repo[1]
                self._reposition = None
            else:
                self._target = brake if not self.landed else pos
        elif mode == FlightMode.AUTO_TAKEOFF:
            alt = self._takeoff_alt
            if alt is None:
                alt = self.params["MIS_TAKEOFF_ALT"]
            target_d = self.home_ned_m[2] - alt
            base = brake if not self.landed else pos
            self._target = (
                base[0],
                base[1],
                min(target_d, base[2]) if not self.landed else target_d,
            )
            if self._takeoff_yaw is not None:
                self._yaw_sp = self._takeoff_yaw
        elif mode == FlightMode.AUTO_LAND:
            self._target = (brake[0], brake[1], NAN)
        elif mode == FlightMode.AUTO_RTL:
            self._rtl_phase = _RtlPhase.CLIMB
            self._rtl_phase_since = now
            self._target = self._rtl_target(brake)

    def _braking_point(self, pos: Vec3, vel: Vec3) -> Vec3:
        a_xy = self.params["MPC_ACC_HOR"]
        sxy = math.hypot(vel[0], vel[1])
        k = sxy / (2.0 * a_xy)
        a_z = self.params["MPC_ACC_DOWN_MAX"] if vel[2] > 0 else self.params["MPC_ACC_UP_MAX"]
        return (pos[0] + vel[0] * k, pos[1] + vel[1] * k, pos[2] + vel[2] * abs(vel[2]) / (2 * a_z))

    def _altitude(self, pos: Vec3) -> float:
        return self.home_ned_m[2] - pos[2]

    def _rtl_target(self, here: Vec3) -> Vec3:
        p = self.params
        h = self.home_ned_m
        ph = self._rtl_phase
        if ph == _RtlPhase.CLIMB:
            return (here[0], here[1], min(here[2], h[2] - p["RTL_RETURN_ALT"]))
        if ph == _RtlPhase.RETURN:
            return (h[0], h[1], self._target[2])
        if ph in (_RtlPhase.DESCEND, _RtlPhase.LOITER):
            return (h[0], h[1], max(self._target[2], h[2] - p["RTL_DESCEND_ALT"]))
        return (h[0], h[1], NAN)

    def _reached(self, pos: Vec3, target: Vec3) -> bool:
        p = self.params
        ref = self._ref.pos
        if math.hypot(ref[0] - target[0], ref[1] - target[1]) > 0.05:
            return False
        if _finite(target[2]) and abs(ref[2] - target[2]) > 0.05:
            return False
        ok_xy = math.hypot(pos[0] - target[0], pos[1] - target[1]) <= p["NAV_ACC_RAD"]
        ok_z = not _finite(target[2]) or abs(pos[2] - target[2]) <= p["NAV_MC_ALT_RAD"]
        return ok_xy and ok_z

    def _land_speed(self, pos: Vec3) -> float:
        p = self.params
        alt = self._altitude(pos)
        a1, a2 = p["MPC_LAND_ALT1"], p["MPC_LAND_ALT2"]
        fast, slow = p["MPC_Z_VEL_MAX_DN"], p["MPC_LAND_SPEED"]
        if alt >= a1:
            return fast
        if alt <= a2 or a1 <= a2:
            return slow
        return slow + (fast - slow) * (alt - a2) / (a1 - a2)

    def _navigate(
        self, now: float, est: Estimate, sp: PositionTarget | None, dt: float
    ) -> tuple[Vec3, Vec3, Vec3, bool]:
        """Setpoint (pos, vel, acc; nan = uncontrolled) of the mode, and want-takeoff."""
        p = self.params
        pos = est.position_ned_m
        mode = self.mode
        if mode == FlightMode.OFFBOARD and sp is not None:
            ps = sp.position_ned_m or (NAN, NAN, NAN)
            vs = sp.velocity_ned_m_s or (NAN, NAN, NAN)
            acs = sp.accel_ned_m_s2 or (NAN, NAN, NAN)
            if sp.yaw_rad is not None:
                self._yaw_sp = wrap_pi(sp.yaw_rad)
                self.yawspeed_ff = NAN if sp.yaw_rate_rad_s is None else sp.yaw_rate_rad_s
            elif sp.yaw_rate_rad_s is not None:
                self._yaw_sp = wrap_pi(self._yaw_sp + sp.yaw_rate_rad_s * dt)
                self.yawspeed_ff = sp.yaw_rate_rad_s
            else:
                self.yawspeed_ff = NAN
            want = (
                (_finite(ps[2]) and ps[2] < pos[2] - 0.2)
                or (_finite(vs[2]) and vs[2] < -0.3)
                or (not _finite(ps[2]) and not _finite(vs[2]) and _finite(acs[2]) and acs[2] < -0.3)
            )
            self._ref.reset(pos, est.velocity_ned_m_s)
            return ps, vs, acs, want
        self.yawspeed_ff = NAN
        target = self._target
        vz_target = 0.0
        want = False
        if mode == FlightMode.AUTO_TAKEOFF:
            want = True
            if not self.landed and self._reached(pos, target):
                self._event(MavSeverity.INFO, "Takeoff complete")
                self.mode = FlightMode.AUTO_LOITER
        elif mode == FlightMode.AUTO_LAND:
            vz_target = self._land_speed(pos)
        elif mode == FlightMode.AUTO_RTL:
            vz_target = self._rtl_step(now, pos)
            target = self._target
            want = False
        if self.landed and mode != FlightMode.AUTO_TAKEOFF:
            # On the ground outside takeoff: stay put.
            self._ref.reset(pos, (0.0, 0.0, 0.0))
            return pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), False
        if self.takeoff_state != TakeoffState.FLIGHT:
            # Spool-up and thrust ramp: position setpoint at the target, no feed-forward
            # (the ramped climb-rate limit shapes the lift-off, as in PX4); the reference
            # follows the vehicle and takes over once flying.
            self._ref.reset(pos, est.velocity_ned_m_s)
            return target, (NAN, NAN, NAN), (NAN, NAN, NAN), want
        v_xy = p["MPC_XY_CRUISE"]
        v_up = p["MPC_TKO_SPEED"] if mode == FlightMode.AUTO_TAKEOFF else p["MPC_Z_VEL_MAX_UP"]
        rp, rv, ra = self._ref.step(
            target,
            vz_target,
            v_xy,
            p["MPC_ACC_HOR"],
            v_up,
            p["MPC_Z_VEL_MAX_DN"],
            p["MPC_ACC_UP_MAX"],
            p["MPC_ACC_DOWN_MAX"],
            dt,
        )
        if not _finite(target[2]):
            # Descending by velocity (land): no vertical position setpoint.
            rp = (rp[0], rp[1], NAN)
        return rp, rv, ra, want

    def _rtl_step(self, now: float, pos: Vec3) -> float:
        p = self.params
        ph = self._rtl_phase
        if ph == _RtlPhase.LAND:
            return self._land_speed(pos)
        if self._reached(pos, self._target):
            if ph == _RtlPhase.LOITER:
                delay = p["RTL_LAND_DELAY"]
                if delay < 0.0 or now - self._rtl_phase_since < delay:
                    return 0.0
            nxt = _RtlPhase(ph + 1)
            self._rtl_phase = nxt
            self._rtl_phase_since = now
            if nxt == _RtlPhase.LAND:
                self._event(MavSeverity.INFO, "RTL: landing")
            self._target = self._rtl_target(self._target)
            if nxt == _RtlPhase.LAND:
                return self._land_speed(pos)
        return 0.0

    # ------------------------------------------------------------------ detectors

    def _land_detector(self, now: float, vel: Vec3) -> None:
        p = self.params
        if not self.armed:
            self.landed = True
            self._contact_since = None
            self._air_since = None
            return
        contact = (
            abs(vel[2]) < p["LNDMC_Z_VEL_MAX"]
            and math.hypot(vel[0], vel[1]) < p["LNDMC_XY_VEL_MAX"]
            and self.collective_thrust < 0.9 * p["MPC_THR_HOVER"]
        )
        if self.landed:
            if contact:
                self._air_since = None
            else:
                if self._air_since is None:
                    self._air_since = now
                if now - self._air_since >= 0.3 * p["LNDMC_TRIG_TIME"]:
                    self.landed = False
                    self._contact_since = None
                    if not self.has_taken_off:
                        self.has_taken_off = True
                        self._event(MavSeverity.INFO, "Takeoff detected")
        else:
            if not contact:
                self._contact_since = None
            else:
                if self._contact_since is None:
                    self._contact_since = now
                if now - self._contact_since >= p["LNDMC_TRIG_TIME"]:
                    self.landed = True
                    self._landed_since = now
                    self._air_since = None
                    self._event(MavSeverity.INFO, "Landing detected")

    def _auto_disarm(self, now: float) -> None:
        p = self.params
        if not self.landed:
            return
        if self.has_taken_off:
            t = p["COM_DISARM_LAND"]
            if t > 0.0 and now - self._landed_since >= t:
                self._do_disarm(now, "auto disarm after landing")
        else:
            t = p["COM_DISARM_PRFLT"]
            if t > 0.0 and now - self._armed_at >= t:
                self._do_disarm(now, "auto disarm: no takeoff")

    def _failsafe(self, now: float, est: Estimate) -> None:
        if self._pending is not None:
            action, at = self._pending
            if now >= at:
                self._pending = None
                if action == 3:
                    self.mode = FlightMode.AUTO_RTL
                    self._enter_mode(now, est)
                elif action == 4:
                    self.mode = FlightMode.AUTO_LAND
                    self._enter_mode(now, est)
                else:
                    self._do_disarm(now, "failsafe")
            return
        if self.mode != FlightMode.OFFBOARD or self.offboard_signal_ok(now):
            return
        action = int(self.params["COM_OBL_RC_ACT"])
        self._event(MavSeverity.CRITICAL, "Failsafe activated: no offboard signal, holding")
        self.mode = FlightMode.AUTO_LOITER
        self.in_failsafe = True
        self._enter_mode(now, est)
        if action not in _FAILSAFE_HOLD_ACTIONS:
            self._pending = (action, now + self.params["COM_FAIL_ACT_T"])
