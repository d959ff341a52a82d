"""Scenario files: the one loader that turns a scenario TOML into frozen dataclasses.

A scenario describes a whole mission: the fleet and its coordination gains (``[mission]``),
the link schedule (``[network]``), each vehicle with its trajectory (``[[vehicles]]``), and the
simulated vehicle model and wind (``[vehicle_model]``, ``[wind]``). Every key is documented in
``docs/scenarios.md`` (generated from the attribute docstrings below and checked by a test).

>>> from tcpf_core.scenario import load_scenario
>>> sc = load_scenario("scenarios/paper_5quad.toml")   # doctest: +SKIP
>>> sc.schedule.period_s                                # doctest: +SKIP
Fraction(9, 100)

Errors are :class:`tcpf_core.config.ConfigError` and name the file, the key and the problem.
"""

from __future__ import annotations

import re
import typing
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any, Literal

from tcpf_core.agent_config import AgentConfig
from tcpf_core.config import (
    ConfigError,
    FieldError,
    field_docs,
    load_toml,
    loads_toml,
    parse,
    schema_markdown,
    to_toml,
)
from tcpf_core.coordination import Gains, PaceProfile
from tcpf_core.frames import Geodetic
from tcpf_core.topology import Digraph, Schedule, Slot, digraph_from_edges
from tcpf_core.trajectories.config import TrajectoryConfig
from tcpf_core.vehicle_model import QuadrotorParams, WindParams

__all__ = [
    "Gains",
    "LinkEmulationConfig",
    "LinkOverride",
    "Mission",
    "NetworkConfig",
    "OriginConfig",
    "PaceChange",
    "Scenario",
    "SlotConfig",
    "TrajectoryConfig",
    "VehicleConfig",
    "load_scenario",
    "loads_scenario",
    "reference_markdown",
]

_FLEET_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")

EdgeList = tuple[tuple[int, int], ...]


# ------------------------------------------------------------------------------------ mission


@dataclass(frozen=True)
class OriginConfig:
    """Geodetic origin of the scenario's ENU frame."""

    lat_deg: float
    """Latitude, degrees north, in [-90, 90]."""
    lon_deg: float
    """Longitude, degrees east, in [-180, 180]."""
    alt_m: float
    """Altitude above mean sea level of the ground at the origin, m."""

    def __post_init__(self) -> None:
        if not -90.0 <= self.lat_deg <= 90.0:
            raise FieldError("lat_deg", f"must be in [-90, 90] (got {self.lat_deg})")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise FieldError("lon_deg", f"must be in [-180, 180] (got {self.lon_deg})")

    @property
    def geodetic(self) -> Geodetic:
        """The origin as a :class:`~tcpf_core.frames.Geodetic`."""
        return Geodetic(self.lat_deg, self.lon_deg, self.alt_m)


@dataclass(frozen=True)
class PaceChange:
    """A change of the desired mission pace γ̇_d."""

    at_s: float
    """Mission time at which the change starts, s."""
    rate: float
    """New γ̇_d (virtual seconds per second); must be > 0."""
    ramp_s: float = 0.0
    """Duration of a linear ramp from the previous rate, s; 0 is a step."""

    def __post_init__(self) -> None:
        if not self.at_s >= 0.0:
            raise FieldError("at_s", f"must be >= 0 s (got {self.at_s})")
        if not self.rate > 0.0:
            raise FieldError("rate", f"must be > 0 (got {self.rate})")
        if not self.ramp_s >= 0.0:
            raise FieldError("ramp_s", f"must be >= 0 s (got {self.ramp_s})")


