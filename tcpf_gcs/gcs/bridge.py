"""Ground side of the MAVLink bridge: the whole fleet's MAVLink on one local UDP endpoint.

``tcpf-gcs bridge --mavlink udpout:127.0.0.1:14550`` lets QGroundControl, MAVProxy or a
pymavlink script on the ground station see every vehicle of the fleet without a radio to each:

* **downlink** — every :class:`~tcpf_core.transport.wire.MavlinkFrame` the agents publish on
  ``tcpf/<fleet>/<id>/mavlink/down`` (:mod:`tcpf_gcs.agent.mavlink_relay`) is sent, unchanged,
  to the ground station (each vehicle keeps its own system id, so QGroundControl shows one
  vehicle per id);
* **uplink** — every datagram the ground station sends is split into frames, each frame is
  routed by its ``target_system`` (:mod:`tcpf_gcs.gcs.mavlink_frames`; 0 or no target field:
  every vehicle) and published on ``.../<id>/mavlink/up``; the agent injects it into its
  vehicle's link and the vehicle's answer comes back down. Frames that cannot be delimited and
  frames for a system that is no known vehicle are dropped and counted;
* **keep-alive** — once a second the bridge sends its own HEARTBEAT (``MAV_TYPE_GCS``, system
  ``system_id``, component ``MAV_COMP_ID_UDP_BRIDGE``) up to every vehicle: the agents relay
  the downlink only while uplink traffic arrives, so this is what turns their relays on before
  the ground station says anything (QGroundControl listening on 14550 speaks only once it has
  heard a vehicle).

Endpoints (:class:`GroundStationUrl`): ``udpout:HOST:PORT`` sends to a ground station that
listens there (QGroundControl's 14550) from a socket bound to an ephemeral port (on 127.0.0.1
for a loopback host) and takes the answers on that socket; ``udpin:HOST:PORT`` listens there
and answers every ground station that sent within ``peer_timeout_s``. ``udp:`` means ``udpin``;
``//`` after the colon is accepted.

Threads: the downlink is sent from the Zenoh thread that delivers it (one ``sendto``); the
uplink, the keep-alive and peer expiry run in :meth:`MavlinkBridge.service`, called in a loop
by :meth:`MavlinkBridge.run`.
"""

from __future__ import annotations

import errno
import math
import select
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Literal

from tcpf_core.ports import PortInUseError
from tcpf_core.transport.wire import MAX_MAVLINK_BYTES, Direction, MavlinkFrame
from tcpf_gcs.gcs.mavlink_frames import heartbeat_frame, pack_frames, route_datagram

__all__ = ["BridgeCounters", "GroundStationUrl", "MavlinkBridge"]

Address = tuple[str, int]
MAV_COMP_ID_UDP_BRIDGE = 240
_LOOPBACK = "127.0.0.1"


@dataclass(frozen=True)
class GroundStationUrl:
    """Where the bridge meets the ground station (``udpout:HOST:PORT`` or ``udpin:HOST:PORT``)."""

    mode: Literal["udpout", "udpin"]
    host: str
    port: int

    @classmethod
    def parse(cls, url: str) -> GroundStationUrl:
        """Parse ``udpout:HOST:PORT``, ``udpin:HOST:PORT``, ``udp:HOST:PORT`` (= udpin).

        ``//`` after the scheme is accepted; an empty host means 127.0.0.1.

        Raises
        ------
        ValueError
            Naming what is wrong.
        """
        scheme, sep, rest = url.partition(":")
        if not sep:
            raise ValueError(f"MAVLink URL {url!r}: expected udpout:HOST:PORT or udpin:HOST:PORT")
        scheme = scheme.lower()
        if scheme == "udp":
            scheme = "udpin"
        if scheme not in ("udpout", "udpin"):
            raise ValueError(f"MAVLink URL {url!r}: scheme must be udpout, udpin or udp")
        rest = rest.removeprefix("//")
        host, sep, port_text = rest.rpartition(":")
        if not sep:
            raise ValueError(f"MAVLink URL {url!r}: no port (expected {scheme}:HOST:PORT)")
        try:
            port = int(port_text)
        except ValueError:
            raise ValueError(f"MAVLink URL {url!r}: port {port_text!r} is not a number") from None
        if not 1 <= port <= 65535:
            raise ValueError(f"MAVLink URL {url!r}: port must be in 1..65535")
        return cls(scheme, host or _LOOPBACK, port)  # type: ignore[arg-type]

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


