"""Physical parameters of the simulated quadrotor and of the wind, with units.

These dataclasses are the ``[vehicle_model]`` and ``[wind]`` sections of a scenario file
(``tcpf_core.scenario``); every field documents its unit. The defaults describe a 1.5 kg
quadrotor of the 3DR Iris class (the PX4 SITL reference airframe).
"""

from __future__ import annotations

from dataclasses import dataclass

from tcpf_core.config import FieldError

__all__ = ["Gust", "QuadrotorParams", "TurbulenceParams", "WindParams"]


def _positive(name: str, value: float) -> None:
    if not value > 0.0:
        raise FieldError(name, f"must be > 0 (got {value})")


def _non_negative(name: str, value: float) -> None:
    if not value >= 0.0:
        raise FieldError(name, f"must be >= 0 (got {value})")


@dataclass(frozen=True)
class QuadrotorParams:
    """Rigid-body, rotor and drag parameters of one quadrotor (X configuration)."""

    mass_kg: float = 1.5
    """Total mass, kg."""
    inertia_kg_m2: tuple[float, float, float] = (0.029125, 0.029125, 0.055225)
    """Principal moments of inertia (body x forward, y right, z down), kg m²."""
    arm_length_m: float = 0.25
    """Distance from the centre of mass to each rotor axis, m."""
    thrust_coeff_n_s2: float = 5.84e-6
    """Rotor thrust per squared rotor speed, N/(rad/s)²."""
    torque_coeff_m: float = 0.06
    """Rotor drag torque per unit thrust (yaw moment arm), m."""
    rotor_speed_max_rad_s: float = 1100.0
    """Maximum rotor speed, rad/s."""
    rotor_speed_min_rad_s: float = 100.0
    """Idle rotor speed while armed, rad/s."""
    motor_time_constant_s: float = 0.02
    """First-order lag of rotor speed to its command, s."""
    linear_drag_n_s_m: tuple[float, float, float] = (0.10, 0.10, 0.15)
    """Body-frame linear aerodynamic drag per unit airspeed, N/(m/s)."""
    rotor_drag_coeff_s: float = 8.0e-5
    """Induced rotor drag: in-plane force per (airspeed x rotor speed), N/((m/s)(rad/s))."""
    battery_capacity_mah: float = 5000.0
    """Battery capacity, mAh (drives BATTERY_STATUS and SYS_STATUS)."""
    battery_cells: int = 4
    """Series cells of the LiPo battery."""
    battery_hover_current_a: float = 16.0
    """Battery current drawn by the motors at hover thrust, A (scales as thrust^1.5)."""
    battery_avionics_current_a: float = 0.5
    """Battery current drawn by the avionics, armed or not, A."""
    battery_resistance_ohm: float = 0.02
    """Internal resistance of the battery pack (voltage sag under load), Ω."""

    def __post_init__(self) -> None:
        _positive("mass_kg", self.mass_kg)
        for i, v in enumerate(self.inertia_kg_m2):
            _positive(f"inertia_kg_m2[{i}]", v)
        _positive("arm_length_m", self.arm_length_m)
        _positive("thrust_coeff_n_s2", self.thrust_coeff_n_s2)
        _non_negative("torque_coeff_m", self.torque_coeff_m)
        _positive("rotor_speed_max_rad_s", self.rotor_speed_max_rad_s)
        _non_negative("rotor_speed_min_rad_s", self.rotor_speed_min_rad_s)
        if self.rotor_speed_min_rad_s >= self.rotor_speed_max_rad_s:
            raise FieldError(
                "rotor_speed_min_rad_s",
                f"must be < rotor_speed_max_rad_s ({self.rotor_speed_max_rad_s})",
            )
        _positive("motor_time_constant_s", self.motor_time_constant_s)
        for i, v in enumerate(self.linear_drag_n_s_m):
            _non_negative(f"linear_drag_n_s_m[{i}]", v)
        _non_negative("rotor_drag_coeff_s", self.rotor_drag_coeff_s)
        _positive("battery_capacity_mah", self.battery_capacity_mah)
        if self.battery_cells < 1:
            raise FieldError("battery_cells", f"must be >= 1 (got {self.battery_cells})")
        _non_negative("battery_hover_current_a", self.battery_hover_current_a)
        _non_negative("battery_avionics_current_a", self.battery_avionics_current_a)
        _non_negative("battery_resistance_ohm", self.battery_resistance_ohm)
        max_thrust = 4.0 * self.thrust_coeff_n_s2 * self.rotor_speed_max_rad_s**2
        if max_thrust <= self.mass_kg * 9.80665:
            raise FieldError(
                "thrust_coeff_n_s2",
                f"maximum thrust {max_thrust:.1f} N cannot lift {self.mass_kg} kg",
            )


@dataclass(frozen=True)
class Gust:
    """A discrete (1 - cos) gust added to the wind."""

    start_s: float
    """Mission time at which the gust starts, s."""
    duration_s: float
    """Length of the gust, s."""
    peak_enu_m_s: tuple[float, float, float]
    """Peak gust velocity in the scenario ENU frame, m/s."""

    def __post_init__(self) -> None:
        _non_negative("start_s", self.start_s)
        _positive("duration_s", self.duration_s)


@dataclass(frozen=True)
class TurbulenceParams:
    """Dryden continuous turbulence (low-altitude form, MIL-F-8785C)."""

    intensity_m_s: float = 0.0
    """RMS turbulence velocity σ, m/s (0 disables turbulence)."""
    length_scale_m: float = 50.0
    """Turbulence length scale L, m."""
    reference_airspeed_m_s: float = 5.0
    """Speed V that turns the spatial Dryden spectra into time (frozen turbulence, τ = L/V),
    m/s; the steady wind speed is used instead when it is larger."""

    def __post_init__(self) -> None:
        _non_negative("intensity_m_s", self.intensity_m_s)
        _positive("length_scale_m", self.length_scale_m)
        _positive("reference_airspeed_m_s", self.reference_airspeed_m_s)


@dataclass(frozen=True)
class WindParams:
    """Wind acting on every vehicle: steady + discrete gusts + Dryden turbulence."""

    steady_enu_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Steady wind velocity in the scenario ENU frame (the air's motion), m/s."""
    gusts: tuple[Gust, ...] = ()
    """Discrete gusts, each a [[wind.gusts]] table."""
    turbulence: TurbulenceParams = TurbulenceParams()
    """Dryden turbulence, a [wind.turbulence] table."""
    seed: int = 0
    """Seed of the turbulence noise; each vehicle draws from (seed, vehicle id)."""
