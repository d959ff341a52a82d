"""What PX4 documents, for tests that check our agents and simulators against it."""

from __future__ import annotations

PX4_OFFBOARD_MESSAGES = frozenset(
    {
        # https://docs.px4.io/main/en/flight_modes/offboard.html ("MAVLink Messages")
        "SET_POSITION_TARGET_LOCAL_NED",
        "SET_POSITION_TARGET_GLOBAL_INT",
        "SET_ATTITUDE_TARGET",
        # https://docs.px4.io/main/en/mavlink/protocols ("Supported Microservices"):
        # Heartbeat/Connection Protocol
        "HEARTBEAT",
        # Command Protocol
        "COMMAND_LONG",
        "COMMAND_INT",
        # Parameter Protocol
        "PARAM_REQUEST_READ",
        "PARAM_REQUEST_LIST",
        "PARAM_SET",
    }
)
"""What PX4 documents for an offboard/companion client to send (pages cited per entry)."""
