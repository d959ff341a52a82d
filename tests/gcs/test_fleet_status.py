"""The fleet table, the coordination error and the in-flight warnings (pure, no fleet)."""

from __future__ import annotations

import io
import math

import pytest

from tcpf_core.transport.wire import AgentPhase, LandedState, LinkCounters, LinkState, Telemetry
from tcpf_gcs.cli.gcs_common import console_for, fleet_table
from tcpf_gcs.cli.monitor import monitor_frame, monitor_json
from tcpf_gcs.gcs.fleet_status import (
    FleetWatch,
    VehicleRow,
    WatchSettings,
    build_rows,
    coordination_error_s,
    px4_mode_name,
)
from tcpf_gcs.gcs.fleet_view import EventRecord, VehicleSnapshot

OFFBOARD = 6 << 16
LOITER = 4 << 16 | 3 << 24


def _telem(
    gamma: float = math.nan,
    gamma_dot: float = math.nan,
    *,
    phase: AgentPhase = AgentPhase.RUNNING,
    link: LinkState = LinkState.OK,
    mode: int = OFFBOARD,
    battery: float = 80.0,
) -> Telemetry:
    return Telemetry(
        link_state=link,
        custom_mode=mode,
        armed=True,
        landed_state=LandedState.IN_AIR,
        battery_pct=battery,
        position_enu_m=(1.0, 2.0, 3.0),
        velocity_enu_m_s=(0.0, 7.5, 0.0),
        gamma=gamma,
        gamma_dot=gamma_dot,
        e_pf_m=0.4,
        alpha_bar=0.01,
        neighbours_used=(2, 5),
        links=(LinkCounters(2, 100, 40, 3, 1), LinkCounters(5, 50, 20, 0, 2)),
        phase=phase,
    )


def _snap(v: int, t: Telemetry, received_s: float, mission_s: float) -> VehicleSnapshot:
    return VehicleSnapshot(v, t, received_s, mission_s)


def test_px4_mode_names_come_from_the_link_module() -> None:
    assert px4_mode_name(OFFBOARD) == "OFFBOARD"
    assert px4_mode_name(LOITER) == "AUTO.LOITER"


def test_rows_cover_every_vehicle_alive_heard_or_named() -> None:
    snaps = {1: _snap(1, _telem(5.0, 1.0), 10.0, 5.0), 3: _snap(3, _telem(), 9.0, math.nan)}
    rows = build_rows(snaps, alive={1, 2}, now_s=10.5)
    assert [r.vehicle_id for r in rows] == [1, 2, 3]
    r1, r2, r3 = rows
    assert r1.alive and r1.mode == "OFFBOARD" and r1.link == "OK" and r1.phase == "RUNNING"
    assert r1.telemetry_age_s == pytest.approx(0.5)
    assert r1.mission_time_s == pytest.approx(5.5)
    assert (r1.rx, r1.dropped_by_schedule, r1.dropped_by_loss, r1.stale) == (150, 60, 3, 3)
    assert not r2.has_telemetry and r2.alive
    assert r3.has_telemetry and not r3.alive
    only = build_rows(snaps, alive={1, 2}, now_s=10.5, vehicles=[7, 1])
    assert [r.vehicle_id for r in only] == [1, 7]
    assert only[1].as_dict()["telemetry_age_s"] is None  # inf → JSON null


def test_coordination_error_removes_sampling_skew() -> None:
    # Same γ trajectory γ = 1.05 t for both, sampled 80 ms apart: the error is 0, not 84 ms.
    snaps = {
        1: _snap(1, _telem(1.05 * 10.00, 1.05), 100.0, 10.00),
        2: _snap(2, _telem(1.05 * 10.08, 1.05), 100.08, 10.08),
    }
    rows = build_rows(snaps, {1, 2}, 100.1)
    assert coordination_error_s(rows) == pytest.approx(0.0, abs=1e-12)
    snaps[3] = _snap(3, _telem(10.08 * 1.05 - 0.03, 1.05), 100.05, 10.08)
    assert coordination_error_s(build_rows(snaps, {1, 2, 3}, 100.1)) == pytest.approx(0.03)
    # Vehicles not flying the mission (handed over, preparing) do not count.
    snaps[3] = _snap(3, _telem(3.0, 1.0, phase=AgentPhase.HANDED_OVER), 100.05, 10.08)
    assert coordination_error_s(build_rows(snaps, {1, 2, 3}, 100.1)) == pytest.approx(0.0)
    assert math.isnan(coordination_error_s(build_rows({1: snaps[1]}, {1}, 100.1)))


