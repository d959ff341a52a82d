"""``tcpf-fleet router``: a standalone Zenoh router process that fleets on several hosts meet at.

Real processes on loopback: the router is a ``tcpf-fleet router`` child; two FleetSessions of
this process are its clients and exchange γ through it.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from fleet_helpers import wait_until
from proc_sockets import tcp_listening

from tcpf_core.ports import find_free_plan
from tcpf_core.transport.wire import Coord
from tcpf_core.transport.zenoh_transport import (
    FleetSession,
    Received,
    TransportError,
    ZenohSettings,
)

FLEET = "rtest"


def _router(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "tcpf_gcs.fleet.cli", "router", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.fixture
def port() -> int:
    return find_free_plan(0, n_zenoh=1, start=5000).zenoh(0)


@pytest.fixture
def router(port: int) -> Iterator[subprocess.Popen[str]]:
    proc = _router("--listen", f"tcp/127.0.0.1:{port}")
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # bounded: the process prints it or exits
        assert line == f"tcpf-fleet: Zenoh router listening on tcp/127.0.0.1:{port}\n", line + (
            proc.stderr.read() if proc.poll() is not None and proc.stderr else ""
        )
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)


def test_sessions_on_the_router_exchange_gamma(router, port: int) -> None:
    client = ZenohSettings.loopback_client(port)
    got: list[float] = []

    def on_coord(rx: Received[Coord]) -> None:
        if rx.header.sender_id == 2:
            got.append(rx.body.gamma)

    with FleetSession(FLEET, client) as gcs, FleetSession(FLEET, client) as agent:
        gcs.on(Coord, on_coord)
        agent.declare_alive(2)
        assert gcs.wait_alive([2], 10.0)
        k = 0

        def sent_and_seen() -> bool:
            nonlocal k
            k += 1
            agent.publish(2, Coord(float(k), 1.0))
            return len(got) >= 5

        wait_until(sent_and_seen, 10.0, "γ of vehicle 2 through the router")
        assert got == sorted(got)
    # It listens where it was told, nowhere else.
    assert tcp_listening(router.pid) == {("127.0.0.1", port)}
    router.send_signal(signal.SIGTERM)
    out, _ = router.communicate(timeout=10)
    assert router.returncode == 0 and "router stopped" in out


def test_credentials_keep_strangers_out(port: int, tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    users.write_text("agent:s3cret\n", encoding="utf-8")
    proc = _router("--listen", f"tcp/127.0.0.1:{port}", "--zenoh-credentials-file", str(users))
    try:
        assert proc.stdout is not None
        assert "user/password required" in proc.stdout.readline()
        ok = ZenohSettings.loopback_client(port, user="agent", password="s3cret")
        with FleetSession(FLEET, ok):
            pass
        for bad in (
            ZenohSettings.loopback_client(port),
            ZenohSettings.loopback_client(port, user="agent", password="guess"),
        ):
            with pytest.raises(TransportError):
                FleetSession(FLEET, bad)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=10)
    assert proc.returncode == 0


@pytest.mark.parametrize(
    ("args", "status", "message"),
    [
        ((), 2, "a router must listen somewhere"),
        (("--listen", "127.0.0.1:7447"), 2, "is not a Zenoh locator"),
        (("--listen", "tcp/127.0.0.1:7447", "--zenoh-config", "nope.json5"), 2, "nope.json5"),
        (("--listen", "tcp/127.0.0.1:7447", "--zenoh-credentials-file", "nope"), 2, "nope"),
        (("--listen", "tcp/192.0.2.1:7447"), 1, "cannot open the Zenoh router"),
    ],
)
def test_bad_input_is_a_clear_error(args: tuple[str, ...], status: int, message: str) -> None:
    proc = _router(*args)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == status, (out, err)
    assert message in err and err.startswith("tcpf-fleet: error: "), err


def test_a_port_in_use_is_a_clear_error(router, port: int) -> None:
    proc = _router("--listen", f"tcp/127.0.0.1:{port}")
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 1 and f"tcp/127.0.0.1:{port}" in err, err


def test_a_client_mode_file_is_refused(tmp_path: Path) -> None:
    cfg = tmp_path / "client.json5"
    cfg.write_text('{ mode: "client" }', encoding="utf-8")
    proc = _router("--listen", "tcp/127.0.0.1:7447", "--zenoh-config", str(cfg))
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 2 and "a router needs mode 'router'" in err, err
