"""An agent killed mid-mission and restarted rejoins from its vehicle and its neighbours, and
takes up the pace change the GCS announced while it was down."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
from pathlib import Path

import pytest
from fleet_helpers import FleetHands, assert_all_down, launch, wait_until

from tcpf_core.transport.wire import AgentPhase, Command, LandedState
from tcpf_gcs.gcs.fleet_view import FleetView

pytestmark = pytest.mark.slow

VICTIM, KILL_AT_S = 2, 6.0
PACE_RATE = 0.95  # announced while the victim is down (the scenario's: 1.0, then 0.9 at 15.3 s)


def test_killed_agent_rejoins_without_a_jump(tmp_path: Path) -> None:
    """On the fleet clock (the simulators co-hosted, an agent process per vehicle): the test
    takes part in the clock, so the kill, the pace change and the restart happen at fleet times
    that do not depend on the machine's load."""
    L = launch(Path("scenarios/paper_5quad.toml"), tmp_path / "run", clock="sim", cohost_sims=True)
    hands = None
    try:
        L.up()
        s, ids = L.session, list(L.scenario.vehicle_ids)
        hands = FleetHands(L)
        clock, until, command = hands.clock, hands.until, hands.command
        view = FleetView(L.session, clock.monotonic, L.run_dir / "gcs" / "events.csv")

        def all_t(pred) -> bool:
            snap = view.snapshot()
            return all(v in snap and pred(snap[v].telemetry) for v in ids)

        command(ids, Command.arm(), 3.0)
        command(ids, Command.takeoff(5.0), 3.0)
        until(
            lambda: all_t(
                lambda t: t.landed_state == LandedState.IN_AIR and t.position_enu_m[2] > 4.0
            ),
            60,
            "takeoff",
        )
        command(ids, Command.prepare(), 6.0)
        until(lambda: all_t(lambda t: t.phase == AgentPhase.READY), 90, "ready")
        t0 = clock.wall_ns() + 1_000_000_000
        command(ids, Command.start(t0), 2.0)
        until(lambda: (clock.wall_ns() - t0) / 1e9 >= KILL_AT_S, 15, "mission time 6 s")
        name = f"vehicle {VICTIM} agent"
        os.kill(L.supervisor.processes[name].pid, signal.SIGKILL)
        wait_until(lambda: L.supervisor.processes[name].popen.poll() is not None, 5, "agent dead")
        others = [v for v in ids if v != VICTIM]
        pace_at = (clock.wall_ns() - t0) / 1e9 + 0.5
        command(others, Command.pace(PACE_RATE, pace_at), 2.0)
        L.supervisor.restart(name)
        hands.wait_joining(f"agent/agent-{VICTIM}")  # its start-up costs no fleet time
        until(lambda: VICTIM in s.alive(), 20, "agent back")
        until(
            lambda: (
                view.get(VICTIM) is not None
                and view.get(VICTIM).telemetry.phase == AgentPhase.RUNNING
            ),
            20,
            "rejoined",
        )
        # Every vehicle arrives; the restarted one catches up through the coordination law.
        t_f = L.scenario.mission.t_f_s
        until(lambda: all_t(lambda t: t.gamma >= t_f), 60, "arrival")
        clock.sleep(0.5)  # the last rows of the logs
        view.close()
    finally:
        if hands is not None:
            hands.close()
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
