"""A pymavlink client of one vehicle link for tests, as a GCS or companion computer uses it.

Importable from any test module as ``from mav_client import MavClient`` (``tests/`` is on
``sys.path``). Importing it sets ``MAVLINK20`` before pymavlink is imported (MAVLink 2 and
working signing).
"""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Callable
from typing import Any

os.environ["MAVLINK20"] = "1"  # before pymavlink: MAVLink 2 and working signing
from pymavlink import mavutil

mavlink = mavutil.mavlink
__all__ = ["MavClient", "drain_mavlink", "mavlink"]
_STREAMED = {
    "ATTITUDE",
    "ATTITUDE_QUATERNION",
    "LOCAL_POSITION_NED",
    "GLOBAL_POSITION_INT",
    "HIGHRES_IMU",
    "ATTITUDE_TARGET",
    "POSITION_TARGET_LOCAL_NED",
    "VFR_HUD",
    "GPS_RAW_INT",
    "SYS_STATUS",
    "EXTENDED_SYS_STATE",
    "TIMESYNC",
    "HEARTBEAT",
    "BAD_DATA",
}


def drain_mavlink(conn: Any, limit: int = 100_000) -> list[Any]:
    """Every message already pending on a pymavlink connection, read without blocking.

    A client that stops reading while a vehicle streams at it fills its socket's receive
    buffer within a second, and the kernel drops what arrives next, a COMMAND_ACK as readily as
    an ATTITUDE (measured: 22 of 30 ACKs lost after 1 s without reading, at --speedup 3). Read
    what is pending before sending a command, as a GCS that reads all the time would.
    """
    out = []
    for _ in range(limit):
        msg = conn.recv_match(blocking=False)
        if msg is None:
            break
        out.append(msg)
    return out


class MavClient:
    """A pymavlink client of one vehicle link.

    By default it binds the link's default remote port on loopback (``udpin``), as
    MAVSDK and QGroundControl do; ``connect_to`` instead sends to the vehicle's listening
    port from an ephemeral one (``udpout``), a peer the vehicle must learn.
    """

    def __init__(
        self,
        port: int,
        *,
        connect_to: bool = False,
        sysid: int = 245,
        compid: int = 190,
        signing_key: bytes | None = None,
        link_id: int = 2,
    ) -> None:
        url = f"udpout:127.0.0.1:{port}" if connect_to else f"udpin:127.0.0.1:{port}"
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid)
        self.mav = self.conn.mav
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True, link_id=link_id)
        self.target = 1
        self._backlog: list[Any] = []  # seen while waiting for an ACK (e.g. a requested msg)

    def close(self) -> None:
        self.conn.close()

    def recv(
        self,
        types: str | list[str] | None = None,
        timeout_s: float = 5.0,
        cond: Callable[[Any], bool] | None = None,
    ) -> Any:
        """The next message of ``types`` satisfying ``cond`` within ``timeout_s``, else None."""
        wanted = [types] if isinstance(types, str) else types
        for k, msg in enumerate(self._backlog):
            if (wanted is None or msg.get_type() in wanted) and (cond is None or cond(msg)):
                del self._backlog[k]
                return msg
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            msg = self.conn.recv_match(type=types, blocking=True, timeout=min(remaining, 0.5))
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            if cond is None or cond(msg):
                return msg

    def wait(
        self,
        types: str | list[str],
        timeout_s: float = 10.0,
        cond: Callable[[Any], bool] | None = None,
    ) -> Any:
        """Like :meth:`recv` but failing the test on timeout."""
        msg = self.recv(types, timeout_s, cond)
        assert msg is not None, f"no {types} within {timeout_s} s"
        return msg

    def wait_heartbeat(self, timeout_s: float = 10.0) -> Any:
        hb = self.wait("HEARTBEAT", timeout_s, lambda m: m.get_srcComponent() == 1)
        self.target = hb.get_srcSystem()
        return hb

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command(
        self, command: int, *params: float, target: int | None = None, timeout_s: float = 5.0
    ) -> int | None:
        """COMMAND_LONG; the result of its COMMAND_ACK (None if none came)."""
        p = list(params) + [0.0] * (7 - len(params))
        self._drain()
        self.mav.command_long_send(target if target is not None else self.target, 1, command, 0, *p)
        return self._ack(command, timeout_s)

    def _drain(self) -> None:
        """Read what is pending (a full socket buffer would drop the ACK to come), keeping
        the messages that are not streams."""
        self._keep(drain_mavlink(self.conn))

    def _keep(self, msgs: list[Any]) -> None:
        """Put the messages that are not streams in the backlog (the newest 100)."""
        kept = [m for m in msgs if m.get_type() not in _STREAMED]
        self._backlog = [*self._backlog, *kept][-100:]

    def _ack(self, command: int, timeout_s: float) -> int | None:
        """Wait for the ACK of ``command``, keeping the replies that precede it."""
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            msg = self.conn.recv_match(blocking=True, timeout=min(remaining, 0.5))
            if msg is None:
                continue
            if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                return msg.result
            self._keep([msg])
        return None

    def command_int(
        self,
        command: int,
        frame: int,
        params: tuple[float, float, float, float],
        x: int,
        y: int,
        z: float,
        timeout_s: float = 5.0,
    ) -> int | None:
        """COMMAND_INT; the result of its COMMAND_ACK (None if none came)."""
        self._drain()
        self.mav.command_int_send(self.target, 1, frame, command, 0, 0, *params, x, y, z)
        return self._ack(command, timeout_s)

    def set_mode(self, main: int, sub: int = 0) -> int | None:
        return self.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub
        )

    def custom_mode(self, timeout_s: float = 5.0) -> int:
        return self.wait_heartbeat(timeout_s).custom_mode

    def wait_mode(self, value: int, timeout_s: float = 20.0) -> Any:
        return self.wait(
            "HEARTBEAT", timeout_s, lambda m: m.get_srcComponent() == 1 and m.custom_mode == value
        )

    def wait_altitude(self, alt_m: float, tol_m: float = 0.2, timeout_s: float = 30.0) -> Any:
        return self.wait(
            "GLOBAL_POSITION_INT", timeout_s, lambda m: abs(m.relative_alt / 1000.0 - alt_m) < tol_m
        )

    def param_set(self, name: str, value: float, int_param: bool = False) -> Any:
        raw = struct.unpack("<f", struct.pack("<i", int(value)))[0] if int_param else value
        ptype = mavlink.MAV_PARAM_TYPE_INT32 if int_param else mavlink.MAV_PARAM_TYPE_REAL32
        self.mav.param_set_send(self.target, 1, name.encode(), raw, ptype)
        return self.wait("PARAM_VALUE", 5.0, lambda m: m.param_id == name)
