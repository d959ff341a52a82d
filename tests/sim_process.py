"""A real ``tcpf-sim-vehicle`` process for tests: started, waited for, stopped and reaped.

Every process is started with ``sys.executable -m sim_vehicles.cli``, waited for on its ready
lines with a bound, and stopped (SIGCONT, SIGTERM, then SIGKILL) and reaped by
:func:`sim_factory`'s owner. Ports come from :func:`random_plan` (a free block of
:func:`tcpf_core.ports.find_free_plan` at a random offset, so that suites running at the same
time on the host rarely collide). Used by ``tests/sim_vehicles`` and ``tests/agent``.
"""

from __future__ import annotations

import contextlib
import json
import queue
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from tcpf_core.ports import PortPlan, VehiclePorts, find_free_plan

__all__ = ["PREFIX", "Ready", "SimProcess", "random_plan", "sim_factory"]

PREFIX = "tcpf-sim-vehicle"


@dataclass(frozen=True)
class Ready:
    """One parsed ready line."""

    sysid: int
    instance: int
    ports: VehiclePorts
    signing: bool


def _parse_ready(line: str) -> Ready:
    kv = dict(tok.split("=", 1) for tok in line.split()[2:])
    return Ready(
        sysid=int(kv["sysid"]),
        instance=int(kv["instance"]),
        ports=VehiclePorts(
            int(kv["offboard_listen"]),
            int(kv["offboard_remote"]),
            int(kv["gcs_listen"]),
            int(kv["gcs_remote"]),
        ),
        signing=kv["signing"] == "on",
    )


class SimProcess:
    """A running ``tcpf-sim-vehicle``; its stdout is read by a thread into a queue."""

    def __init__(self, args: list[str], n_ready: int = 1, timeout_s: float = 30.0) -> None:
        """Start ``tcpf-sim-vehicle *args`` and wait (bounded) for ``n_ready`` ready lines."""
        self.args = args
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sim_vehicles.cli", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self._out: queue.Queue[str | None] = queue.Queue()
        self.stderr: list[str] = []
        self.stdout: list[str] = []
        self._eof = False
        threading.Thread(target=self._pump, args=(self.proc.stdout, self._out), daemon=True).start()
        threading.Thread(target=self._drain_err, daemon=True).start()
        self.ready: list[Ready] = []
        deadline = time.monotonic() + timeout_s
        while len(self.ready) < n_ready:
            remaining = deadline - time.monotonic()
            line = None
            if remaining > 0:
                try:
                    line = self._out.get(timeout=remaining)
                except queue.Empty:
                    line = None
            if line is None:
                self.kill()
                raise RuntimeError(
                    f"tcpf-sim-vehicle {args} not ready after {timeout_s} s; stderr:\n"
                    + "".join(self.stderr[-30:])
                )
            self.stdout.append(line)
            if line.startswith(f"{PREFIX} ready "):
                self.ready.append(_parse_ready(line))

    @staticmethod
    def _pump(stream: Any, q: queue.Queue[str | None]) -> None:
        for line in stream:
            q.put(line)
        q.put(None)

    def _drain_err(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr.append(line)

    @property
    def ports(self) -> VehiclePorts:
        """Ports of the first vehicle."""
        return self.ready[0].ports

    def suspend(self) -> None:
        """SIGSTOP: the vehicle falls silent (a link loss, seen from its clients)."""
        self.proc.send_signal(signal.SIGSTOP)

    def resume(self) -> None:
        """SIGCONT."""
        self.proc.send_signal(signal.SIGCONT)

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 20.0) -> int:
        """Signal the process (resumed first if suspended), wait for it, collect its remaining
        stdout; the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise
        while not self._eof:
            try:
                line = self._out.get(timeout=5.0)
            except queue.Empty:
                break
            if line is None:
                self._eof = True
                break
            self.stdout.append(line)
        return rc

    def kill(self) -> None:
        """SIGKILL if still running, and reap."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)

    def stats(self) -> dict[int, dict[str, int]]:
        """sysid → endpoint counters, from the lines printed at shutdown."""
        out = {}
        for line in self.stdout:
            if line.startswith(f"{PREFIX} stats "):
                d = json.loads(line.split(" ", 2)[2])
                out[d["sysid"]] = d["counters"]
        return out

    def loop_stats(self) -> dict[str, float]:
        """The loop statistics printed at shutdown."""
        for line in self.stdout:
            if line.startswith(f"{PREFIX} loop "):
                return json.loads(line.split(" ", 2)[2])
        raise AssertionError(f"no loop statistics in {self.stdout}")


def random_plan(n: int) -> PortPlan:
    """A free port block at a random offset (concurrent runs on this host rarely collide)."""
    return find_free_plan(n, start=1000 + 300 * random.randrange(150))


@contextlib.contextmanager
def sim_factory() -> Iterator[Callable[..., SimProcess]]:
    """``start(*cli_args, n_ready=1)`` starts a :class:`SimProcess`; all are stopped on exit."""
    procs: list[SimProcess] = []

    def start(*args: str, n_ready: int = 1) -> SimProcess:
        p = SimProcess(list(args), n_ready=n_ready)
        procs.append(p)
        return p

    try:
        yield start
    finally:
        for p in procs:
            try:
                p.stop(timeout_s=10)
            except Exception:  # reap whatever happens
                p.kill()
