"""Child processes for the transport tests: real FleetSessions in separate processes.

:func:`agent` runs in a process started with the ``spawn`` context. It opens one
:class:`FleetSession`, declares a token and serves commands for each of its vehicle ids,
records every Coord it receives, and answers requests from the test over a pipe. It exits when
asked, or when the test's end of the pipe closes. :class:`Child` starts one and always reaps it.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import Future
from multiprocessing.connection import Connection, wait
from typing import Any

from tcpf_core.transport.wire import Command, CommandCode, Coord, Reply, ReplyStatus
from tcpf_core.transport.zenoh_transport import FleetSession, Received, ZenohSettings

TAKEOFF_LIMIT_M = 50.0
"""The test agents reject TAKEOFF above this height."""


def gamma_of(seq: int) -> float:
    """γ the test agents publish with their ``seq``-th Coord (so receivers can check it)."""
    return 0.01 * seq


class _Recorder:
    """Coords received, per sender: (count, seqs strictly increasing, gammas all as expected)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.per_sender: dict[int, list[Any]] = {}

    def on_coord(self, rx: Received[Coord]) -> None:
        sender, seq = rx.header.sender_id, rx.header.seq
        with self.lock:
            entry = self.per_sender.setdefault(sender, [0, True, True, -1])
            entry[0] += 1
            entry[1] = entry[1] and seq > entry[3]
            entry[2] = entry[2] and rx.body.gamma == gamma_of(seq)
            entry[3] = seq

    def summary(self) -> dict[int, tuple[int, bool, bool]]:
        with self.lock:
            return {s: (e[0], e[1], e[2]) for s, e in self.per_sender.items()}


def _serve(vehicle_id: int, rx: Received[Command]) -> Reply | Future[Reply]:
    """The test agents' command semantics (each code exercises one path of the transport)."""
    cmd = rx.body
    if cmd.code is CommandCode.TAKEOFF:
        if cmd.alt_m > TAKEOFF_LIMIT_M:
            return Reply(ReplyStatus.REJECTED, cmd.code, f"{cmd.alt_m} m is above the limit")
        return Reply(ReplyStatus.OK, cmd.code, f"taking off to {cmd.alt_m} m")
    if cmd.code is CommandCode.LAND:
        raise RuntimeError("landing gear jammed")
    if cmd.code is CommandCode.RTL:
        return Future()  # never completed: the GCS must time out
    if cmd.code is CommandCode.HOLD:
        fut: Future[Reply] = Future()
        threading.Thread(
            target=lambda: fut.set_result(Reply(ReplyStatus.OK, cmd.code, "holding")), daemon=True
        ).start()
        return fut
    if cmd.code is CommandCode.PACE:
        return Reply(ReplyStatus.OK, cmd.code, f"pace {cmd.rate!r} at {cmd.at_mission_time_s!r}")
    if cmd.code is CommandCode.START:
        return Reply(ReplyStatus.OK, cmd.code, f"t0 {cmd.t0_utc_ns}")
    return Reply(ReplyStatus.OK, cmd.code, f"{cmd.code.name} done by {vehicle_id}")


