"""Reading a run directory (lockstep or SITL) into typed, read-only records.

The layout (written by :mod:`tcpf_gcs.lockstep` and the SITL launcher)::

    RUN_DIR/
      run.json                     kind, scenario, fleet, vehicles, t0_utc_ns, arrival_mission_s
      scenario.toml                the scenario flown (exact copy)
      events.csv                   t_s,sender,text (a SITL run: gcs/events.csv)
      vehicles/<id>/flight.csv     one row per agent tick (tcpf_gcs.agent.flightlog.COLUMNS)
      vehicles/<id>/summary.json   arrival, final γ, per-link counters

:func:`load_run` checks everything it reads and raises :class:`RunDirError` naming the file,
the place in it (key, line or column) and the problem. Recoverable oddities (a truncated last
CSV row, as left by a process killed mid-write; a missing ``events.csv``; vehicles of the
scenario absent from the run) become :attr:`RunData.warnings` instead.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tcpf_core.config import ConfigError
from tcpf_core.scenario import Scenario, loads_scenario

__all__ = [
    "FLIGHT_COLUMNS",
    "RUN_KINDS",
    "LinkCounts",
    "RunData",
    "RunDirError",
    "RunEvent",
    "VehicleLog",
    "VehicleRecord",
    "load_run",
]

RUN_KINDS: tuple[str, ...] = ("lockstep", "sitl")
"""The values of ``run.json``'s ``kind``."""

FLIGHT_COLUMNS: tuple[str, ...] = (
    "t_mission_s",
    "phase",
    "gamma",
    "gamma_dot",
    "gamma_dot_d",
    "alpha_bar",
    "e_pf_e_m",
    "e_pf_n_m",
    "e_pf_u_m",
    "e_pf_m",
    "p_e_m",
    "p_n_m",
    "p_u_m",
    "pd_e_m",
    "pd_n_m",
    "pd_u_m",
)
"""The ``flight.csv`` columns the report needs (a subset of ``flightlog.COLUMNS``)."""

_COUNTERS = ("received", "dropped_by_schedule", "dropped_by_loss", "stale", "used")

FloatArray = NDArray[np.float64]


class RunDirError(ConfigError):
    """A run directory cannot be reported: ``source`` is the file, ``key`` where in it."""


def _frozen(a: NDArray[Any]) -> NDArray[Any]:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class VehicleLog:
    """One vehicle's ``flight.csv``: one entry per agent tick, read-only numpy arrays.

    Vectors are in the scenario ENU frame, shape ``(rows, 3)``; NaN marks values that do not
    apply (γ before the mission, positions while the MAVLink link is down).
    """

    vehicle_id: int
    t_mission_s: FloatArray
    """Mission time of each row, s (NaN before START)."""
    phase: NDArray[np.str_]
    """Agent phase name of each row (``PREPARING``, ``READY``, ``RUNNING``, ``ARRIVED``, ...)."""
    gamma_s: FloatArray
    """Virtual time γ, s."""
    gamma_dot: FloatArray
    """γ̇ (dimensionless)."""
    gamma_dot_d: FloatArray
    """Desired pace γ̇_d (dimensionless)."""
    alpha_bar: FloatArray
    """ᾱ, the path-following term of the coordination law, 1/s²."""
    e_pf_m: FloatArray
    """‖e_PF‖ = ‖p − p_d(γ)‖, m."""
    e_pf_enu_m: FloatArray
    """e_PF, m."""
    p_enu_m: FloatArray
    """Flown position, m."""
    pd_enu_m: FloatArray
    """Desired position p_d(γ), m."""

    @property
    def rows(self) -> int:
        """Number of ticks logged."""
        return int(self.t_mission_s.size)


@dataclass(frozen=True)
class LinkCounts:
    """The counters of one directed link (i receives from j), from the receiver's summary."""

    receiver: int
    """i: the vehicle whose agent counted."""
    sender: int
    """j: the neighbour whose γ samples were counted."""
    received: int
    """Samples that reached the agent."""
    dropped_by_schedule: int
    """Dropped because edge (i, j) was inactive when they arrived."""
    dropped_by_loss: int
    """Dropped by the emulated random loss."""
    stale: int
    """Too old when they would have been used."""
    used: int
    """Entered the coordination law."""


