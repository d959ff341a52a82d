"""The one place where UDP/TCP ports are allocated.

Vehicles use PX4 SITL's ports for instance ``i`` (vehicle id ``i + 1``):

=====================  ==============  ===========================================
link                   vehicle listens vehicle sends to
=====================  ==============  ===========================================
offboard / API         ``14580 + i``   ``14540 + i`` (MAVSDK ``udpin://0.0.0.0:14540``)
GCS                    ``18570 + i``   ``14550`` (QGroundControl's default)
=====================  ==============  ===========================================

One deviation, for fleets of more than ten: ``14540 + i`` would be the GCS port 14550 at
``i = 10``, the bridge's 14560 at ``i = 20`` and ``14580`` (instance 0's listen port) at
``i = 40``. PX4 SITL sends the offboard link of every instance above 9 to 14549 instead, one
port for all (a single MAVSDK tells them apart by system id); an agent per vehicle needs a
port of its own, so instances ``i >= 10`` send to ``15540 + i`` (15550..15794), a block no
other port of the plan uses. For PX4 SITL instances above 9, point their offboard link there
(``mavlink start ... -o 15540+i``) or give the agents explicit URLs (``--external``).

A :class:`PortPlan` may shift every port by ``offset`` so that several fleets (tests, CI jobs)
share a host; :func:`find_free_plan` picks an offset whose ports are all free on loopback.
"""

from __future__ import annotations

import errno
import socket
from collections.abc import Iterable
from dataclasses import dataclass

__all__ = [
    "PortInUseError",
    "PortPlan",
    "VehiclePorts",
    "check_free",
    "find_free_plan",
]

LOOPBACK = "127.0.0.1"


class PortInUseError(OSError):
    """A port that tcpf must bind is already taken."""

    def __init__(self, port: int, purpose: str, proto: str = "udp") -> None:
        self.port = port
        self.purpose = purpose
        super().__init__(
            errno.EADDRINUSE,
            f"{proto.upper()} port {port} ({purpose}) is already in use on this host; "
            "stop what holds it (`ss -lunp`) or choose another --port-offset",
        )


@dataclass(frozen=True)
class VehiclePorts:
    """The UDP ports of one vehicle."""

    offboard_listen: int
    """Vehicle listens here for its offboard/API client (the agent, MAVSDK)."""
    offboard_remote: int
    """Vehicle sends offboard-link telemetry here."""
    gcs_listen: int
    """Vehicle listens here for ground stations."""
    gcs_remote: int
    """Vehicle sends GCS-link telemetry here (QGroundControl's 14550)."""


@dataclass(frozen=True)
class PortPlan:
    """Every port of a fleet on one host.

    Parameters
    ----------
    offset
        Added to every port (0 reproduces PX4 SITL exactly).
    """

    offset: int = 0
    offboard_listen_base: int = 14580
    offboard_remote_base: int = 14540
    offboard_remote_high_base: int = 15540
    """Base of the offboard remote port of instances 10 and above (see the module docstring)."""
    gcs_listen_base: int = 18570
    gcs_remote: int = 14550
    zenoh_base: int = 7447
    bridge_base: int = 14560

    def vehicle(self, instance: int) -> VehiclePorts:
        """Ports of PX4 SITL instance ``instance`` (vehicle id ``instance + 1``)."""
        if not 0 <= instance <= 254:
            raise ValueError(f"instance must be in 0..254, got {instance}")
        o = self.offset
        return VehiclePorts(
            offboard_listen=self.offboard_listen_base + o + instance,
            offboard_remote=(
                self.offboard_remote_base if instance < 10 else self.offboard_remote_high_base
            )
            + o
            + instance,
            gcs_listen=self.gcs_listen_base + o + instance,
            gcs_remote=self.gcs_remote + o,
        )

    def zenoh(self, k: int = 0) -> int:
        """TCP port of the ``k``-th embedded Zenoh listener of the fleet."""
        return self.zenoh_base + self.offset + k

    def zenoh_endpoint(self, k: int = 0, host: str = LOOPBACK) -> str:
        """Zenoh locator ``tcp/host:port`` of the ``k``-th embedded listener."""
        return f"tcp/{host}:{self.zenoh(k)}"

    def bridge(self) -> int:
        """UDP port the MAVLink bridge listens on for a ground station."""
        return self.bridge_base + self.offset

    def udp_ports(self, instances: Iterable[int]) -> list[tuple[int, str]]:
        """Every UDP port the vehicles ``instances`` bind, with its purpose."""
        out: list[tuple[int, str]] = []
        for i in instances:
            vp = self.vehicle(i)
            out.append((vp.offboard_listen, f"vehicle {i + 1} offboard link"))
            out.append((vp.gcs_listen, f"vehicle {i + 1} GCS link"))
        return out


def _free(port: int, kind: int, host: str) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def check_free(
    udp: Iterable[tuple[int, str]] = (), tcp: Iterable[tuple[int, str]] = (), host: str = LOOPBACK
) -> None:
    """Raise :class:`PortInUseError` for the first port of ``udp``/``tcp`` already bound."""
    for port, purpose in udp:
        if not _free(port, socket.SOCK_DGRAM, host):
            raise PortInUseError(port, purpose, "udp")
    for port, purpose in tcp:
        if not _free(port, socket.SOCK_STREAM, host):
            raise PortInUseError(port, purpose, "tcp")


def find_free_plan(
    n_vehicles: int, *, n_zenoh: int = 1, start: int = 1000, step: int = 300, tries: int = 60
) -> PortPlan:
    """A :class:`PortPlan` whose ports for ``n_vehicles`` vehicles are free on loopback.

    Offsets ``start, start + step, ...`` are tried in turn; used by tests and by launchers that
    must not collide with a PX4 SITL fleet on the default ports.
    """
    for k in range(tries):
        plan = PortPlan(offset=start + k * step)
        udp = plan.udp_ports(range(n_vehicles))
        udp += [(plan.vehicle(0).gcs_remote, "GCS"), (plan.bridge(), "bridge")]
        udp += [(plan.vehicle(i).offboard_remote, "API") for i in range(n_vehicles)]
        tcp = [(plan.zenoh(z), "zenoh") for z in range(n_zenoh)]
        try:
            check_free(udp, tcp)
        except PortInUseError:
            continue
        return plan
    raise PortInUseError(start, "any tcpf port block", "udp")
