"""Fixtures for the agent's tests: real ``tcpf-sim-vehicle`` processes on loopback.

Every process is started with ``sys.executable -m sim_vehicles.cli``, waited for on its ready
line with a bound, and always stopped (SIGCONT, SIGTERM, then SIGKILL) and reaped by the
fixture that made it. Ports come from :func:`tcpf_gcs.ports.find_free_plan` at a random
offset, so that suites running at the same time on the host rarely collide.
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
from typing import IO

import pytest

from tcpf_gcs.ports import PortPlan, find_free_plan

_PREFIX = "tcpf-sim-vehicle"


class SimVehicleProcess:
    """One running ``tcpf-sim-vehicle``; stdout is read by a thread, stderr kept."""

    def __init__(self, args: list[str], timeout_s: float = 30.0) -> None:
        self.args = args
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sim_vehicles.cli", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.stdout: list[str] = []
        self.stderr: list[str] = []
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._eof = False
        assert self.proc.stdout is not None and self.proc.stderr is not None
        threading.Thread(target=self._pump, args=(self.proc.stdout,), daemon=True).start()
        threading.Thread(target=self._drain, args=(self.proc.stderr,), daemon=True).start()
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            line = None
            if remaining > 0:
                try:
                    line = self._lines.get(timeout=remaining)
                except queue.Empty:
                    line = None
            if line is None:
                self.kill()
                raise RuntimeError(
                    f"tcpf-sim-vehicle {args} not ready within {timeout_s} s; stderr:\n"
                    + "".join(self.stderr[-30:])
                )
            self.stdout.append(line)
            if line.startswith(f"{_PREFIX} ready "):
                return

    def _pump(self, stream: IO[str]) -> None:
        for line in stream:
            self._lines.put(line)
        self._lines.put(None)

    def _drain(self, stream: IO[str]) -> None:
        for line in stream:
            self.stderr.append(line)

    def suspend(self) -> None:
        """SIGSTOP: the vehicle falls silent (a link loss, seen from the agent)."""
        self.proc.send_signal(signal.SIGSTOP)

    def resume(self) -> None:
        """SIGCONT."""
        self.proc.send_signal(signal.SIGCONT)

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM (after SIGCONT), wait, collect the remaining stdout; the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.send_signal(signal.SIGTERM)
        try:
            rc = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise
        while not self._eof:
            try:
                line = self._lines.get(timeout=5.0)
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

    def stats(self) -> dict[str, int]:
        """The vehicle endpoint's counters printed at shutdown (after :meth:`stop`)."""
        for line in self.stdout:
            if line.startswith(f"{_PREFIX} stats "):
                return json.loads(line.split(" ", 2)[2])["counters"]
        raise AssertionError(f"no endpoint statistics in {self.stdout}")


def random_plan() -> PortPlan:
    """A free block of tcpf ports (two vehicles' worth) at a random offset."""
    return find_free_plan(2, start=1000 + 300 * random.randrange(150))


@pytest.fixture
def port_plan() -> PortPlan:
    """A free block of tcpf ports at a random offset."""
    return random_plan()


@pytest.fixture(scope="class")
def shared_port_plan() -> PortPlan:
    """Like :func:`port_plan`, for the processes a test class shares."""
    return random_plan()


@contextlib.contextmanager
def _sim_factory() -> Iterator[Callable[..., SimVehicleProcess]]:
    procs: list[SimVehicleProcess] = []

    def start(*args: str) -> SimVehicleProcess:
        p = SimVehicleProcess(list(args))
        procs.append(p)
        return p

    try:
        yield start
    finally:
        for p in procs:
            try:
                p.stop()
            except Exception:  # reap whatever happens
                p.kill()


@pytest.fixture
def start_sim() -> Iterator[Callable[..., SimVehicleProcess]]:
    """Factory ``start_sim(*cli_args)``; its processes are stopped and reaped after the test."""
    with _sim_factory() as start:
        yield start


@pytest.fixture(scope="class")
def start_shared_sim() -> Iterator[Callable[..., SimVehicleProcess]]:
    """Like :func:`start_sim`, for processes shared by a test class (stopped after it)."""
    with _sim_factory() as start:
        yield start
