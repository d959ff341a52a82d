"""Real ``tcpf-sim-vehicle`` processes on loopback, for integration tests.

Every process is started with ``sys.executable -m sim_vehicles.cli``, waited for on its ready
lines with a bound, and always stopped (SIGTERM, then SIGKILL) by the fixture that made it.
Ports come from :func:`tcpf_core.ports.find_free_plan`. The pymavlink client of the tests is
``tests/mav_client.py``; the processes are ``tests/sim_process.py``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest
from sim_process import SimProcess, sim_factory


@pytest.fixture
def start_sim() -> Iterator[Callable[..., SimProcess]]:
    """Factory: ``start_sim(*cli_args, n_ready=1)``; every process is stopped at teardown."""
    with sim_factory() as start:
        yield start
