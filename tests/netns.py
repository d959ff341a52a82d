"""Virtual hosts on one machine: Linux network namespaces on a bridge, for tests (root only).

:meth:`VirtualNetwork.create` builds, and always removes again::

    root namespace (the GCS host)                       namespace <prefix>-v1 (a vehicle host)
    bridge <prefix>br  10.77.X.1/24 ──── <prefix>v1 ══ veth ══ eth0  10.77.X.10/24, lo up
                                    ├─── <prefix>v2 ══ veth ══ eth0  10.77.X.11/24 (<prefix>-v2)
                                    └─── ...

* names start with a prefix unique to the run (``tcpf`` + 4 random hex digits), so that runs on
  one machine never clash; the /24 is chosen among 10.77.0.0/16 so that it overlaps no address
  or route of the root namespace; nothing else of the machine (other interfaces, routes,
  firewall) is touched;
* :meth:`VirtualNetwork.exec_argv` runs a command inside a host's namespace
  (``ip netns exec``); every host has its own loopback and its own ports;
* :meth:`VirtualNetwork.cut` / :meth:`VirtualNetwork.restore` take a host's link down and up
  on the bridge side (the host's cable pulled out of the switch: its ``eth0`` loses carrier);
* the context manager removes every namespace, veth pair and the bridge on exit, also when the
  body raised; :meth:`VirtualNetwork.leftovers` checks with ``ip netns list`` and ``ip link``.

Where namespaces cannot be made (not root, no ``ip``, a container without ``CAP_SYS_ADMIN``,
no veth or bridge support), :meth:`VirtualNetwork.create` raises :class:`NamespacesUnavailable`
with the reason, before anything is left behind; tests turn it into a skip.

What a process in a namespace listens on and is connected to: :mod:`proc_sockets`.
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
import random
import re
import secrets
import shutil
import signal
import subprocess
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

__all__ = [
    "NamespacesUnavailable",
    "VirtualHost",
    "VirtualNetwork",
]

_SUPERNET = ipaddress.ip_network("10.77.0.0/16")
_IFNAMSIZ = 15
"""Longest Linux interface name."""


class NamespacesUnavailable(RuntimeError):
    """Network namespaces cannot be created here (the message says why)."""


@dataclass(frozen=True)
class VirtualHost:
    """One host: a network namespace with one interface on the bridge."""

    label: str
    """The caller's name for it (``v1``)."""
    netns: str
    """Name of its network namespace."""
    veth: str
    """The bridge-side end of its veth pair (in the root namespace)."""
    address: str
    """Its IPv4 address (on ``eth0`` inside the namespace)."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20, check=False)
    if check and proc.returncode != 0:
        raise subprocess.CalledProcessError(proc.returncode, proc.args, proc.stdout, proc.stderr)
    return proc


def _used_networks() -> list[ipaddress.IPv4Network]:
    """Every IPv4 network of the root namespace's addresses and routes."""
    out = []
    text = (
        _ip("-4", "-o", "addr", "show").stdout + _ip("-4", "route", "show", "table", "all").stdout
    )
    for m in re.finditer(r"\b(\d+\.\d+\.\d+\.\d+(?:/\d+)?)\b", text):
        with contextlib.suppress(ValueError):
            out.append(ipaddress.ip_network(m.group(1), strict=False))
    return out


def _free_subnet(rng: random.Random) -> ipaddress.IPv4Network:
    used = _used_networks()
    candidates = list(_SUPERNET.subnets(new_prefix=24))
    rng.shuffle(candidates)
    for net in candidates:
        if not any(net.overlaps(u) for u in used if u.prefixlen > 0):
            return net
    raise NamespacesUnavailable(f"every /24 of {_SUPERNET} is in use on this machine")


