"""The autopilot's parameters: PX4 names, types, units, ranges, and a store that validates sets.

The MAVLink parameter protocol (PARAM_REQUEST_LIST / READ / SET) and the direct API both go
through :class:`ParameterStore`; the autopilot rebuilds its gains whenever
:attr:`ParameterStore.version` changes, so a set takes effect at the next control step.

Defaults are PX4's (v1.14/v1.15 multicopter) except where this airframe is tuned differently;
:data:`PX4_DEFAULTS_CHANGED` lists those deviations, and ``docs/sim_vehicles.md`` tabulates them.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from enum import Enum
from typing import Literal

from sim_vehicles.dynamics import hover_thrust_fraction
from tcpf_core.vehicle_model import QuadrotorParams

__all__ = [
    "PARAMETER_TABLE_BEGIN",
    "PARAMETER_TABLE_END",
    "PX4_DEFAULTS_CHANGED",
    "ParamSetResult",
    "ParamSpec",
    "ParameterStore",
    "default_param_specs",
    "parameter_reference_markdown",
]

PARAMETER_TABLE_BEGIN = "<!-- BEGIN generated parameter table -->"
"""Marker before the generated table in ``docs/sim_vehicles.md``."""
PARAMETER_TABLE_END = "<!-- END generated parameter table -->"
"""Marker after it."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter."""

    name: str
    """PX4 name (at most 16 characters, the PARAM_VALUE id)."""
    default: float
    """Default value (an integral value for ``kind == "int"``)."""
    kind: Literal["float", "int"]
    """MAV_PARAM_TYPE_REAL32 or MAV_PARAM_TYPE_INT32."""
    minimum: float
    """Smallest accepted value."""
    maximum: float
    """Largest accepted value."""
    unit: str
    """Unit, as PX4 documents it."""
    description: str
    """What it does here."""
    read_only: bool = False
    """Whether PARAM_SET is refused."""

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16:
            raise ValueError(f"parameter name {self.name!r} must have 1..16 characters")
        if not self.minimum <= self.default <= self.maximum:
            raise ValueError(f"{self.name}: default {self.default} outside its range")


class ParamSetResult(Enum):
    """Outcome of :meth:`ParameterStore.set`."""

    OK = "ok"
    UNKNOWN = "unknown parameter"
    READ_ONLY = "read-only parameter"
    NOT_FINITE = "value is not finite"
    OUT_OF_RANGE = "value outside the parameter's range"
    NOT_INTEGER = "integer parameter given a fractional value"


PX4_DEFAULTS_CHANGED: dict[str, float] = {
    "MPC_THR_HOVER": 0.5,
    "MPC_XY_P": 0.95,
    "MPC_XY_VEL_P_ACC": 1.8,
    "MPC_XY_VEL_I_ACC": 0.4,
}
"""PX4's default of every parameter whose default differs here (name → PX4 default)."""


def _f(
    name: str, default: float, lo: float, hi: float, unit: str, desc: str, ro: bool = False
) -> ParamSpec:
    return ParamSpec(name, float(default), "float", float(lo), float(hi), unit, desc, ro)


def _i(
    name: str, default: int, lo: int, hi: int, unit: str, desc: str, ro: bool = False
) -> ParamSpec:
    return ParamSpec(name, float(default), "int", float(lo), float(hi), unit, desc, ro)


