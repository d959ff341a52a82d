"""Child processes that are always reaped: start, watch, stop, and never leave orphans.

Every process a launcher (or a test) starts goes through :class:`Supervisor`:

* it runs in its own session (a terminal's Ctrl-C reaches only the launcher, which then stops
  its children in order) and, on Linux, with ``PR_SET_PDEATHSIG = SIGTERM``, so that even a
  launcher killed with SIGKILL takes its children down;
* its stdout/stderr go to a log file, line by line, through a reader thread that also matches a
  readiness pattern, so a caller can wait for "ready" with a bound instead of sleeping;
* :meth:`Supervisor.poll` reports processes that exited, by name;
* :meth:`Supervisor.stop_all` sends SIGTERM, waits, then SIGKILLs the process group, and reaps.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Container, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

__all__ = ["ChildExit", "ManagedProcess", "Supervisor"]

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass(frozen=True)
class ChildExit:
    """A supervised process that ended."""

    name: str
    pid: int
    returncode: int

    def describe(self) -> str:
        """``vehicle 3 simulator (pid 1234) exited with status 1`` / ``killed by SIGKILL``."""
        rc = self.returncode
        how = f"killed by {signal.Signals(-rc).name}" if rc < 0 else f"exited with status {rc}"
        return f"{self.name} (pid {self.pid}) {how}"


@dataclass
class ManagedProcess:
    """One supervised child."""

    name: str
    argv: tuple[str, ...]
    popen: subprocess.Popen[bytes]
    log_path: Path
    ready_pattern: re.Pattern[str] | None
    ready_lines: list[str] = field(default_factory=list)
    _ready: threading.Event = field(default_factory=threading.Event)
    _reader: threading.Thread | None = None
    reported: bool = False

    @property
    def pid(self) -> int:
        return self.popen.pid

    def wait_ready(self, count: int, timeout_s: float) -> bool:
        """Wait until ``count`` lines matched the ready pattern (False if the process died: its
        last lines are in the log by then, for :meth:`tail`)."""
        deadline = time.monotonic() + timeout_s
        while len(self.ready_lines) < count:
            if self.popen.poll() is not None:
                if self._reader is not None:
                    self._reader.join(1.0)
                return False
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self._ready.wait(min(remaining, 0.1))
            self._ready.clear()
        return True

    def tail(self, lines: int = 20) -> str:
        """The last lines of the process's log."""
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])


def _pump(proc: ManagedProcess, stream: IO[bytes], log: IO[str]) -> None:
    for raw in iter(stream.readline, b""):
        line = raw.decode("utf-8", errors="replace")
        log.write(line)
        log.flush()
        if proc.ready_pattern is not None and proc.ready_pattern.search(line):
            proc.ready_lines.append(line.rstrip("\n"))
            proc._ready.set()
    log.close()
    proc._ready.set()


class Supervisor:
    """Starts named child processes and guarantees they are stopped and reaped.

    Parameters
    ----------
    log_dir
        Each child's output goes to ``log_dir/<name>.log``.
    env
        Extra environment variables for every child.
    """

    def __init__(self, log_dir: Path, env: dict[str, str] | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._env = {**os.environ, **(env or {})}
        self.processes: dict[str, ManagedProcess] = {}
        self._lock = threading.Lock()

    def start(self, name: str, argv: Sequence[str], *, ready: str | None = None) -> ManagedProcess:
        """Start ``argv`` as ``name``; ``ready`` is a regex a ready line of its output matches."""
        if name in self.processes and self.processes[name].popen.poll() is None:
            raise ValueError(f"{name} is already running (pid {self.processes[name].pid})")
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", name)
        log_path = self.log_dir / f"{safe}.log"
        log = log_path.open("a", encoding="utf-8")
        log.write(f"# {' '.join(argv)}\n")
        log.flush()
        popen = subprocess.Popen(
            list(argv),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=self._env,
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )
        proc = ManagedProcess(
            name, tuple(argv), popen, log_path, re.compile(ready) if ready else None
        )
        assert popen.stdout is not None
        proc._reader = threading.Thread(
            target=_pump, args=(proc, popen.stdout, log), name=f"log:{name}", daemon=True
        )
        proc._reader.start()
        with self._lock:
            self.processes[name] = proc
        return proc

    def poll(self) -> list[ChildExit]:
        """Processes that exited since the last call (each reported once)."""
        out = []
        with self._lock:
            for p in self.processes.values():
                rc = p.popen.poll()
                if rc is not None and not p.reported:
                    p.reported = True
                    out.append(ChildExit(p.name, p.pid, rc))
        return out

    def restart(self, name: str, *, ready: str | None = None) -> ManagedProcess:
        """Start a fresh process with the argv of ``name`` (which must have exited)."""
        old = self.processes[name]
        if old.popen.poll() is None:
            raise ValueError(f"{name} is still running")
        pattern = (
            ready
            if ready is not None
            else (old.ready_pattern.pattern if old.ready_pattern else None)
        )
        return self.start(name, old.argv, ready=pattern)

    def stop(self, name: str, timeout_s: float = 5.0, sig: int = signal.SIGTERM) -> int | None:
        """Stop one process (its whole process group) and reap it; returns its exit status."""
        p = self.processes[name]
        _signal_group(p.popen, sig)
        try:
            return p.popen.wait(timeout_s)
        except subprocess.TimeoutExpired:
            _signal_group(p.popen, signal.SIGKILL)
            return p.popen.wait(timeout_s)
        finally:
            if p._reader is not None:
                p._reader.join(1.0)

    def stop_all(
        self,
        timeout_s: float = 5.0,
        order: Callable[[str], int] | None = None,
        *,
        keep: Container[str] = (),
    ) -> None:
        """Stop every process but those named in ``keep`` (``order`` sorts names: lower first),
        reaping all of them."""
        chosen = [n for n in self.processes if n not in keep]
        names = sorted(chosen, key=order) if order else chosen
        for name in names:
            _signal_group(self.processes[name].popen, signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for name in names:
            p = self.processes[name].popen
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(p, signal.SIGKILL)
                p.wait(timeout_s)
        for name in names:
            r = self.processes[name]._reader
            if r is not None:
                r.join(1.0)

    def running(self) -> list[str]:
        """Names of processes still running."""
        return [n for n, p in self.processes.items() if p.popen.poll() is None]


def _signal_group(popen: subprocess.Popen[bytes], sig: int) -> None:
    if popen.poll() is not None:
        return
    try:
        os.killpg(popen.pid, sig)
    except ProcessLookupError:
        pass
    except PermissionError:  # pragma: no cover - not our group
        popen.send_signal(sig)
