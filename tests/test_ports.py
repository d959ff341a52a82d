"""Port allocation: PX4 SITL's numbers, offsets, clear errors for taken ports."""

from __future__ import annotations

import socket

import pytest

from tcpf_core.ports import PortInUseError, PortPlan, check_free, find_free_plan


def test_px4_sitl_ports() -> None:
    vp = PortPlan().vehicle(2)
    assert (vp.offboard_listen, vp.offboard_remote, vp.gcs_listen, vp.gcs_remote) == (
        14582,
        14542,
        18572,
        14550,
    )
    assert PortPlan(offset=1000).vehicle(0).offboard_remote == 15540
    with pytest.raises(ValueError):
        PortPlan().vehicle(255)


def test_every_port_of_a_full_fleet_is_distinct() -> None:
    # Instance 10 would send to the GCS port, 20 to the bridge, 40 to instance 0's listen port
    # with PX4's 14540 + i; the plan moves instances >= 10 to their own block.
    plan = PortPlan()
    ports = [plan.vehicle(0).gcs_remote, plan.bridge(), plan.zenoh(0)]
    for i in range(255):
        vp = plan.vehicle(i)
        ports += [vp.offboard_listen, vp.offboard_remote, vp.gcs_listen]
    assert len(ports) == len(set(ports))
    assert plan.vehicle(9).offboard_remote == 14549
    assert plan.vehicle(10).offboard_remote == 15550
    assert PortPlan(offset=300).vehicle(19).offboard_remote == 15859


def test_taken_port_is_named() -> None:
    plan = find_free_plan(1)
    port = plan.vehicle(0).offboard_listen
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        with pytest.raises(PortInUseError, match=f"UDP port {port} \\(vehicle 1 offboard link\\)"):
            check_free(plan.udp_ports([0]))
        other = find_free_plan(1, start=plan.offset)
        assert other.offset != plan.offset
