"""Shared test configuration: tests run from the repository root; the long SITL flights run
one after the other.

``make test`` runs the suite on two pytest-xdist workers (``-n 2 --dist loadgroup``). Every
test of a module that holds a ``slow`` test (the SITL flights of whole fleets in real time,
the scale runs) is put in one xdist group, ``fleets``: those modules run on one worker, one
flight at a time, as they would alone, while the other worker takes the rest of the suite.
Keeping a module together also keeps its module-scoped fleet a single fleet.

Property tests: ``make test`` selects the hypothesis profile ``ci`` (``derandomize``: the
same draws on every run and machine, so a submission cannot fail on a draw nobody has seen,
and a failure is reproduced by running the suite again). A plain ``pytest`` uses hypothesis'
default profile and explores new draws every run: that is how to look for new counterexamples
(``--hypothesis-seed=N`` replays one run).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True)

ROOT = Path(__file__).resolve().parent.parent
os.chdir(ROOT)

FLEETS_GROUP = "fleets"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    slow_modules = {item.module for item in items if item.get_closest_marker("slow")}
    for item in items:
        if item.module in slow_modules:
            item.add_marker(pytest.mark.xdist_group(FLEETS_GROUP))
