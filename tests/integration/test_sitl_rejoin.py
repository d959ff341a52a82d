"""An agent killed mid-mission and restarted rejoins from its vehicle and its neighbours, and
takes up the pace change the GCS announced while it was down."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import time
from pathlib import Path

import pytest
from fleet_helpers import assert_all_down, assert_replies_ok, launch, wait_until

from tcpf_gcs.gcs.fleet_view import FleetView
from tcpf_gcs.wire import AgentPhase, Command, LandedState

pytestmark = pytest.mark.slow

VICTIM, KILL_AT_S = 2, 6.0
PACE_RATE = 0.95  # announced while the victim is down (the scenario's: 1.0, then 0.9 at 15.3 s)


def test_killed_agent_rejoins_without_a_jump(tmp_path: Path) -> None:
    L = launch(Path("scenarios/paper_5quad.toml"), tmp_path / "run")
    try:
        L.up()
        s, ids = L.session, list(L.scenario.vehicle_ids)
        view = FleetView(L.session, L.clock.monotonic, L.run_dir / "gcs" / "events.csv")

        def all_t(pred) -> bool:
            snap = view.snapshot()
            return all(v in snap and pred(snap[v].telemetry) for v in ids)

        assert_replies_ok(s.command(ids, Command.arm(), timeout_s=3.0))
        assert_replies_ok(s.command(ids, Command.takeoff(5.0), timeout_s=3.0))
        wait_until(
            lambda: all_t(
                lambda t: t.landed_state == LandedState.IN_AIR and t.position_enu_m[2] > 4.0
            ),
            60,
            "takeoff",
        )
        assert_replies_ok(s.command(ids, Command.prepare(), timeout_s=6.0))
        wait_until(lambda: all_t(lambda t: t.phase == AgentPhase.READY), 90, "ready")
        t0 = time.time_ns() + 1_000_000_000
        assert_replies_ok(s.command(ids, Command.start(t0), timeout_s=2.0))
        wait_until(lambda: (time.time_ns() - t0) / 1e9 >= KILL_AT_S, 15, "mission time 6 s")
        name = f"vehicle {VICTIM} agent"
        old = L.supervisor.processes[name].pid
        os.kill(old, signal.SIGKILL)
        wait_until(lambda: L.supervisor.processes[name].popen.poll() is not None, 5, "agent dead")
        others = [v for v in ids if v != VICTIM]
        pace_at = (time.time_ns() - t0) / 1e9 + 0.5
        assert_replies_ok(s.command(others, Command.pace(PACE_RATE, pace_at), timeout_s=2.0))
        L.supervisor.restart(name)
        wait_until(lambda: VICTIM in s.alive(), 20, "agent back")
        wait_until(
            lambda: (
                view.get(VICTIM) is not None
                and view.get(VICTIM).telemetry.phase == AgentPhase.RUNNING
            ),
            20,
            "rejoined",
        )
        # Every vehicle arrives; the restarted one catches up through the coordination law.
        t_f = L.scenario.mission.t_f_s
        wait_until(lambda: all_t(lambda t: t.gamma >= t_f), 60, "arrival")
        time.sleep(0.5)  # the last rows of the logs
        view.close()
    finally:
        L.down()
        assert_all_down(L)
    events = (L.run_dir / "gcs" / "events.csv").read_text()
    assert f"vehicle {VICTIM}: rejoined the mission" in events
    assert "γ̇_d: the profile of vehicle" in events  # the pace change it missed, taken up
    arrivals, paces = {}, {}
    for vid in ids:
        summary = json.loads((L.run_dir / "vehicles" / str(vid) / "summary.json").read_text())
        arrivals[vid] = summary["arrival_mission_s"]
        paces[vid] = (summary["pace"]["knots_t_s"], summary["pace"]["knots_rate"])
    assert all(p == paces[VICTIM] for p in paces.values()), paces  # one profile in the fleet
    assert paces[VICTIM][1][-1] == PACE_RATE and 15.3 not in paces[VICTIM][0]
    assert max(arrivals.values()) - min(arrivals.values()) < 0.2, arrivals
    # No jump: the first setpoint of the restarted agent is where its vehicle was.
    with (L.run_dir / "vehicles" / str(VICTIM) / "flight.csv").open() as f:
        rows = list(csv.DictReader(f))
    after = [
        r
        for r in rows
        if float(r["t_mission_s"]) > KILL_AT_S + 0.5
        and r["phase"] == "RUNNING"
        and r["sp_pos_n_m"] != "nan"
    ]
    first = after[0]
    e_first = float(first["e_pf_m"])
    assert e_first < 1.0, first
    assert math.isfinite(float(first["gamma"]))
    # It flew the fleet's γ̇_d from its first row on (the scenario's would be 1.0, then 0.9).
    assert {float(r["gamma_dot_d"]) for r in after} == {PACE_RATE}