def agent(
    fleet: str, settings: ZenohSettings, vehicle_ids: tuple[int, ...], conn: Connection
) -> None:
    """Child main: one session for ``vehicle_ids``; serve requests from ``conn`` until told.

    ``close`` closes the session and exits; ``close_report`` also waits (bounded) for every
    thread the session started to end, and returns the names of those still running.
    """
    baseline = set(threading.enumerate())
    try:
        session = FleetSession(fleet, settings)
    except Exception as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ok", "ready"))
    recorder = _Recorder()
    session.on(Coord, recorder.on_coord)
    for v in vehicle_ids:
        session.serve_commands(v, lambda rx, v=v: _serve(v, rx))
        session.declare_alive(v)
    stop = threading.Event()
    streamer: threading.Thread | None = None

    def stream(hz: float) -> None:
        seq = 0
        while not stop.wait(1.0 / hz):
            for v in vehicle_ids:
                session.publish_coord(v, gamma_of(seq), 1.0, 0.0)
            seq += 1

    ops: dict[str, Callable[..., Any]] = {
        "counters": lambda: dataclasses.asdict(session.counters()),
        "coords": recorder.summary,
        "alive": lambda: sorted(session.alive()),
        "wait_alive": lambda ids, t: session.wait_alive(ids, t),
    }
    try:
        while True:
            try:
                op, *args = conn.recv()
            except EOFError:  # the test is gone
                return
            if op == "close":
                conn.send(("ok", None))
                return
            if op == "close_report":
                stop.set()
                if streamer is not None:
                    streamer.join(5.0)
                session.close()
                deadline = time.monotonic() + 5.0
                while set(threading.enumerate()) - baseline and time.monotonic() < deadline:
                    time.sleep(0.01)
                left = sorted(t.name for t in set(threading.enumerate()) - baseline)
                conn.send(("ok", {"closed": session.closed, "threads": left}))
                return
            try:
                if op == "stream":
                    streamer = threading.Thread(target=stream, args=args, daemon=True)
                    streamer.start()
                    result = None
                else:
                    result = ops[op](*args)
                conn.send(("ok", result))
            except Exception:
                conn.send(("error", traceback.format_exc()))
    finally:
        stop.set()
        if streamer is not None:
            streamer.join(5.0)
        session.close()


class Child:
    """A spawned :func:`agent` process, driven by :meth:`call` and always reaped by :meth:`stop`.

    Parameters
    ----------
    fleet, settings, vehicle_ids
        As for :func:`agent`.
    timeout_s
        Bound on the wait for the child to open its session.
    """

    def __init__(
        self,
        fleet: str,
        settings: ZenohSettings,
        vehicle_ids: tuple[int, ...] = (),
        *,
        timeout_s: float = 20.0,
    ) -> None:
        ctx = mp.get_context("spawn")
        self.conn, child_conn = ctx.Pipe()
        self.process = ctx.Process(
            target=agent, args=(fleet, settings, vehicle_ids, child_conn), daemon=True
        )
        self.process.start()
        child_conn.close()
        try:
            status, detail = self._recv(timeout_s)
        except BaseException:
            self.stop()
            raise
        self.ready = status == "ok"
        self.error = None if self.ready else detail

    @property
    def pid(self) -> int:
        """Process id of the child."""
        assert self.process.pid is not None
        return self.process.pid

    def _recv(self, timeout_s: float) -> tuple[str, Any]:
        ready = wait([self.conn, self.process.sentinel], timeout_s)
        if self.conn in ready:
            return self.conn.recv()
        if ready:
            raise RuntimeError(f"child {self.pid} died (exit code {self.process.exitcode})")
        raise TimeoutError(f"child {self.pid} did not answer within {timeout_s} s")

    def call(self, op: str, *args: Any, timeout_s: float = 20.0) -> Any:
        """Run ``op`` in the child and return its result (raise if it failed)."""
        self.conn.send((op, *args))
        status, result = self._recv(timeout_s)
        if status != "ok":
            raise RuntimeError(f"child {self.pid} failed {op}: {result}")
        return result

    def wait_for(self, op: str, predicate: Callable[[Any], bool], timeout_s: float = 15.0) -> Any:
        """Call ``op`` until ``predicate(result)`` holds; return the result or raise."""
        deadline = time.monotonic() + timeout_s
        while True:
            result = self.call(op)
            if predicate(result):
                return result
            if time.monotonic() > deadline:
                raise TimeoutError(f"child {self.pid}: {op} never satisfied the test: {result!r}")
            time.sleep(0.02)

    def kill(self) -> None:
        """SIGKILL the child (no cleanup in it) and reap it."""
        self.process.kill()
        self.process.join(10.0)

    def stop(self) -> None:
        """Ask the child to exit; terminate, then kill it if it does not; always reap it."""
        try:
            if self.process.is_alive():
                self.conn.send(("close",))
                if self.conn.poll(5.0):
                    self.conn.recv()
        except (OSError, EOFError):
            pass
        finally:
            self.process.join(5.0)
            if self.process.is_alive():
                self.process.terminate()
                self.process.join(5.0)
            if self.process.is_alive():
                self.process.kill()
                self.process.join(5.0)
            self.conn.close()