@dataclass(frozen=True)
class Mission:
    """The ``[mission]`` section: fleet, timing, gains, pace and initial coordination state."""

    fleet: str
    """Fleet name, the ``<fleet>`` of Zenoh keys ``tcpf/<fleet>/...``: letters, digits, _ or -."""
    t_f_s: float
    """Mission duration t_f: every trajectory is defined on [0, t_f], s."""
    origin: OriginConfig
    """Geodetic origin of the ENU frame, a ``[mission.origin]`` table."""
    gains: Gains
    """Coordination gains, a ``[mission.gains]`` table."""
    pace: tuple[PaceChange, ...] = (PaceChange(0.0, 1.0),)
    """γ̇_d profile: ``[[mission.pace]]`` changes in time order; the first must be at 0 s."""
    gamma0_s: float = 0.0
    """Initial virtual time γ_i(0) of every vehicle, s (a vehicle may override it)."""
    gamma_dot0: float = 1.0
    """Initial γ̇_i(0) of every vehicle (a vehicle may override it)."""

    @property
    def pace_profile(self) -> PaceProfile:
        """γ̇_d(t) as a :class:`~tcpf_core.coordination.PaceProfile`."""
        return PaceProfile.from_changes([(p.at_s, p.rate, p.ramp_s) for p in self.pace])

    def __post_init__(self) -> None:
        if not _FLEET_NAME.match(self.fleet):
            raise FieldError(
                "fleet", f"must be 1-64 letters, digits, '_' or '-' (got {self.fleet!r})"
            )
        if not self.t_f_s > 0.0:
            raise FieldError("t_f_s", f"must be > 0 s (got {self.t_f_s})")
        if not self.pace:
            raise FieldError("pace", "needs at least one entry (at_s = 0)")
        if self.pace[0].at_s != 0.0:
            raise FieldError(
                "pace[0].at_s", f"the first pace entry must be at 0 s (got {self.pace[0].at_s})"
            )
        for k in range(1, len(self.pace)):
            prev = self.pace[k - 1]
            if self.pace[k].at_s < prev.at_s + prev.ramp_s:
                raise FieldError(
                    f"pace[{k}].at_s",
                    f"must be >= {prev.at_s + prev.ramp_s} s, the end of the previous change",
                )


# ------------------------------------------------------------------------------------ network


@dataclass(frozen=True)
class SlotConfig:
    """One slot of the link schedule: a digraph held for a duration."""

    duration_s: Fraction
    """How long the slot lasts, s; read exactly as written (0.03 is 3/100)."""
    graph: str | None = None
    """Name of a digraph of ``[network.graphs]``; give this or ``edges``."""
    edges: EdgeList | None = None
    """Inline edge list ``[[i, j], ...]`` (i receives from j); give this or ``graph``."""

    def __post_init__(self) -> None:
        if (self.graph is None) == (self.edges is None):
            raise FieldError("graph", "give exactly one of 'graph' or 'edges'")