class VirtualNetwork:
    """Network namespaces on a bridge; build with :meth:`create` (see the module docstring).

    Parameters
    ----------
    prefix
        Start of every name this network creates (unique per run).
    subnet
        The bridge's IPv4 /24: the bridge (the GCS host) has ``.1``, host ``k`` ``.10 + k``.
    """

    def __init__(self, prefix: str, subnet: ipaddress.IPv4Network) -> None:
        self.prefix = prefix
        self.subnet = subnet
        self.bridge = f"{prefix}br"
        self.gateway = str(subnet.network_address + 1)
        """The bridge's address: the root namespace's (the GCS host's) address on it."""
        self.hosts: dict[str, VirtualHost] = {}
        self._created_bridge = False
        self._netns: list[str] = []

    # ------------------------------------------------------------------ building

    @classmethod
    @contextlib.contextmanager
    def create(
        cls, labels: Sequence[str], *, prefix: str | None = None
    ) -> Iterator[VirtualNetwork]:
        """A network with one host per label, removed on exit (whatever happened).

        Raises
        ------
        NamespacesUnavailable
            Before anything is left behind: not root, no ``ip`` command, or the kernel or the
            container refuses namespaces, veth pairs or bridges (the reason is in the message).
        """
        if os.geteuid() != 0:
            raise NamespacesUnavailable("creating network namespaces needs root (CAP_NET_ADMIN)")
        if shutil.which("ip") is None:
            raise NamespacesUnavailable("the `ip` command (iproute2) is not installed")
        prefix = prefix if prefix is not None else "tcpf" + secrets.token_hex(2)
        longest = max((len(label) for label in labels), default=0)
        if len(prefix) + max(2, longest) > _IFNAMSIZ:
            raise ValueError(f"names {prefix}<label> must fit in {_IFNAMSIZ} characters")
        net = cls(prefix, _free_subnet(random.Random(secrets.randbits(32))))
        try:
            net._build(labels)
            yield net
        finally:
            net.destroy()

    def _build(self, labels: Sequence[str]) -> None:
        for k, label in enumerate(labels):
            host = VirtualHost(
                label,
                f"{self.prefix}-{label}",
                f"{self.prefix}{label}",
                str(self.subnet.network_address + 10 + k),
            )
            self._add_netns(host.netns)
            if not self._created_bridge:
                self._try("bridge", "link", "add", self.bridge, "type", "bridge")
                self._created_bridge = True
                _ip("addr", "add", f"{self.gateway}/{self.subnet.prefixlen}", "dev", self.bridge)
                _ip("link", "set", self.bridge, "up")
            self._try(
                "veth pair",
                *("link", "add", host.veth, "type", "veth"),
                *("peer", "name", "eth0", "netns", host.netns),
            )
            self.hosts[label] = host
            _ip("link", "set", host.veth, "master", self.bridge)
            _ip("link", "set", host.veth, "up")
            _ip(
                "-n",
                host.netns,
                "addr",
                "add",
                f"{host.address}/{self.subnet.prefixlen}",
                "dev",
                "eth0",
            )
            _ip("-n", host.netns, "link", "set", "eth0", "up")

    def _add_netns(self, name: str) -> None:
        self._try("network namespace", "netns", "add", name)
        self._netns.append(name)
        _ip("-n", name, "link", "set", "lo", "up")
        probe = _ip("netns", "exec", name, "true", check=False)
        if probe.returncode != 0:
            raise NamespacesUnavailable(
                f"`ip netns exec {name} true` failed: {probe.stderr.strip() or probe.returncode}"
            )

    @staticmethod
    def _try(what: str, *args: str) -> None:
        proc = _ip(*args, check=False)
        if proc.returncode != 0:
            raise NamespacesUnavailable(
                f"cannot create a {what} (`ip {' '.join(args)}`): {proc.stderr.strip()}"
            )

    # ------------------------------------------------------------------ using

    def exec_argv(self, label: str, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside host ``label``'s namespace (``ip netns exec`` execs it: the
        process id is the command's own)."""
        return ["ip", "netns", "exec", self.hosts[label].netns, *argv]

    def run(self, label: str, argv: Sequence[str], timeout_s: float = 20.0) -> str:
        """Run ``argv`` in host ``label`` to completion; its stdout (CalledProcessError if it
        fails)."""
        return subprocess.run(
            self.exec_argv(label, argv),
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=True,
        ).stdout

    def cut(self, label: str) -> None:
        """Take host ``label``'s link down (bridge side)."""
        _ip("link", "set", self.hosts[label].veth, "down")

    def restore(self, label: str) -> None:
        """Bring host ``label``'s link up again."""
        _ip("link", "set", self.hosts[label].veth, "up")

    # ------------------------------------------------------------------ removing

    def destroy(self) -> None:
        """Remove every namespace, veth pair and the bridge (idempotent; errors ignored).

        Processes still inside a namespace (there should be none: callers stop theirs first)
        are killed by their pid (``ip netns pids``), since a namespace lives as long as a
        process does.
        """
        for name in self._netns:
            pids = _ip("netns", "pids", name, check=False).stdout.split()
            for pid in pids:
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid), signal.SIGKILL)
        for host in self.hosts.values():
            _ip("link", "del", host.veth, check=False)  # deletes its peer too
        for name in self._netns:
            _ip("netns", "del", name, check=False)
        if self._created_bridge:
            _ip("link", "del", self.bridge, check=False)

    def leftovers(self) -> list[str]:
        """Namespaces and interfaces of this network that still exist (``[]`` after
        :meth:`destroy`)."""
        left = [
            f"netns {line.split()[0]}"
            for line in _ip("netns", "list").stdout.splitlines()
            if line.split() and line.split()[0].startswith(self.prefix)
        ]
        for line in _ip("-o", "link", "show").stdout.splitlines():
            name = line.split(":")[1].strip().split("@")[0] if ":" in line else ""
            if name.startswith(self.prefix):
                left.append(f"link {name}")
        return left


# ---------------------------------------------------------------------- sockets of a process