@dataclass(frozen=True)
class BridgeCounters:
    """What the bridge forwarded and dropped (cumulative)."""

    down_messages: int = 0
    """Downlink MavlinkFrame messages received from the agents."""
    down_bytes: int = 0
    down_sent: int = 0
    """Datagrams sent to ground stations."""
    down_no_ground_station: int = 0
    """Downlink messages not sent: no ground station known yet (``udpin``)."""
    down_send_errors: int = 0
    up_datagrams: int = 0
    """Datagrams received from ground stations."""
    up_frames: int = 0
    up_messages: int = 0
    """Uplink MavlinkFrame messages published (one per destination vehicle and datagram)."""
    up_publish_errors: int = 0
    unparseable: int = 0
    """Stretches of ground-station bytes that were not MAVLink frames (dropped)."""
    unknown_target: int = 0
    """Ground-station frames for a system that is no known vehicle (dropped)."""
    keepalives: int = 0
    """Bridge HEARTBEATs published to vehicles."""
    vehicles_seen: tuple[int, ...] = ()
    """Vehicles whose downlink arrived."""
    ground_stations: tuple[str, ...] = ()
    """Ground-station addresses the downlink goes to."""

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary."""
        out = dict(self.__dict__)
        out["vehicles_seen"] = list(self.vehicles_seen)
        out["ground_stations"] = list(self.ground_stations)
        return out


class MavlinkBridge:
    """Forward the fleet's MAVLink between Zenoh and one local UDP endpoint.

    Parameters
    ----------
    session
        A FleetSession (``on``, ``publish``, ``alive``, ``ground_station_id``); subscribe it to
        ``*/mavlink/down`` only, so that nothing else is decoded.
    url
        The ground-station endpoint (:class:`GroundStationUrl` or its text).
    vehicles
        Bridge only these vehicle ids (default: every vehicle alive or heard from).
    clock
        Monotonic clock, s.
    system_id, component_id
        Identity of the bridge's own HEARTBEAT.
    keepalive_period_s
        Period of that HEARTBEAT to each vehicle.
    peer_timeout_s
        ``udpin``: a ground station silent this long stops receiving the downlink.

    Raises
    ------
    PortInUseError
        If the ``udpin`` port is taken.
    ValueError
        For a bad URL or identity.
    """

    def __init__(
        self,
        session: Any,
        url: GroundStationUrl | str,
        *,
        vehicles: Iterable[int] | None = None,
        clock: Callable[[], float] = time.monotonic,
        system_id: int = 250,
        component_id: int = MAV_COMP_ID_UDP_BRIDGE,
        keepalive_period_s: float = 1.0,
        peer_timeout_s: float = 30.0,
    ) -> None:
        self.url = url if isinstance(url, GroundStationUrl) else GroundStationUrl.parse(url)
        for name, value in (("system_id", system_id), ("component_id", component_id)):
            if not 1 <= value <= 255:
                raise ValueError(f"{name} must be in 1..255, got {value}")
        self._session = session
        self._clock = clock
        self._only = frozenset(vehicles) if vehicles is not None else None
        self.system_id = system_id
        self.component_id = component_id
        self.keepalive_period_s = keepalive_period_s
        self.peer_timeout_s = peer_timeout_s
        self._lock = threading.Lock()
        self._c = {k: 0 for k, v in BridgeCounters().__dict__.items() if isinstance(v, int)}
        self._seen: set[int] = set()
        self._peers: dict[Address, float] = {}
        self._fixed: Address | None = None
        self._hb_seq = 0
        self._next_keepalive_s = -math.inf
        self._closed = False
        self._sock = self._open()
        session.on(MavlinkFrame, self._on_down)

    def _open(self) -> socket.socket:
        u = self.url
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if u.mode == "udpin":
                sock.bind((u.host, u.port))
            else:
                remote = (socket.gethostbyname(u.host), u.port)
                sock.bind((_LOOPBACK if remote[0].startswith("127.") else "0.0.0.0", 0))
                self._fixed = remote
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise PortInUseError(u.port, "MAVLink bridge ground-station endpoint") from exc
            raise
        return sock

    # ------------------------------------------------------------------ public

    @property
    def local_address(self) -> Address:
        """The (host, port) the bridge's socket is bound to."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def counters(self) -> BridgeCounters:
        """A snapshot of the counters."""
        with self._lock:
            return BridgeCounters(
                **self._c,
                vehicles_seen=tuple(sorted(self._seen)),
                ground_stations=tuple(f"{h}:{p}" for h, p in self._destinations()),
            )

    def vehicles(self) -> frozenset[int]:
        """The vehicles the uplink can reach: alive or heard from (and allowed)."""
        with self._lock:
            known = set(self._seen)
        known |= self._session.alive()
        if self._only is not None:
            known &= self._only
        return frozenset(known)

    def run(self, duration_s: float | None = None, stop: threading.Event | None = None) -> None:
        """Call :meth:`service` until ``stop`` is set or ``duration_s`` passed."""
        stop = stop if stop is not None else threading.Event()
        end = math.inf if duration_s is None else self._clock() + duration_s
        while not stop.is_set() and not self._closed:
            left = end - self._clock()
            if left <= 0.0:
                return
            self.service(min(0.1, left))

    def service(self, timeout_s: float = 0.1) -> None:
        """Wait up to ``timeout_s`` for ground-station datagrams; forward them; keep-alive."""
        now = self._clock()
        if now >= self._next_keepalive_s:
            self._next_keepalive_s = now + self.keepalive_period_s
            self._keepalive()
        self._expire_peers(now)
        wait = max(0.0, min(timeout_s, self._next_keepalive_s - now))
        try:
            readable, _, _ = select.select([self._sock], [], [], wait)
        except (OSError, ValueError):  # closed meanwhile
            return
        if not readable:
            return
        for _ in range(256):
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ECONNREFUSED after an ICMP error from a udpout remote
                return
            self._uplink(data, addr)

    def close(self) -> None:
        """Stop forwarding and close the socket (the session is the caller's)."""
        if self._closed:
            return
        self._closed = True
        self._session.off(MavlinkFrame, self._on_down)
        self._sock.close()

    def __enter__(self) -> MavlinkBridge:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ downlink

    def _destinations(self) -> list[Address]:
        if self._fixed is not None:
            return [self._fixed]
        return list(self._peers)

    def _on_down(self, received: Any) -> None:
        body = received.body
        if body.direction is not Direction.DOWN or self._closed:
            return
        v = body.vehicle_id
        if self._only is not None and v not in self._only:
            return
        with self._lock:
            self._seen.add(v)
            self._c["down_messages"] += 1
            self._c["down_bytes"] += len(body.data)
            dests = self._destinations()
            if not dests:
                self._c["down_no_ground_station"] += 1
        for addr in dests:
            try:
                self._sock.sendto(body.data, addr)
            except OSError:
                with self._lock:
                    self._c["down_send_errors"] += 1
                continue
            with self._lock:
                self._c["down_sent"] += 1

    # ------------------------------------------------------------------ uplink

    def _uplink(self, data: bytes, addr: Address) -> None:
        now = self._clock()
        with self._lock:
            self._c["up_datagrams"] += 1
            if self._fixed is None:
                self._peers[addr] = now
        routed = route_datagram(data, self.vehicles())
        with self._lock:
            self._c["up_frames"] += routed.frames
            self._c["unparseable"] += routed.unparseable
            self._c["unknown_target"] += routed.unknown_target
        for v, frames in routed.per_vehicle.items():
            self._publish_up(v, frames)

    def _publish_up(self, vehicle_id: int, frames: tuple[bytes, ...]) -> bool:
        gs = self._session.ground_station_id
        ok = True
        for chunk in pack_frames(frames, MAX_MAVLINK_BYTES):
            try:
                self._session.publish(gs, MavlinkFrame(vehicle_id, Direction.UP, chunk))
            except Exception:
                ok = False
                with self._lock:
                    self._c["up_publish_errors"] += 1
                continue
            with self._lock:
                self._c["up_messages"] += 1
        return ok

    def _keepalive(self) -> None:
        frame = heartbeat_frame(self.system_id, self.component_id, self._hb_seq)
        self._hb_seq = (self._hb_seq + 1) % 256
        for v in sorted(self.vehicles()):
            if self._publish_up(v, (frame,)):
                with self._lock:
                    self._c["keepalives"] += 1

    def _expire_peers(self, now: float) -> None:
        if self._fixed is not None:
            return
        with self._lock:
            for addr in [a for a, t in self._peers.items() if now - t > self.peer_timeout_s]:
                del self._peers[addr]