@dataclass(frozen=True)
class LinkEmulationConfig:
    """Random loss, delay and jitter applied on receive, on top of the schedule."""

    loss: float = 0.0
    """Probability in [0, 1) that a γ sample is dropped on a link."""
    delay_s: float = 0.0
    """Fixed delay added to every γ sample, s."""
    jitter_s: float = 0.0
    """Standard deviation of a Gaussian delay added to the fixed delay (truncated at 0), s."""
    seed: int = 0
    """Seed of the loss and jitter draws; each link draws from (seed, i, j)."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss < 1.0:
            raise FieldError("loss", f"must be in [0, 1) (got {self.loss})")
        if not self.delay_s >= 0.0:
            raise FieldError("delay_s", f"must be >= 0 s (got {self.delay_s})")
        if not self.jitter_s >= 0.0:
            raise FieldError("jitter_s", f"must be >= 0 s (got {self.jitter_s})")


@dataclass(frozen=True)
class LinkOverride:
    """Loss, delay or jitter for one link, overriding ``[network.emulation]``."""

    edge: tuple[int, int]
    """The link ``[i, j]`` (i receives from j)."""
    loss: float | None = None
    """Loss probability on this link, in [0, 1)."""
    delay_s: float | None = None
    """Fixed delay on this link, s."""
    jitter_s: float | None = None
    """Delay jitter (standard deviation) on this link, s."""

    def __post_init__(self) -> None:
        if self.loss is not None and not 0.0 <= self.loss < 1.0:
            raise FieldError("loss", f"must be in [0, 1) (got {self.loss})")
        for name in ("delay_s", "jitter_s"):
            v = getattr(self, name)
            if v is not None and not v >= 0.0:
                raise FieldError(name, f"must be >= 0 s (got {v})")


@dataclass(frozen=True)
class NetworkConfig:
    """The ``[network]`` section: the link schedule and its claimed QoS (T, δ)."""

    slots: tuple[SlotConfig, ...]
    """The schedule, ``[[network.slots]]`` tables in play order."""
    mode: Literal["periodic", "finite"] = "periodic"
    """``periodic``: slots repeat forever; ``finite``: they play once, then ``tail`` holds."""
    graphs: dict[str, EdgeList] = field(default_factory=dict)
    """Named digraphs, ``NAME = [[i, j], ...]`` (i receives from j), used by slots and tail."""
    tail: str | None = None
    """Name of the digraph held forever after a finite schedule (or use ``tail_edges``)."""
    tail_edges: EdgeList | None = None
    """Inline edge list of the tail digraph of a finite schedule."""
    T_s: Fraction | None = None
    """Window length T of Assumption 3 claimed for this network, s."""
    delta_s: Fraction | None = None
    """Edge threshold δ of Assumption 3 claimed for this network, s; in (0, T]."""
    emulation: LinkEmulationConfig = LinkEmulationConfig()
    """Fleet-wide loss, delay and jitter, a ``[network.emulation]`` table."""
    links: tuple[LinkOverride, ...] = ()
    """Per-link overrides of the emulation, ``[[network.links]]`` tables."""

    def __post_init__(self) -> None:
        if not self.slots:
            raise FieldError("slots", "the schedule is empty: give at least one [[network.slots]]")
        if self.T_s is not None and not self.T_s > 0:
            raise FieldError("T_s", f"must be > 0 s (got {float(self.T_s)})")
        if self.delta_s is not None:
            if not self.delta_s > 0:
                raise FieldError("delta_s", f"must be > 0 s (got {float(self.delta_s)})")
            if self.T_s is not None and self.delta_s > self.T_s:
                raise FieldError("delta_s", f"must be <= T_s = {float(self.T_s)} s")
        has_tail = self.tail is not None or self.tail_edges is not None
        if self.mode == "finite" and not has_tail:
            raise FieldError("tail", "a finite schedule needs 'tail' or 'tail_edges'")
        if self.mode == "periodic" and has_tail:
            raise FieldError("tail", "a periodic schedule has no tail")
        if self.tail is not None and self.tail_edges is not None:
            raise FieldError("tail", "give exactly one of 'tail' or 'tail_edges'")
        for k, s in enumerate(self.slots):
            if s.graph is not None and s.graph not in self.graphs:
                raise FieldError(
                    f"slots[{k}].graph",
                    f"unknown graph {s.graph!r}; defined: {sorted(self.graphs)}",
                )
        if self.tail is not None and self.tail not in self.graphs:
            raise FieldError("tail", f"unknown graph {self.tail!r}; defined: {sorted(self.graphs)}")

    def build_schedule(self, vehicle_ids: tuple[int, ...]) -> Schedule:
        """The :class:`~tcpf_core.topology.Schedule` of this section (raises FieldError)."""
        named: dict[str, Digraph] = {
            name: digraph_from_edges(edges, f"graphs.{name}", name)
            for name, edges in self.graphs.items()
        }
        slots = []
        for k, s in enumerate(self.slots):
            if s.graph is not None:
                g = named[s.graph]
            else:
                g = digraph_from_edges(s.edges, f"slots[{k}].edges", f"slot{k}")
            slots.append(Slot(g, s.duration_s))
        tail = None
        if self.tail is not None:
            tail = named[self.tail]
        elif self.tail_edges is not None:
            tail = digraph_from_edges(self.tail_edges, "tail_edges", "tail")
        try:
            return Schedule(vehicle_ids, tuple(slots), self.mode == "periodic", tail)
        except FieldError as exc:
            # Name the graph table where the bad edge was written, when it came from one.
            m = re.match(r"slots\[(\d+)\]\.edges", exc.field)
            if m and self.slots[int(m.group(1))].graph is not None:
                raise FieldError(
                    f"graphs.{self.slots[int(m.group(1))].graph}", exc.problem
                ) from exc
            if exc.field.startswith("tail") and self.tail is not None:
                raise FieldError(f"graphs.{self.tail}", exc.problem) from exc
            if exc.field.startswith("tail"):
                raise FieldError("tail_edges", exc.problem) from exc
            raise


# ----------------------------------------------------------------------------------- vehicles


@dataclass(frozen=True)
class VehicleConfig:
    """One ``[[vehicles]]`` table: a vehicle and its initial conditions."""

    id: int
    """Vehicle id, 1-255: MAVLink system id, PX4 SITL instance id + 1, graph node name."""
    name: str = ""
    """Display name (defaults to ``quad<id>``)."""
    initial_offset_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Initial path-following error: the vehicle starts at p_d(0) + offset, m (ENU)."""
    gamma0_s: float | None = None
    """Initial virtual time of this vehicle, s (default ``mission.gamma0_s``)."""
    gamma_dot0: float | None = None
    """Initial γ̇ of this vehicle (default ``mission.gamma_dot0``)."""

    def __post_init__(self) -> None:
        if not 1 <= self.id <= 255:
            raise FieldError("id", f"must be in 1..255 (a MAVLink system id), got {self.id}")

    @property
    def instance(self) -> int:
        """PX4 SITL instance number (id − 1): selects the UDP ports."""
        return self.id - 1

    @property
    def display_name(self) -> str:
        """``name`` or ``quad<id>``."""
        return self.name or f"quad{self.id}"


