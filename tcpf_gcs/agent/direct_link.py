"""A :class:`~tcpf_gcs.agent.link.VehicleLink` that calls a ``SimVehicle`` directly.

Used by the lockstep harness: the same agent code, the same autopilot, no sockets and no
clock. Commands complete within the :meth:`poll` that follows their submission with the
``MAV_RESULT`` the simulated autopilot returns (what its MAVLink endpoint would ACK).

:attr:`DirectLink.connected` cuts the link for fault runs: while it is ``False`` no telemetry
arrives (the last state ages, as a silent vehicle's would), setpoints are lost and commands fail
as unacknowledged ones do on a MAVLink link.
"""

from __future__ import annotations

import math

from sim_vehicles.px4 import FlightMode, MavResult
from sim_vehicles.vehicle import SimVehicle
from tcpf_gcs.agent.link import (
    CommandResult,
    Flavour,
    VehicleCommand,
    VehicleLink,
    VehicleState,
)
from tcpf_gcs.setpoints import AttitudeTarget, PositionTarget

__all__ = ["DirectLink"]

_MODE_NAMES = {
    FlightMode.POSCTL: "POSCTL",
    FlightMode.OFFBOARD: "OFFBOARD",
    FlightMode.AUTO_TAKEOFF: "AUTO.TAKEOFF",
    FlightMode.AUTO_LOITER: "AUTO.LOITER",
    FlightMode.AUTO_RTL: "AUTO.RTL",
    FlightMode.AUTO_LAND: "AUTO.LAND",
}


class DirectLink(VehicleLink):
    """Drive ``vehicle`` in-process; its simulation time is the link clock."""

    def __init__(self, vehicle: SimVehicle) -> None:
        super().__init__(vehicle.vehicle_id, Flavour.PX4)
        self.vehicle = vehicle
        self._state: VehicleState | None = None
        self.connected = True
        """``False``: the link is cut (nothing arrives, nothing is delivered)."""
        self._mode: FlightMode | None = None
        self._mode_fields: tuple[int, str, bool] = (0, "", False)

    def poll(self, now_s: float) -> None:
        if not self.connected:
            for ticket in self._take_submitted():
                name = ticket.command.value
                msg = f"vehicle {self.vehicle_id}: {name} failed: no COMMAND_ACK (link cut)"
                ticket.complete(CommandResult(False, None, msg))
            return
        if not self._submitted.empty():
            for ticket in self._take_submitted():
                result = self._execute(ticket.command, ticket.argument)
                ok = result == MavResult.ACCEPTED
                name = ticket.command.value
                msg = f"vehicle {self.vehicle_id}: {name} {'accepted' if ok else result.name}"
                ticket.complete(CommandResult(ok, int(result), msg))
        self._state = self._read_state(now_s)

    def _read_state(self, now_s: float) -> VehicleState:
        """The vehicle's state now, read from its public attributes.

        The fields :meth:`SimVehicle.telemetry_view` would give (without building the view,
        whose other fields the agent does not use); ``tests/agent/test_tick_equivalence.py``
        checks it against :meth:`_state_from_view`.
        """
        v = self.vehicle
        x = v.flat_state
        ap = v.autopilot
        mode = ap.mode
        if mode is not self._mode:  # (custom_mode, name, in_offboard) change with the mode only
            self._mode = mode
            self._mode_fields = (
                int(mode),
                _MODE_NAMES.get(mode) or str(mode),
                mode == FlightMode.OFFBOARD,
            )
        custom_mode, name, in_offboard = self._mode_fields
        return VehicleState(
            received_s=now_s,
            position_time_s=now_s,
            position_ned_m=(x[0], x[1], x[2]),
            velocity_ned_m_s=(x[3], x[4], x[5]),
            q_wxyz=(x[6], x[7], x[8], x[9]),
            armed=ap.armed,
            custom_mode=custom_mode,
            mode=name,
            in_offboard=in_offboard,
            landed_state=int(ap.landed_state),
            battery_pct=100.0 * v.battery.remaining,
            ekf_origin=v.ekf_origin,
            home=v.home,
        )

    def _state_from_view(self, now_s: float) -> VehicleState:
        """The reference of :meth:`_read_state`: the state built from the telemetry view."""
        view = self.vehicle.telemetry_view()
        return VehicleState(
            received_s=now_s,
            position_time_s=now_s,
            position_ned_m=view.position_ned_m,
            velocity_ned_m_s=view.velocity_ned_m_s,
            q_wxyz=view.q_wxyz,
            armed=view.armed,
            custom_mode=view.custom_mode,
            mode=_MODE_NAMES.get(view.flight_mode, str(view.flight_mode)),
            in_offboard=view.flight_mode == FlightMode.OFFBOARD,
            landed_state=int(view.landed_state),
            battery_pct=100.0 * view.battery.remaining,
            ekf_origin=view.ekf_origin,
            home=view.home,
        )

    def _execute(self, command: VehicleCommand, argument: float) -> MavResult:
        v = self.vehicle
        if command is VehicleCommand.ARM:
            return v.arm()
        if command is VehicleCommand.DISARM:
            return v.disarm()
        if command is VehicleCommand.TAKEOFF:
            alt = None if math.isnan(argument) else v.home.alt_m + argument
            return v.takeoff(alt)
        if command is VehicleCommand.OFFBOARD:
            return v.set_mode(FlightMode.OFFBOARD)
        if command is VehicleCommand.HOLD:
            return v.set_mode(FlightMode.AUTO_LOITER)
        if command is VehicleCommand.LAND:
            return v.land()
        if command is VehicleCommand.RTL:
            return v.return_to_launch()
        raise ValueError(f"unknown command {command}")  # pragma: no cover

    def state(self) -> VehicleState | None:
        return self._state

    def send_setpoint(self, setpoint: PositionTarget | AttitudeTarget, now_s: float) -> None:
        if self.connected:
            self.vehicle.submit_setpoint(setpoint)

    def hover_thrust(self) -> float | None:
        return self.vehicle.get_param("MPC_THR_HOVER")
