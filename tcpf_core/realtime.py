"""Real-time scheduling of threads (Linux ``SCHED_FIFO``), for companion computers.

A coordination agent wakes at 100 Hz, works ~0.3 ms and sleeps; γ samples wake its Zenoh
threads. Under the default time-sharing policy, any other busy process on the computer (a
camera pipeline, a logger, another engineer's job on a shared host) delays those wake-ups by
milliseconds: the agent's γ latency and loop jitter become the machine's load. Under
``SCHED_FIFO`` a thread that wakes preempts every time-shared thread at once; this is how PX4
runs its work queues on Linux and what a flight-test team gives the agent on its companion
computer (docs/deployment.md § Real-time scheduling; docs/benchmarks.md measures the effect).

Only threads that sleep most of the time should run at a real-time priority: a ``SCHED_FIFO``
thread that never blocks starves everything below it on its core (the kernel keeps 5 % of each
second for the rest, ``/proc/sys/kernel/sched_rt_runtime_us``). So the processes set the
policy of chosen threads, never of the whole process: ``tcpf-agent --rt-priority`` its main
thread before its Zenoh session starts (Zenoh's runtime threads, created then, inherit it;
numpy's BLAS threads, created at import, keep the default), ``tcpf-sim-vehicle --rt-priority``
and ``tcpf-fleet router --rt-priority`` their main thread (``tcpf-fleet up --rt-priority``
passes it to its router, agents and simulators, and stays time-shared itself).

Setting a real-time policy needs root, ``CAP_SYS_NICE`` or an ``RLIMIT_RTPRIO`` at least as
high as the priority; without it :func:`set_thread_fifo` raises :class:`RealtimeError` saying
so (nothing falls back silently: the user asked for a real-time process).
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "RealtimeError",
    "ThreadPolicy",
    "add_rt_priority_argument",
    "apply_rt_priority",
    "check_priority",
    "restore",
    "set_thread_fifo",
    "thread_policies",
]

_POLICY_NAMES = {
    getattr(os, "SCHED_OTHER", 0): "SCHED_OTHER",
    getattr(os, "SCHED_FIFO", 1): "SCHED_FIFO",
    getattr(os, "SCHED_RR", 2): "SCHED_RR",
    getattr(os, "SCHED_BATCH", 3): "SCHED_BATCH",
    getattr(os, "SCHED_IDLE", 5): "SCHED_IDLE",
}


class RealtimeError(RuntimeError):
    """A real-time policy was asked for and the operating system refused it."""


@dataclass(frozen=True)
class ThreadPolicy:
    """The scheduling policy of one thread."""

    tid: int
    """Kernel thread id (the process id for its main thread)."""
    name: str
    """The thread's name (``/proc/<pid>/task/<tid>/comm``; Zenoh's are ``net-0``, ``rx-1``…)."""
    policy: int
    """``os.SCHED_OTHER``, ``os.SCHED_FIFO``, …"""
    priority: int
    """Static priority: 1–99 under ``SCHED_FIFO``/``SCHED_RR``, 0 otherwise."""

    @property
    def policy_name(self) -> str:
        """``"SCHED_FIFO"`` etc."""
        return _POLICY_NAMES.get(self.policy, str(self.policy))

    @property
    def is_fifo(self) -> bool:
        """Whether the thread runs under ``SCHED_FIFO``."""
        return self.policy == _fifo()

    def __str__(self) -> str:
        return f"{self.name}[{self.tid}] {self.policy_name} {self.priority}"


def _fifo() -> int:
    fifo = getattr(os, "SCHED_FIFO", None)
    if fifo is None or not hasattr(os, "sched_setscheduler"):
        raise RealtimeError("real-time scheduling (SCHED_FIFO) needs Linux")
    return fifo


def check_priority(priority: int) -> int:
    """``priority`` if it is a valid ``SCHED_FIFO`` priority (1–99 on Linux), else ValueError."""
    if isinstance(priority, bool) or not isinstance(priority, int):
        raise ValueError(f"a real-time priority is an integer, got {priority!r}")
    fifo = _fifo()
    lo, hi = os.sched_get_priority_min(fifo), os.sched_get_priority_max(fifo)
    if not lo <= priority <= hi:
        raise ValueError(f"SCHED_FIFO priority must be in {lo}..{hi}, got {priority}")
    return priority


def _policy(tid: int, name: str = "") -> ThreadPolicy:
    return ThreadPolicy(
        tid=tid,
        name=name,
        policy=os.sched_getscheduler(tid),
        priority=os.sched_getparam(tid).sched_priority,
    )


def thread_policies(pid: int | None = None) -> list[ThreadPolicy]:
    """The policy of every thread of process ``pid`` (default this one), by thread id.

    Threads that end while they are read are left out.
    """
    base = Path(f"/proc/{os.getpid() if pid is None else pid}/task")
    out = []
    for entry in sorted(base.iterdir(), key=lambda p: int(p.name)):
        try:
            name = (entry / "comm").read_text(encoding="utf-8").strip()
            out.append(_policy(int(entry.name), name))
        except (FileNotFoundError, ProcessLookupError):
            continue
    return out


def set_thread_fifo(priority: int, tid: int = 0) -> ThreadPolicy:
    """Run thread ``tid`` (0: the calling thread) under ``SCHED_FIFO`` at ``priority``.

    Threads it creates afterwards inherit the policy (Linux's default for new threads).

    Returns
    -------
    ThreadPolicy
        The thread's policy before the change (for :func:`restore`).

    Raises
    ------
    ValueError
        ``priority`` is not a ``SCHED_FIFO`` priority.
    RealtimeError
        The operating system refused (no privilege to use real-time priorities).
    ProcessLookupError
        There is no thread ``tid``.
    """
    fifo = _fifo()
    check_priority(priority)
    tid = tid or threading.get_native_id()  # recorded by id: restore() may run elsewhere
    before = _policy(tid)
    try:
        os.sched_setscheduler(tid, fifo, os.sched_param(priority))
    except PermissionError as exc:
        raise RealtimeError(
            f"SCHED_FIFO priority {priority} refused ({exc.strerror}): real-time scheduling "
            f"needs root, CAP_SYS_NICE or an RLIMIT_RTPRIO of at least {priority} (`ulimit -r`; "
            f"systemd LimitRTPRIO=; rtprio in /etc/security/limits.conf; in a container, "
            f"--cap-add SYS_NICE); or run without --rt-priority"
        ) from None
    except ProcessLookupError:
        raise
    except OSError as exc:
        raise RealtimeError(f"SCHED_FIFO priority {priority} refused: {exc}") from None
    return before


def restore(policies: Iterable[ThreadPolicy]) -> None:
    """Put threads back under the policies :func:`set_thread_fifo` returned (ended: skipped)."""
    for p in policies:
        try:
            os.sched_setscheduler(p.tid, p.policy, os.sched_param(p.priority))
        except (ProcessLookupError, PermissionError):
            continue


def _priority_arg(text: str) -> int:
    try:
        return check_priority(int(text))
    except (ValueError, RealtimeError) as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_rt_priority_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """``--rt-priority N``: run ``what`` under ``SCHED_FIFO`` at priority N (1–99)."""
    parser.add_argument(
        "--rt-priority",
        type=_priority_arg,
        metavar="N",
        help=f"run {what} under SCHED_FIFO at priority N (1-99; needs root, CAP_SYS_NICE or "
        "RLIMIT_RTPRIO >= N); default: the normal time-sharing policy",
    )


def apply_rt_priority(priority: int | None, prog: str) -> int | None:
    """A command's ``--rt-priority``: the calling thread under ``SCHED_FIFO`` at ``priority``
    (nothing when None). On a refusal: the reason on stderr and exit status 1; else None."""
    if priority is None:
        return None
    try:
        set_thread_fifo(priority)
    except RealtimeError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    return None