# ----------------------------------------------------------------------------------- scenario


@dataclass(frozen=True)
class _ScenarioFile:
    """The top level of a scenario file."""

    mission: Mission
    """Fleet, timing, gains and pace: the ``[mission]`` table."""
    network: NetworkConfig
    """Link schedule: the ``[network]`` table."""
    vehicles: tuple[VehicleConfig, ...]
    """The fleet: ``[[vehicles]]`` tables."""
    trajectories: tuple[TrajectoryConfig, ...] = ()
    """Desired trajectories, ``[[trajectories]]`` tables (one per vehicle to fly);
    ``tcpf-gcs plan`` writes them."""
    vehicle_model: QuadrotorParams = QuadrotorParams()
    """Simulated quadrotor parameters: the ``[vehicle_model]`` table."""
    wind: WindParams = WindParams()
    """Simulated wind: the ``[wind]`` table."""
    agent: AgentConfig = AgentConfig()
    """Coordination agents: the ``[agent]`` table."""
    autopilot_params: dict[str, float] = field(default_factory=dict)
    """PX4 parameters the mission needs on every vehicle, ``NAME = value`` (e.g.
    ``MPC_Z_VEL_MAX_DN = 3.0``): simulated vehicles boot with them; set them on real ones."""


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: the file's sections plus the derived link schedule."""

    mission: Mission
    network: NetworkConfig
    vehicles: tuple[VehicleConfig, ...]
    trajectories: tuple[TrajectoryConfig, ...]
    vehicle_model: QuadrotorParams
    wind: WindParams
    agent: AgentConfig
    autopilot_params: dict[str, float]
    schedule: Schedule
    source: str
    """Where the scenario was read from."""
    text: str = ""
    """The scenario file's text (copied into run directories)."""

    @property
    def vehicle_ids(self) -> tuple[int, ...]:
        """Vehicle ids in file order (the matrix order of the schedule)."""
        return tuple(v.id for v in self.vehicles)

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return len(self.vehicles)

    def vehicle(self, vehicle_id: int) -> VehicleConfig:
        """The vehicle with this id (KeyError naming the known ids otherwise)."""
        for v in self.vehicles:
            if v.id == vehicle_id:
                return v
        raise KeyError(f"no vehicle {vehicle_id} in {self.source}; vehicles: {self.vehicle_ids}")

    def trajectory(self, vehicle_id: int) -> TrajectoryConfig:
        """The trajectory of a vehicle (KeyError if the scenario has none for it)."""
        for tr in self.trajectories:
            if tr.vehicle == vehicle_id:
                return tr
        raise KeyError(
            f"{self.source}: vehicle {vehicle_id} has no [[trajectories]] entry; "
            "plan one with `tcpf-gcs plan`"
        )

    @property
    def has_trajectories(self) -> bool:
        """Whether every vehicle has a trajectory (needed to fly)."""
        return {t.vehicle for t in self.trajectories} == set(self.vehicle_ids)

    def _file(self) -> _ScenarioFile:
        return _ScenarioFile(
            mission=self.mission,
            network=self.network,
            vehicles=self.vehicles,
            trajectories=self.trajectories,
            vehicle_model=self.vehicle_model,
            wind=self.wind,
            agent=self.agent,
            autopilot_params=self.autopilot_params,
        )

    def to_toml(self) -> str:
        """This scenario as TOML: its own file text if it still describes it (e.g. not changed
        with ``dataclasses.replace``), else a regenerated file (comments are then lost)."""
        if self.text:
            try:
                if loads_scenario(self.text, self.source)._file() == self._file():
                    return self.text
            except ConfigError:
                pass
        return to_toml(self._file(), header=f"Scenario flown, regenerated from {self.source}")

    def gamma0(self, vehicle_id: int) -> tuple[float, float]:
        """Initial (γ, γ̇) of a vehicle."""
        v = self.vehicle(vehicle_id)
        g0 = self.mission.gamma0_s if v.gamma0_s is None else v.gamma0_s
        gd0 = self.mission.gamma_dot0 if v.gamma_dot0 is None else v.gamma_dot0
        return g0, gd0


