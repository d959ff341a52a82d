"""Fixtures for the agent's tests: real ``tcpf-sim-vehicle`` processes on loopback
(:mod:`sim_process`), stopped and reaped by the fixture that made them."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest
from sim_process import SimProcess, random_plan, sim_factory

from tcpf_core.ports import PortPlan


@pytest.fixture
def port_plan() -> PortPlan:
    """A free block of tcpf ports at a random offset."""
    return random_plan(2)


@pytest.fixture(scope="class")
def shared_port_plan() -> PortPlan:
    """Like :func:`port_plan`, for the processes a test class shares."""
    return random_plan(2)


@pytest.fixture
def start_sim() -> Iterator[Callable[..., SimProcess]]:
    """Factory ``start_sim(*cli_args)``; its processes are stopped and reaped after the test."""
    with sim_factory() as start:
        yield start


@pytest.fixture(scope="class")
def start_shared_sim() -> Iterator[Callable[..., SimProcess]]:
    """Like :func:`start_sim`, for processes shared by a test class (stopped after it)."""
    with sim_factory() as start:
        yield start
