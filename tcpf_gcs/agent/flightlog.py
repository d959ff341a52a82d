"""Per-vehicle flight logs: one CSV row per agent tick, plus a JSON summary.

A vehicle's log directory holds

* ``flight.csv`` — one row per agent tick (``coord_rate_hz``), columns :data:`COLUMNS`, loadable
  with ``pandas.read_csv`` or ``numpy.genfromtxt(path, delimiter=",", names=True, dtype=None,
  encoding="utf-8")``; NaN marks values that do not apply (e.g. γ before the mission starts);
* ``summary.json`` — vehicle id, mission start (UTC ns), arrival instant, final γ, the per-link
  counters, the agent configuration;
* ``mavlink.tlog`` — the MAVLink link's traffic (SITL runs; written by the link).

The same files come out of the SITL harness (one agent process per vehicle) and the lockstep
harness, so the report reads both alike. ``docs/user-guide.md`` documents the run directory.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

__all__ = [
    "COLUMNS",
    "SETPOINT_COLUMNS",
    "FlightLog",
    "FlightRow",
    "format_fast_row",
    "format_row",
    "format_setpoint_columns",
]

COLUMNS: tuple[str, ...] = (
    "t_s",  # agent clock (monotonic, s since the agent started)
    "t_mission_s",  # mission time, s (NaN before START)
    "phase",  # agent phase name
    "mode",  # autopilot mode name
    "armed",  # 0/1
    "link_ok",  # 0/1: telemetry fresher than link_timeout_s
    "gamma",
    "gamma_dot",
    "gamma_ddot",
    "gamma_dot_d",
    "alpha_bar",
    "e_pf_e_m",
    "e_pf_n_m",
    "e_pf_u_m",
    "e_pf_m",
    "p_e_m",
    "p_n_m",
    "p_u_m",
    "v_e_m_s",
    "v_n_m_s",
    "v_u_m_s",
    "pd_e_m",
    "pd_n_m",
    "pd_u_m",
    "neighbours",  # ids whose γ entered the law this tick, as text "{2;5}" ("{}": none)
    "sp_pos_n_m",
    "sp_pos_e_m",
    "sp_pos_d_m",
    "sp_vel_n_m_s",
    "sp_vel_e_m_s",
    "sp_vel_d_m_s",
    "sp_acc_n_m_s2",
    "sp_acc_e_m_s2",
    "sp_acc_d_m_s2",
    "sp_yaw_rad",
    "sp_rate_x_rad_s",
    "sp_rate_y_rad_s",
    "sp_rate_z_rad_s",
    "sp_thrust",
)

NAN = math.nan

_TEXT_COLUMNS = {"phase", "mode", "neighbours"}
_INT_COLUMNS = {"armed", "link_ok"}


def _format_of(columns: tuple[str, ...]) -> str:
    return ",".join(
        "%s" if c in _TEXT_COLUMNS else "%d" if c in _INT_COLUMNS else "%.12g" for c in columns
    )


SETPOINT_COLUMNS: tuple[str, ...] = COLUMNS[COLUMNS.index("sp_pos_n_m") :]
"""The last columns of a row: the setpoint last sent (they change at the control rate)."""

_HEAD_FORMAT = _format_of(COLUMNS[: -len(SETPOINT_COLUMNS)])
_SETPOINT_FORMAT = _format_of(SETPOINT_COLUMNS)
_ROW_FORMAT = _HEAD_FORMAT + "," + _SETPOINT_FORMAT + "\n"
"""One row: 12 significant digits (γ to 1e-11 s, positions to 1e-10 m at 150 m), no quoting
needed (text fields hold no commas), three times faster than ``csv.writer`` with ``repr``."""
_FAST_FORMAT = _HEAD_FORMAT + ",%s\n"
"""A row whose setpoint columns were formatted once per setpoint (:meth:`FlightLog.write_fast`)."""


def format_row(row: FlightRow) -> str:
    """One line of ``flight.csv`` (with its newline)."""
    return _ROW_FORMAT % tuple(row.values())


def format_fast_row(head: tuple[Any, ...]) -> str:
    """The line :meth:`FlightLog.write_fast` writes for ``head`` (see there)."""
    return _FAST_FORMAT % head


def format_setpoint_columns(values: Sequence[float]) -> str:
    """The text of the :data:`SETPOINT_COLUMNS` of a row (what :meth:`FlightLog.write_fast`
    takes): the agent formats it once per setpoint sent, not once per row."""
    return _SETPOINT_FORMAT % tuple(values)


@dataclass(frozen=True, slots=True)
class FlightRow:
    """One tick of one agent (vectors in scenario ENU unless named NED)."""

    t_s: float
    t_mission_s: float
    phase: str
    mode: str
    armed: bool
    link_ok: bool
    gamma: float = NAN
    gamma_dot: float = NAN
    gamma_ddot: float = NAN
    gamma_dot_d: float = NAN
    alpha_bar: float = NAN
    e_pf_enu_m: tuple[float, float, float] = (NAN, NAN, NAN)
    p_enu_m: tuple[float, float, float] = (NAN, NAN, NAN)
    v_enu_m_s: tuple[float, float, float] = (NAN, NAN, NAN)
    pd_enu_m: tuple[float, float, float] = (NAN, NAN, NAN)
    neighbours: tuple[int, ...] = ()
    sp_pos_ned_m: tuple[float, float, float] = (NAN, NAN, NAN)
    sp_vel_ned_m_s: tuple[float, float, float] = (NAN, NAN, NAN)
    sp_acc_ned_m_s2: tuple[float, float, float] = (NAN, NAN, NAN)
    sp_yaw_rad: float = NAN
    sp_rates_rad_s: tuple[float, float, float] = (NAN, NAN, NAN)
    sp_thrust: float = NAN

    def values(self) -> list[Any]:
        """The row in :data:`COLUMNS` order (floats are written by ``csv`` with ``repr``)."""
        e = self.e_pf_enu_m
        return [
            self.t_s,
            self.t_mission_s,
            self.phase,
            self.mode.replace(",", ";"),
            int(self.armed),
            int(self.link_ok),
            self.gamma,
            self.gamma_dot,
            self.gamma_ddot,
            self.gamma_dot_d,
            self.alpha_bar,
            *e,
            math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]),
            *self.p_enu_m,
            *self.v_enu_m_s,
            *self.pd_enu_m,
            "{" + ";".join(map(str, self.neighbours)) + "}",
            *self.sp_pos_ned_m,
            *self.sp_vel_ned_m_s,
            *self.sp_acc_ned_m_s2,
            self.sp_yaw_rad,
            *self.sp_rates_rad_s,
            self.sp_thrust,
        ]


class FlightLog:
    """Writes one vehicle's ``flight.csv`` and, on :meth:`close`, its ``summary.json``."""

    def __init__(
        self, directory: Path | str, flush_every: int = 100, *, refresh_summary: bool = True
    ) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        path = self.directory / "flight.csv"
        # A restarted agent appends to its vehicle's log (its t_s clock starts again).
        resume = path.exists() and path.stat().st_size > 0
        self._file: TextIO = path.open("a" if resume else "w", newline="", encoding="utf-8")
        if not resume:
            self._file.write(",".join(COLUMNS) + "\n")
        self._rows = 0
        self._lines: list[str] = []  # rows since the last flush
        self._flush_every = flush_every
        self._refresh_summary = refresh_summary
        self._summary_written: dict[str, Any] | None = None
        self.summary: dict[str, Any] = {}
        """What ``summary.json`` holds: rewritten (atomically) with the flushes while it is a
        new object (unless ``refresh_summary=False``: the lockstep harness, which cannot
        crash half-way through, writes it on :meth:`close` only), and on :meth:`close`."""

    @property
    def tlog_path(self) -> Path:
        """Where the MAVLink link should write its tlog."""
        return self.directory / "mavlink.tlog"

    def write(self, row: FlightRow) -> None:
        """Append one row (flushed every ``flush_every`` rows)."""
        self._lines.append(_ROW_FORMAT % tuple(row.values()))
        self._count_row()

    def write_fast(self, head: tuple[Any, ...]) -> None:
        """Append one row given as the values of the columns before :data:`SETPOINT_COLUMNS`
        (as :meth:`FlightRow.values` gives them) followed by the text of the setpoint columns
        (:func:`format_setpoint_columns`): the same text as :meth:`write`, for the agent's
        tick (``tests/agent/test_tick_equivalence.py`` compares the two)."""
        self._lines.append(_FAST_FORMAT % head)
        self._count_row()

    def _count_row(self) -> None:
        self._rows += 1
        if self._rows % self._flush_every == 0:
            self.flush()
            if self._refresh_summary and self.summary is not self._summary_written:
                self.write_summary()

    def flush(self) -> None:
        """Write the rows kept since the last flush to ``flight.csv`` (one write, not one per
        row) and flush the file."""
        if self._lines:
            self._file.write("".join(self._lines))
            self._lines.clear()
        self._file.flush()

    def write_summary(self) -> None:
        """(Re)write ``summary.json`` from :attr:`summary` (atomically)."""
        path = self.directory / "summary.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.summary, indent=2, default=str), encoding="utf-8")
        tmp.replace(path)
        self._summary_written = self.summary

    def close(self) -> None:
        """Flush and close; write the summary."""
        if not self._file.closed:
            self.flush()
            self._file.close()
            self.write_summary()