@dataclass(frozen=True)
class VehicleRecord:
    """One vehicle's ``summary.json`` (the agent's own account)."""

    vehicle_id: int
    arrival_mission_s: float | None
    """When the agent saw γ reach t_f (mission time, s); ``None`` if it never did."""
    gamma_s: float
    """γ when the log was closed, s (NaN if absent)."""
    links: tuple[LinkCounts, ...]
    """Incoming links, by sender id."""
    raw: dict[str, Any]
    """The whole document."""


@dataclass(frozen=True)
class RunEvent:
    """One line of ``events.csv`` (the harness's ``t_s,sender,text`` or the GCS's
    ``received_s,sender,mission_time_s,level,text``)."""

    t_s: float
    """Harness or GCS clock, s (``t_s``, or the GCS's ``received_s``)."""
    sender: int
    text: str
    mission_time_s: float = math.nan
    """The sender's mission time, s, when the file records it."""
    level: str = ""
    """Severity, when the file records it."""


@dataclass(frozen=True, eq=False)
class RunData:
    """Everything read from a run directory."""

    path: Path
    kind: str
    """``lockstep`` or ``sitl``."""
    scenario: Scenario
    """The scenario flown (from the run's own ``scenario.toml``)."""
    scenario_source: str
    """The scenario path recorded in ``run.json`` (where it was loaded from at run time)."""
    fleet: str
    vehicle_ids: tuple[int, ...]
    """Vehicles of the run, in ``run.json`` order."""
    t0_utc_ns: int | None
    """Mission time 0 (UTC, ns)."""
    run_arrival_mission_s: dict[int, float | None]
    """``run.json``'s arrival instants (the harness's record)."""
    logs: dict[int, VehicleLog]
    records: dict[int, VehicleRecord]
    events: tuple[RunEvent, ...]
    run_json: dict[str, Any]
    """The whole ``run.json``."""
    warnings: tuple[str, ...]
    """Recoverable problems met while reading."""


# ------------------------------------------------------------------------------------ JSON


