"""The inet sockets of a process, read from ``/proc`` (what it listens on, what it is
connected to), in the process's own network namespace. Used to check that nothing listens
beyond loopback and that traffic takes the intended path.
"""

from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass

__all__ = ["TCP_ESTABLISHED", "TCP_LISTEN", "InetSocket", "inet_sockets", "tcp_listening"]

TCP_LISTEN = "0A"
TCP_ESTABLISHED = "01"


@dataclass(frozen=True)
class InetSocket:
    """One inet socket of a process (from ``/proc``)."""

    table: str
    """``tcp``, ``tcp6``, ``udp`` or ``udp6``."""
    local: tuple[str, int]
    remote: tuple[str, int]
    """``("0.0.0.0", 0)`` when not connected."""
    state: str
    """Kernel socket state, hex: ``0A`` TCP LISTEN, ``01`` ESTABLISHED, ``07`` unconnected UDP."""


def _address(hex_addr: str) -> str:
    raw = bytes.fromhex(hex_addr)
    # /proc prints each 32-bit word in host (little-endian) order.
    fixed = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
    return str(ipaddress.ip_address(fixed))


def inet_sockets(pid: int) -> list[InetSocket]:
    """Every TCP/UDP socket (IPv4 and IPv6) process ``pid`` holds: its ``/proc/<pid>/fd``
    socket inodes looked up in ``/proc/<pid>/net/{tcp,tcp6,udp,udp6}`` (the tables of the
    process's network namespace)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    found = []
    for table in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/{pid}/net/{table}") as fh:
            next(fh)
            for line in fh:
                cols = line.split()
                if cols[9] not in inodes:
                    continue
                (la, lp), (ra, rp) = (c.split(":") for c in cols[1:3])
                local, remote = (_address(la), int(lp, 16)), (_address(ra), int(rp, 16))
                found.append(InetSocket(table, local, remote, cols[3]))
    return found


def tcp_listening(pid: int) -> set[tuple[str, int]]:
    """(address, port) of every listening TCP socket (IPv4 and IPv6) of process ``pid``."""
    return {
        s.local for s in inet_sockets(pid) if s.table.startswith("tcp") and s.state == TCP_LISTEN
    }