def default_param_specs(model: QuadrotorParams, sys_id: int) -> tuple[ParamSpec, ...]:
    """Every parameter of a vehicle, sorted by name as PX4 lists them.

    Parameters
    ----------
    model
        The airframe (sets the default hover thrust).
    sys_id
        MAVLink system id (the read-only ``MAV_SYS_ID``).
    """
    hover = round(hover_thrust_fraction(model), 3)
    specs = [
        # Rate controller (mc_rate_control).
        _f("MC_ROLLRATE_P", 0.15, 0.01, 0.5, "", "Roll rate P gain"),
        _f("MC_ROLLRATE_I", 0.2, 0.0, 1.0, "", "Roll rate I gain"),
        _f("MC_ROLLRATE_D", 0.003, 0.0, 0.01, "", "Roll rate D gain"),
        _f("MC_ROLLRATE_K", 1.0, 0.01, 5.0, "", "Roll rate controller gain (scales P, I, D)"),
        _f("MC_RR_INT_LIM", 0.3, 0.0, 1.0, "", "Roll rate integrator limit"),
        _f("MC_PITCHRATE_P", 0.15, 0.01, 0.6, "", "Pitch rate P gain"),
        _f("MC_PITCHRATE_I", 0.2, 0.0, 1.0, "", "Pitch rate I gain"),
        _f("MC_PITCHRATE_D", 0.003, 0.0, 0.01, "", "Pitch rate D gain"),
        _f("MC_PITCHRATE_K", 1.0, 0.01, 5.0, "", "Pitch rate controller gain"),
        _f("MC_PR_INT_LIM", 0.3, 0.0, 1.0, "", "Pitch rate integrator limit"),
        _f("MC_YAWRATE_P", 0.2, 0.0, 0.6, "", "Yaw rate P gain"),
        _f("MC_YAWRATE_I", 0.1, 0.0, 1.0, "", "Yaw rate I gain"),
        _f("MC_YAWRATE_D", 0.0, 0.0, 0.01, "", "Yaw rate D gain"),
        _f("MC_YAWRATE_K", 1.0, 0.01, 5.0, "", "Yaw rate controller gain"),
        _f("MC_YR_INT_LIM", 0.3, 0.0, 1.0, "", "Yaw rate integrator limit"),
        _f("MC_ROLLRATE_MAX", 220.0, 0.0, 1800.0, "deg/s", "Max roll rate"),
        _f("MC_PITCHRATE_MAX", 220.0, 0.0, 1800.0, "deg/s", "Max pitch rate"),
        _f("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0, "deg/s", "Max yaw rate"),
        # Attitude controller (mc_att_control).
        _f("MC_ROLL_P", 6.5, 0.0, 12.0, "1/s", "Roll P gain"),
        _f("MC_PITCH_P", 6.5, 0.0, 12.0, "1/s", "Pitch P gain"),
        _f("MC_YAW_P", 2.8, 0.0, 5.0, "1/s", "Yaw P gain"),
        _f("MC_YAW_WEIGHT", 0.4, 0.0, 1.0, "", "Yaw weight against roll/pitch"),
        # Position controller (mc_pos_control).
        _f("MPC_XY_P", 1.5, 0.0, 2.0, "1/s", "Horizontal position P gain"),
        _f("MPC_Z_P", 1.0, 0.0, 2.0, "1/s", "Vertical position P gain"),
        _f("MPC_XY_VEL_P_ACC", 4.0, 1.2, 5.0, "1/s", "Horizontal velocity P gain"),
        _f("MPC_XY_VEL_I_ACC", 2.0, 0.0, 60.0, "1/s^2", "Horizontal velocity I gain"),
        _f("MPC_XY_VEL_D_ACC", 0.2, 0.1, 2.0, "", "Horizontal velocity D gain"),
        _f("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0, "1/s", "Vertical velocity P gain"),
        _f("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0, "1/s^2", "Vertical velocity I gain"),
        _f("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, "", "Vertical velocity D gain"),
        _f("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "m/s", "Max horizontal velocity"),
        _f("MPC_XY_CRUISE", 5.0, 3.0, 20.0, "m/s", "Horizontal speed in auto modes"),
        _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s", "Max ascent velocity"),
        _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s", "Max descent velocity"),
        _f("MPC_ACC_HOR", 3.0, 2.0, 15.0, "m/s^2", "Horizontal acceleration in auto modes"),
        _f("MPC_ACC_UP_MAX", 4.0, 2.0, 15.0, "m/s^2", "Upward acceleration in auto modes"),
        _f("MPC_ACC_DOWN_MAX", 3.0, 2.0, 15.0, "m/s^2", "Downward acceleration in auto modes"),
        _f("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "deg", "Max tilt in air"),
        _f("MPC_THR_HOVER", hover, 0.1, 0.8, "", "Hover thrust (normalised)"),
        _f("MPC_THR_MIN", 0.05, 0.05, 1.0, "", "Min collective thrust in air"),
        _f("MPC_THR_MAX", 1.0, 0.0, 1.0, "", "Max collective thrust"),
        _f("MPC_THR_XY_MARG", 0.3, 0.0, 0.5, "", "Horizontal thrust margin"),
        _f("MPC_VELD_LP", 5.0, 0.0, 10.0, "Hz", "Cutoff of the velocity derivative filter"),
        _f("MPC_TKO_SPEED", 1.5, 1.0, 5.0, "m/s", "Takeoff climb rate"),
        _f("MPC_TKO_RAMP_T", 3.0, 0.0, 10.0, "s", "Smooth takeoff ramp time"),
        _f("MPC_SPOOLUP_TIME", 1.0, 0.0, 30.0, "s", "Motor spool-up time after arming"),
        _f("MPC_LAND_SPEED", 0.7, 0.6, 4.0, "m/s", "Landing descend rate (below MPC_LAND_ALT2)"),
        _f("MPC_LAND_ALT1", 10.0, 0.0, 122.0, "m", "Altitude to start slowing for landing"),
        _f("MPC_LAND_ALT2", 5.0, 0.0, 122.0, "m", "Altitude below which MPC_LAND_SPEED holds"),
        # Navigator and commander.
        _f("MIS_TAKEOFF_ALT", 2.5, 0.0, 100.0, "m", "Takeoff altitude above home"),
        _f("NAV_ACC_RAD", 2.0, 0.05, 200.0, "m", "Horizontal acceptance radius"),
        _f("NAV_MC_ALT_RAD", 0.8, 0.05, 200.0, "m", "Vertical acceptance radius"),
        _f("RTL_RETURN_ALT", 60.0, 0.0, 150.0, "m", "Return altitude above home"),
        _f("RTL_DESCEND_ALT", 30.0, 2.0, 100.0, "m", "Altitude above home to slow down at"),
        _f("RTL_LAND_DELAY", 0.0, -1.0, 300.0, "s", "Hover time above home (-1: forever)"),
        _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", "Offboard setpoint loss timeout"),
        _i(
            "COM_OBL_RC_ACT",
            0,
            0,
            7,
            "",
            "Offboard loss action: 0-2,5 hold, 3 return, 4 land, 6 terminate, 7 disarm",
        ),
        _f("COM_FAIL_ACT_T", 5.0, 0.0, 25.0, "s", "Hold time before a failsafe action"),
        _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s", "Auto-disarm delay after landing (<0: off)"),
        _f("COM_DISARM_PRFLT", 10.0, -1.0, 1000.0, "s", "Auto-disarm if no takeoff (<0: off)"),
        _f("LNDMC_Z_VEL_MAX", 0.5, 0.1, 10.0, "m/s", "Land detector max vertical speed"),
        _f("LNDMC_XY_VEL_MAX", 1.5, 0.1, 10.0, "m/s", "Land detector max horizontal speed"),
        _f("LNDMC_TRIG_TIME", 1.0, 0.1, 10.0, "s", "Land detector trigger time"),
        _f("BAT_CRIT_THR", 0.07, 0.05, 0.5, "", "Critical battery level (arming refused)"),
        _f("BAT_LOW_THR", 0.15, 0.12, 0.5, "", "Low battery level (warning)"),
        _f("BAT_EMERGEN_THR", 0.05, 0.03, 0.5, "", "Emergency battery level"),
        _i("MAV_SYS_ID", sys_id, 1, 250, "", "MAVLink system id", ro=True),
        _i("MAV_COMP_ID", 1, 1, 250, "", "MAVLink component id", ro=True),
        _i("MAV_TYPE", 2, 0, 22, "", "MAV_TYPE (2 = quadrotor)", ro=True),
        _i("SYS_AUTOSTART", 10015, 0, 9999999, "", "Airframe (10015 = Iris SITL)", ro=True),
    ]
    return tuple(sorted(specs, key=lambda s: s.name))


class ParameterStore:
    """The current values of a vehicle's parameters.

    Parameters
    ----------
    specs
        The parameters, in PARAM_VALUE index order.
    overrides
        Initial values replacing defaults (validated as by :meth:`set`, read-only allowed).
    """

    def __init__(
        self, specs: tuple[ParamSpec, ...], overrides: dict[str, float] | None = None
    ) -> None:
        self._specs = {s.name: s for s in specs}
        if len(self._specs) != len(specs):
            raise ValueError("duplicate parameter names")
        self._order = tuple(s.name for s in specs)
        self._index = {n: i for i, n in enumerate(self._order)}
        self._values = {s.name: s.default for s in specs}
        self.version = 0
        """Incremented on every successful change."""
        for name, value in (overrides or {}).items():
            res = self.set(name, value, allow_read_only=True)
            if res is not ParamSetResult.OK:
                raise ValueError(f"parameter override {name}={value}: {res.value}")

    def __len__(self) -> int:
        return len(self._order)

    def __iter__(self) -> Iterator[str]:
        return iter(self._order)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def spec(self, name: str) -> ParamSpec:
        """The :class:`ParamSpec` of ``name`` (KeyError naming it otherwise)."""
        try:
            return self._specs[name]
        except KeyError:
            raise KeyError(f"unknown parameter {name!r}") from None

    def name_at(self, index: int) -> str:
        """The name at PARAM_VALUE index ``index`` (IndexError otherwise)."""
        if not 0 <= index < len(self._order):
            raise IndexError(f"parameter index {index} outside 0..{len(self._order) - 1}")
        return self._order[index]

    def index_of(self, name: str) -> int:
        """The PARAM_VALUE index of ``name``."""
        self.spec(name)
        return self._index[name]

    def get(self, name: str) -> float:
        """Current value (an integral float for int parameters)."""
        self.spec(name)
        return self._values[name]

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    @property
    def values(self) -> Mapping[str, float]:
        """Name → current value, live (read it, never write it: :meth:`set` validates).

        For hot loops: a plain mapping lookup instead of a method call per read.
        """
        return self._values

    def set(self, name: str, value: float, *, allow_read_only: bool = False) -> ParamSetResult:
        """Validate and set; the store is unchanged unless the result is ``OK``."""
        spec = self._specs.get(name)
        if spec is None:
            return ParamSetResult.UNKNOWN
        if spec.read_only and not allow_read_only:
            return ParamSetResult.READ_ONLY
        v = float(value)
        if not math.isfinite(v):
            return ParamSetResult.NOT_FINITE
        if spec.kind == "int" and v != round(v):
            return ParamSetResult.NOT_INTEGER
        if not spec.minimum <= v <= spec.maximum:
            return ParamSetResult.OUT_OF_RANGE
        if self._values[name] != v:
            self._values[name] = v
            self.version += 1
        return ParamSetResult.OK


def parameter_reference_markdown() -> str:
    """The parameter table of ``docs/sim_vehicles.md`` (checked by a test against the code)."""
    specs = default_param_specs(QuadrotorParams(), 1)
    lines = [
        "| Parameter | Default | PX4 default | Range | Unit | Meaning |",
        "|---|---|---|---|---|---|",
    ]
    for s in specs:
        px4 = PX4_DEFAULTS_CHANGED.get(s.name)
        default = "id" if s.name == "MAV_SYS_ID" else f"{s.default:g}"
        note = " (read-only)" if s.read_only else ""
        lines.append(
            f"| `{s.name}` | {default} | {'' if px4 is None else f'{px4:g}'} "
            f"| {s.minimum:g} … {s.maximum:g} | {s.unit} | {s.description}{note} |"
        )
    return "\n".join(lines) + "\n"