def test_watch_warns_stale_lost_gone_link_battery_and_coordination() -> None:
    watch = FleetWatch(WatchSettings(coord_error_s=0.1), standing=["schedule violates A3"])
    snaps = {
        1: _snap(1, _telem(10.0, 1.0), 99.9, 10.0),
        2: _snap(2, _telem(10.05, 1.0, link=LinkState.LOST, battery=15.0), 98.5, 10.0),
        3: _snap(3, _telem(10.0, 1.0), 90.0, 10.0),
    }
    rows = build_rows(snaps, alive={1, 2}, now_s=100.0, vehicles=[1, 2, 3, 4])
    texts = {w.key: w.text for w in watch.update(rows, 100.0)}
    assert texts[("standing", 0)] == "schedule violates A3"
    assert "stale" in texts[("stale", 2)]
    assert "lost" in texts[("lost", 3)]
    assert ("gone", 3) in texts and ("gone", 4) in texts and ("lost", 4) in texts
    assert ("mavlink", 2) in texts and ("battery", 2) in texts
    assert ("coord", 0) not in texts  # vehicle 3's γ is old but carried forward: 50 ms spread
    assert ("stale", 1) not in texts and ("gone", 1) not in texts


def test_watch_warns_when_the_error_grows_or_exceeds_the_threshold() -> None:
    watch = FleetWatch(WatchSettings(coord_error_s=0.1, growth_window_s=3.0))

    def rows(err: float, t: float) -> list[VehicleRow]:
        snaps = {
            1: _snap(1, _telem(t, 1.0), t, t),
            2: _snap(2, _telem(t + err, 1.0), t, t),
        }
        return build_rows(snaps, {1, 2}, t)

    keys = [{w.key for w in watch.update(rows(e, t), t)} for t, e in enumerate((0.01, 0.012))]
    assert keys == [set(), set()]
    # 7× in 2 s but below 90 % of the threshold: not yet a warning.
    assert {w.key for w in watch.update(rows(0.085, 2.0), 2.0)} == set()
    assert {w.key for w in watch.update(rows(0.095, 2.5), 2.5)} == {("growing", 0)}
    assert {w.key for w in watch.update(rows(0.2, 3.0), 3.0)} == {("growing", 0), ("coord", 0)}
    # Steady at 95 ms for longer than the window: no longer "growing", and under threshold.
    for t in (7.0, 8.0, 11.0):
        last = {w.key for w in watch.update(rows(0.095, t), t)}
    assert last == set()


def test_a_nominal_paper_flight_raises_no_coordination_warning(tmp_path) -> None:
    # The γ of every vehicle of a lockstep paper flight, replayed through the watch at the
    # GCS's 5 Hz: the start-up transient is no warning.
    import numpy as np

    from tcpf_core.scenario import load_scenario
    from tcpf_gcs.lockstep import run_lockstep

    scenario = load_scenario("scenarios/paper_5quad.toml")
    run_lockstep(scenario, tmp_path)
    logs = {
        v: np.genfromtxt(
            tmp_path / "vehicles" / str(v) / "flight.csv",
            delimiter=",",
            names=True,
            dtype=None,
            encoding="utf-8",
        )
        for v in scenario.vehicle_ids
    }
    watch = FleetWatch(WatchSettings())
    peak, warnings = 0.0, set()
    for t in np.arange(0.0, scenario.mission.t_f_s, 0.2):
        snaps = {}
        for v, d in logs.items():
            k = int(np.searchsorted(d["t_mission_s"], t))
            snaps[v] = _snap(v, _telem(float(d["gamma"][k]), float(d["gamma_dot"][k])), t, t)
        rows = build_rows(snaps, set(logs), t)
        peak = max(peak, coordination_error_s(rows))
        warnings |= {w.key for w in watch.update(rows, t)}
    assert 0.03 < peak < WatchSettings().coord_error_s  # a real transient, under the threshold
    assert warnings == set()


def _render(renderable: object) -> str:
    buf = io.StringIO()
    console_for(buf).print(renderable)
    return buf.getvalue()


def test_tables_show_every_vehicle() -> None:
    snaps = {v: _snap(v, _telem(5.0 + v / 1000, 1.0), 10.0, 5.0) for v in (1, 2, 3, 4, 5)}
    rows = build_rows(snaps, {1, 2, 3, 4, 5}, 10.2, vehicles=[1, 2, 3, 4, 5, 9])
    text = _render(fleet_table(rows))
    for v in (1, 2, 3, 4, 5, 9):
        assert f"│ {v:7d} │" in text
    assert "NOT ALIVE" in text and "OFFBOARD" in text and "5.003" in text
    events = [EventRecord(9.0, 3, 4.0, 30, "vehicle 3: link back: re-engaging OFFBOARD")]
    watch = FleetWatch(standing=["a standing warning"])
    frame = monitor_frame(rows, watch.update(rows, 10.2), events, fleet="paper", refreshes=7)
    text = _render(frame)
    assert "rx / sched / loss / stale" in text and "150 / 60 / 3 / 3" in text
    assert "WARNING: a standing warning" in text and "re-engaging OFFBOARD" in text
    assert "coordination error max|γ_i − γ_j| 4.0 ms" in text and "refresh 7" in text
    doc = monitor_json(rows, [], fleet="paper", now_s=10.2)
    assert len(doc["vehicles"]) == 6 and doc["coordination_error_s"] == pytest.approx(0.004)
    assert "no agent alive" in _render(monitor_frame([], [], [], fleet="paper"))
