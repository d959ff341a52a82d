"""Coordination over real processes: the schedule on receive, a pace change at its announced
time, a dead neighbour dropped as stale, and only PX4-documented MAVLink sent by the agents.

One SITL flight of the paper fleet (module-scoped) serves every test: arm, take off, prepare,
start; at mission time 2 s the GCS announces γ̇_d = 0.8 from mission time 5 s; at 7 s the agent
of vehicle 5 is killed; at 11 s the fleet holds and comes down.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest
from fleet_helpers import FleetHands, assert_all_down, launch, wait_until
from px4_reference import PX4_OFFBOARD_MESSAGES

from tcpf_core.transport.wire import AgentPhase, Command, LandedState
from tcpf_gcs.gcs.fleet_view import FleetView

pytestmark = pytest.mark.slow

PACE_AT_S, PACE_RATE = 5.0, 0.8
KILL_AT_S = 7.0
END_AT_S = 11.0
DEAD = 5


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory):
    run_dir = tmp_path_factory.mktemp("coordination") / "run"
    L = launch(Path("scenarios/paper_5quad.toml"), run_dir, clock="sim", cohost_sims=True)
    hands = None
    try:
        L.up()
        s, ids = L.session, list(L.scenario.vehicle_ids)
        hands = FleetHands(L)
        clock, until, command = hands.clock, hands.until, hands.command
        view = FleetView(s, clock.monotonic)

        def all_t(pred) -> bool:
            snap = view.snapshot()
            return all(v in snap and pred(snap[v]) for v in ids)

        command(ids, Command.arm(), 3.0)
        command(ids, Command.takeoff(5.0), 3.0)
        until(
            lambda: all_t(
                lambda x: (
                    x.telemetry.landed_state == LandedState.IN_AIR
                    and x.telemetry.position_enu_m[2] > 4.0
                )
            ),
            60,
            "takeoff",
        )
        command(ids, Command.prepare(), 6.0)
        until(lambda: all_t(lambda x: x.telemetry.phase == AgentPhase.READY), 90, "ready")
        t0 = clock.wall_ns() + 1_000_000_000
        command(ids, Command.start(t0), 2.0)

        def mission_s() -> float:
            return (clock.wall_ns() - t0) / 1e9

        until(lambda: mission_s() >= 2.0, 10, "mission time 2 s")
        command(ids, Command.pace(PACE_RATE, PACE_AT_S), 2.0)
        until(lambda: mission_s() >= KILL_AT_S, 10, "mission time 7 s")
        dead = L.supervisor.processes[f"vehicle {DEAD} agent"]
        os.kill(dead.pid, signal.SIGKILL)
        wait_until(lambda: dead.popen.poll() is not None, 5, "agent dead")
        until(lambda: mission_s() >= END_AT_S, 10, "mission time 11 s")
        alive = [v for v in ids if v != DEAD]
        command(alive, Command.hold(), 3.0)
        missing = command([DEAD], Command.hold(), 2.0, ok=False)[DEAD]
        view.close()
    finally:
        if hands is not None:
            hands.close()
        L.down()
        assert_all_down(L)
    yield L, run_dir, t0, missing


def _rows(run_dir: Path, vid: int) -> list[dict[str, str]]:
    with (run_dir / "vehicles" / str(vid) / "flight.csv").open() as f:
        return list(csv.DictReader(f))


def test_pace_change_applies_at_the_announced_time(flight) -> None:
    L, run_dir, _t0, _ = flight
    for vid in L.scenario.vehicle_ids:
        rows = [r for r in _rows(run_dir, vid) if r["phase"] == "RUNNING"]
        t = np.array([float(r["t_mission_s"]) for r in rows])
        gd = np.array([float(r["gamma_dot_d"]) for r in rows])
        assert np.all(gd[t < PACE_AT_S] == 1.0)
        assert np.all(gd[(t >= PACE_AT_S) & (t < KILL_AT_S)] == PACE_RATE)
        if vid != DEAD:
            late = np.array([float(r["gamma_dot"]) for r in rows])[(t > 9.0) & (t < END_AT_S)]
            assert np.all(np.abs(late - PACE_RATE) < 0.05)


def test_only_active_edges_are_used(flight) -> None:
    """Every neighbour whose γ entered the law in a tick had its edge active in that tick."""
    L, run_dir, _t0, _ = flight
    sched = L.scenario.schedule
    checked = 0
    for vid in L.scenario.vehicle_ids:
        prev_t = None
        for r in _rows(run_dir, vid):
            t = float(r["t_mission_s"])
            if r["phase"] != "RUNNING" or prev_t is None or math.isnan(t):
                prev_t = t if r["phase"] == "RUNNING" else None
                continue
            used = [int(x) for x in r["neighbours"].strip("{}").split(";") if x]
            # Every neighbour active somewhere in (prev_t, t]: the graph after prev_t and after
            # every switch before t.
            active = set(sched.graph_at(prev_t + 1e-9).neighbours(vid))
            sw = sched.next_switch_after_s(prev_t)
            while sw < t:
                active |= set(sched.graph_at(sw + 1e-9).neighbours(vid))
                sw = sched.next_switch_after_s(sw)
            assert set(used) <= active, (vid, t, used, active)
            checked += len(used)
            prev_t = t
    assert checked > 1000


def test_link_counters_match_the_schedule(flight) -> None:
    L, run_dir, _t0, _ = flight
    for vid in L.scenario.vehicle_ids:
        if vid == DEAD:
            continue
        s = json.loads((run_dir / "vehicles" / str(vid) / "summary.json").read_text())
        for j, c in s["links"].items():
            assert int(j) in L.scenario.schedule.in_neighbours[vid]
            assert c["received"] > 500
            # One slot in three: ~2/3 of the samples arrive while the edge is inactive.
            assert 0.55 < c["dropped_by_schedule"] / c["received"] < 0.78
            assert c["dropped_by_loss"] == 0
            assert c["used"] > 0


def test_dead_neighbour_is_dropped_as_stale(flight) -> None:
    L, run_dir, _t0, missing = flight
    assert missing.status.name == "UNKNOWN_VEHICLE"  # its token went away with the process
    listeners = [v for v in L.scenario.vehicle_ids if DEAD in L.scenario.schedule.in_neighbours[v]]
    assert listeners
    for vid in listeners:
        s = json.loads((run_dir / "vehicles" / str(vid) / "summary.json").read_text())
        assert s["links"][str(DEAD)]["stale"] > 0
        rows = [r for r in _rows(run_dir, vid) if r["phase"] == "RUNNING"]
        late = [r for r in rows if float(r["t_mission_s"]) > KILL_AT_S + 1.0]
        assert late
        for r in late:
            assert str(DEAD) not in r["neighbours"].strip("{}").split(";")
        used_before = [r for r in rows if 3.0 < float(r["t_mission_s"]) < KILL_AT_S]
        assert any(str(DEAD) in r["neighbours"] for r in used_before)


def test_agents_send_only_what_px4_documents_for_offboard(flight) -> None:
    import os as _os

    _os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    L, run_dir, _t0, _ = flight
    for vid in L.scenario.vehicle_ids:
        tlog = mavutil.mavlink_connection(str(run_dir / "vehicles" / str(vid) / "mavlink.tlog"))
        sent = set()
        while (m := tlog.recv_match()) is not None:
            if m.get_srcComponent() == 191:  # the agent (onboard computer component)
                sent.add(m.get_type())
        assert {"SET_POSITION_TARGET_LOCAL_NED", "HEARTBEAT", "COMMAND_LONG"} <= sent
        assert sent <= PX4_OFFBOARD_MESSAGES, sent - PX4_OFFBOARD_MESSAGES