def _read_json(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RunDirError(str(path), None, "missing") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RunDirError(str(path), None, f"cannot read ({exc})") from exc
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RunDirError(
            str(path), f"line {exc.lineno}", f"not valid JSON ({exc.msg}, column {exc.colno})"
        ) from exc
    if not isinstance(doc, dict):
        raise RunDirError(str(path), None, f"expected a JSON object, got {type(doc).__name__}")
    return doc


def _int(path: Path, key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise RunDirError(str(path), key, f"expected an integer, got {value!r}")
    return value


def _opt_float(path: Path, key: str, value: Any) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RunDirError(str(path), key, f"expected a number or null, got {value!r}")
    return float(value)


def _parse_run_json(path: Path) -> dict[str, Any]:
    doc = _read_json(path)
    for key in ("kind", "vehicles"):
        if key not in doc:
            raise RunDirError(str(path), key, "missing")
    if doc["kind"] not in RUN_KINDS:
        raise RunDirError(
            str(path), "kind", f"expected one of {list(RUN_KINDS)}, got {doc['kind']!r}"
        )
    vehicles = doc["vehicles"]
    if not isinstance(vehicles, list) or not vehicles:
        raise RunDirError(
            str(path), "vehicles", f"expected a non-empty list of ids, got {vehicles!r}"
        )
    for k, v in enumerate(vehicles):
        _int(path, f"vehicles[{k}]", v)
    if len(set(vehicles)) != len(vehicles):
        raise RunDirError(str(path), "vehicles", f"duplicate vehicle ids in {vehicles}")
    arrivals = doc.get("arrival_mission_s", {})
    if not isinstance(arrivals, dict):
        raise RunDirError(str(path), "arrival_mission_s", "expected an object {id: seconds}")
    for k, v in arrivals.items():
        _opt_float(path, f"arrival_mission_s.{k}", v)
    if doc.get("t0_utc_ns") is not None:
        _int(path, "t0_utc_ns", doc["t0_utc_ns"])
    return doc


def _parse_record(path: Path, vid: int, known: set[int]) -> VehicleRecord:
    doc = _read_json(path)
    if "vehicle_id" not in doc:
        raise RunDirError(str(path), "vehicle_id", "missing")
    if _int(path, "vehicle_id", doc["vehicle_id"]) != vid:
        raise RunDirError(
            str(path), "vehicle_id", f"is {doc['vehicle_id']} but the directory is vehicle {vid}"
        )
    arrival = _opt_float(path, "arrival_mission_s", doc.get("arrival_mission_s"))
    g = _opt_float(path, "gamma", doc.get("gamma"))
    links_doc = doc.get("links", {})
    if not isinstance(links_doc, dict):
        raise RunDirError(str(path), "links", "expected an object {sender id: counters}")
    links = []
    for j_text, counters in links_doc.items():
        try:
            j = int(j_text)
        except ValueError:
            raise RunDirError(str(path), f"links.{j_text}", "expected a vehicle id") from None
        if j not in known:
            raise RunDirError(
                str(path),
                f"links.{j_text}",
                f"unknown vehicle {j}; the scenario has {sorted(known)}",
            )
        if not isinstance(counters, dict):
            raise RunDirError(str(path), f"links.{j_text}", "expected an object of counters")
        values = []
        for c in _COUNTERS:
            if c not in counters:
                raise RunDirError(str(path), f"links.{j_text}.{c}", "missing")
            n = _int(path, f"links.{j_text}.{c}", counters[c])
            if n < 0:
                raise RunDirError(str(path), f"links.{j_text}.{c}", f"negative count {n}")
            values.append(n)
        links.append(LinkCounts(vid, j, *values))
    links.sort(key=lambda lk: lk.sender)
    return VehicleRecord(vid, arrival, math.nan if g is None else g, tuple(links), doc)


# ------------------------------------------------------------------------------------ CSV


def _parse_flight(path: Path, vid: int, warnings: list[str]) -> VehicleLog:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RunDirError(str(path), None, "missing") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RunDirError(str(path), None, f"cannot read ({exc})") from exc
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise RunDirError(str(path), None, "empty file (no header row)") from None
    except csv.Error as exc:
        raise RunDirError(str(path), "line 1", f"not CSV ({exc})") from exc
    missing = [c for c in FLIGHT_COLUMNS if c not in header]
    if missing:
        raise RunDirError(str(path), "header", f"missing columns {missing}")
    width = len(header)
    try:
        rows = list(reader)
    except csv.Error as exc:
        raise RunDirError(str(path), f"line {reader.line_num}", f"not CSV ({exc})") from exc
    for k, row in enumerate(rows):
        if len(row) == width:
            continue
        if k == len(rows) - 1 and len(row) < width:
            warnings.append(f"{path}: last row (line {k + 2}) truncated, ignored")
            rows.pop()
            break
        raise RunDirError(str(path), f"line {k + 2}", f"{len(row)} fields, header has {width}")
    idx = {name: header.index(name) for name in FLIGHT_COLUMNS}

    def column(name: str) -> FloatArray:
        j = idx[name]
        cells = [r[j] if r[j] != "" else "nan" for r in rows]
        try:
            return np.array(cells, dtype=np.float64)
        except ValueError:
            for k, c in enumerate(cells):
                try:
                    float(c)
                except ValueError:
                    raise RunDirError(
                        str(path), f"line {k + 2}, column {name}", f"not a number: {c!r}"
                    ) from None
            raise  # pragma: no cover - numpy and float() agree

    def vec(prefix: str, suffix: str) -> FloatArray:
        return np.stack([column(f"{prefix}_{c}_{suffix}") for c in "enu"], axis=1).reshape(-1, 3)

    t = column("t_mission_s")
    finite = t[np.isfinite(t)]
    if finite.size > 1 and np.any(np.diff(finite) < 0):
        k = int(np.argmax(np.diff(finite) < 0))
        warnings.append(
            f"{path}: mission time goes backwards after {finite[k]:.6f} s "
            "(rows out of time order are skipped by the report)"
        )
    return VehicleLog(
        vehicle_id=vid,
        t_mission_s=_frozen(t),
        phase=_frozen(np.array([r[idx["phase"]] for r in rows], dtype=np.str_)),
        gamma_s=_frozen(column("gamma")),
        gamma_dot=_frozen(column("gamma_dot")),
        gamma_dot_d=_frozen(column("gamma_dot_d")),
        alpha_bar=_frozen(column("alpha_bar")),
        e_pf_m=_frozen(column("e_pf_m")),
        e_pf_enu_m=_frozen(vec("e_pf", "m")),
        p_enu_m=_frozen(vec("p", "m")),
        pd_enu_m=_frozen(vec("pd", "m")),
    )


def _parse_events(path: Path, warnings: list[str]) -> tuple[RunEvent, ...]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        warnings.append(f"{path}: missing (no events reported)")
        return ()
    except (OSError, UnicodeDecodeError) as exc:
        raise RunDirError(str(path), None, f"cannot read ({exc})") from exc
    out = []
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader, None) or []
        time_col = next((c for c in ("t_s", "received_s") if c in header), None)
        if time_col is None or "sender" not in header or "text" not in header:
            raise RunDirError(
                str(path), "header", f"expected t_s (or received_s), sender, text; got {header}"
            )
        it, isd, itx = header.index(time_col), header.index("sender"), header.index("text")
        imt = header.index("mission_time_s") if "mission_time_s" in header else None
        ilv = header.index("level") if "level" in header else None
        for row in reader:
            if not row:
                continue
            where = f"line {reader.line_num}"
            if len(row) != len(header):
                raise RunDirError(
                    str(path), where, f"expected {len(header)} fields, got {len(row)}"
                )
            try:
                mt = float(row[imt]) if imt is not None and row[imt] != "" else math.nan
                out.append(
                    RunEvent(
                        float(row[it]),
                        int(row[isd]),
                        row[itx],
                        mt,
                        row[ilv] if ilv is not None else "",
                    )
                )
            except ValueError:
                raise RunDirError(str(path), where, f"bad time or sender in {row}") from None
    except csv.Error as exc:
        raise RunDirError(str(path), f"line {reader.line_num}", f"not CSV ({exc})") from exc
    return tuple(out)


# ------------------------------------------------------------------------------------ run


def load_run(run_dir: str | Path) -> RunData:
    """Read and check a run directory.

    Raises
    ------
    RunDirError
        Missing or garbled files, unknown vehicles, vehicle records that contradict their
        directory: the message names the file, where in it, and what is wrong.
    """
    root = Path(run_dir)
    if not root.is_dir():
        raise RunDirError(str(root), None, "not a directory (expected a run directory)")
    warnings: list[str] = []
    run_path = root / "run.json"
    run = _parse_run_json(run_path)
    sc_path = root / "scenario.toml"
    try:
        sc_text = sc_path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RunDirError(str(sc_path), None, "missing") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RunDirError(str(sc_path), None, f"cannot read ({exc})") from exc
    try:
        scenario = loads_scenario(sc_text, str(sc_path))
    except ConfigError as exc:
        raise RunDirError(exc.source, exc.key, exc.problem) from exc
    if not scenario.has_trajectories:
        raise RunDirError(str(sc_path), "trajectories", "every vehicle needs a trajectory")
    known = set(scenario.vehicle_ids)
    ids = tuple(run["vehicles"])
    unknown = [v for v in ids if v not in known]
    if unknown:
        raise RunDirError(
            str(run_path),
            "vehicles",
            f"unknown vehicles {unknown}: {sc_path.name} has {sorted(known)}",
        )
    absent = [v for v in scenario.vehicle_ids if v not in ids]
    if absent:
        warnings.append(f"{run_path}: scenario vehicles {absent} are not part of the run")
    vdir = root / "vehicles"
    if vdir.is_dir():
        for d in sorted(vdir.iterdir()):
            if d.is_dir() and (not d.name.isdigit() or int(d.name) not in ids):
                raise RunDirError(
                    str(d), None, f"unknown vehicle {d.name!r}: run.json lists {list(ids)}"
                )
    for k in run.get("arrival_mission_s", {}):
        if not k.isdigit() or int(k) not in ids:
            raise RunDirError(
                str(run_path), f"arrival_mission_s.{k}", f"unknown vehicle; run has {list(ids)}"
            )
    logs = {v: _parse_flight(vdir / str(v) / "flight.csv", v, warnings) for v in ids}
    records = {v: _parse_record(vdir / str(v) / "summary.json", v, known) for v in ids}
    ev_path = root / "events.csv"
    if not ev_path.is_file() and (root / "gcs" / "events.csv").is_file():
        ev_path = root / "gcs" / "events.csv"  # where the SITL launcher's GCS writes them
    events = _parse_events(ev_path, warnings)
    arrivals = {
        v: _opt_float(
            run_path, f"arrival_mission_s.{v}", run.get("arrival_mission_s", {}).get(str(v))
        )
        for v in ids
    }
    return RunData(
        path=root,
        kind=run["kind"],
        scenario=scenario,
        scenario_source=str(run.get("scenario", "")),
        fleet=str(run.get("fleet", scenario.mission.fleet)),
        vehicle_ids=ids,
        t0_utc_ns=run.get("t0_utc_ns"),
        run_arrival_mission_s=arrivals,
        logs=logs,
        records=records,
        events=events,
        run_json=run,
        warnings=tuple(warnings),
    )
