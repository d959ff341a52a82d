"""The paper mission over real processes, UDP MAVLink and Zenoh (the SITL harness)."""

from __future__ import annotations

import json
import math

import pytest

from tcpf_gcs.gcs.fleet_view import FleetView
from tcpf_gcs.gcs.mission import run_mission

pytestmark = pytest.mark.slow


def test_paper_mission_in_sitl(paper_fleet) -> None:
    L = paper_fleet
    view = FleetView(L.session, L.clock.monotonic, L.run_dir / "gcs" / "events.csv")
    out = run_mission(L.session, L.scenario, view, start_lead_s=1.5)
    L.record(t0_utc_ns=out.t0_utc_ns)
    view.close()
    L.down()
    arrivals = {}
    for vid in L.scenario.vehicle_ids:
        s = json.loads((L.run_dir / "vehicles" / str(vid) / "summary.json").read_text())
        arrivals[vid] = s["arrival_mission_s"]
        assert s["t0_utc_ns"] == out.t0_utc_ns
        for counters in s["links"].values():
            assert counters["used"] > 0
    assert all(t is not None for t in arrivals.values())
    spread = max(arrivals.values()) - min(arrivals.values())
    assert spread <= 0.05, arrivals
    # The GCS's telemetry-based estimate agrees with the agents' own logs.
    for vid, t in out.arrival_s.items():
        assert math.isclose(t, arrivals[vid], abs_tol=0.05)