def reference_markdown() -> str:
    """The key reference of scenario files (the generated part of ``docs/scenarios.md``)."""
    hints = typing.get_type_hints(_ScenarioFile)
    docs = field_docs(_ScenarioFile)
    parts = []
    for name, tp in hints.items():
        origin = typing.get_origin(tp)
        if origin is dict:
            doc = " ".join(docs.get(name, "").split())
            parts.append(
                f"### `[{name}]`\n\n{doc}\n\n| key | type | meaning |\n| --- | --- | --- |\n"
                f"| any name | number | the value of that parameter |\n"
            )
            continue
        array = origin is tuple
        inner = typing.get_args(tp)[0] if array else tp
        parts.append(schema_markdown(inner, name, array=array))
    return "\n".join(parts)


def loads_scenario(text: str, source: str = "<string>") -> Scenario:
    """Load a scenario from TOML text; errors name ``source``, the key and the problem."""
    raw = loads_toml(text, source)
    return _build(raw, source, text)


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario file.

    Raises
    ------
    ConfigError
        With the file, the dotted key and what was expected.
    """
    p = Path(path)
    raw = load_toml(p)
    return _build(raw, str(p), p.read_text(encoding="utf-8"))


def _build(raw: dict[str, Any], source: str, text: str) -> Scenario:
    f = parse(_ScenarioFile, raw, source)
    if not f.vehicles:
        raise ConfigError(source, "vehicles", "no vehicles: give at least one [[vehicles]] table")
    ids = [v.id for v in f.vehicles]
    for k, vid in enumerate(ids):
        if vid in ids[:k]:
            raise ConfigError(source, f"vehicles[{k}].id", f"duplicate vehicle id {vid}")
    try:
        schedule = f.network.build_schedule(tuple(ids))
    except FieldError as exc:
        raise ConfigError(source, f"network.{exc.field}", exc.problem) from exc
    for k, link in enumerate(f.network.links):
        i, j = link.edge
        if i not in ids or j not in ids:
            raise ConfigError(
                source, f"network.links[{k}].edge", f"link [{i}, {j}] names an unknown vehicle"
            )
    seen: set[int] = set()
    for k, tr in enumerate(f.trajectories):
        if tr.vehicle not in ids:
            raise ConfigError(
                source,
                f"trajectories[{k}].vehicle",
                f"unknown vehicle {tr.vehicle}; vehicles: {ids}",
            )
        if tr.vehicle in seen:
            raise ConfigError(
                source, f"trajectories[{k}].vehicle", f"vehicle {tr.vehicle} has two trajectories"
            )
        seen.add(tr.vehicle)
    return Scenario(
        mission=f.mission,
        network=f.network,
        vehicles=f.vehicles,
        trajectories=f.trajectories,
        vehicle_model=f.vehicle_model,
        wind=f.wind,
        agent=f.agent,
        autopilot_params=f.autopilot_params,
        schedule=schedule,
        source=source,
        text=text,
    )
