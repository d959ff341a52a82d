"""Conventions of the four console scripts: ``--version``; help without Sphinx markup; every
option of every sub-command says what it does."""

from __future__ import annotations

import argparse
import contextlib
import io
import re
from collections.abc import Callable, Iterator

import pytest

import sim_vehicles.cli as sim_cli
import tcpf_gcs.agent.cli as agent_cli
import tcpf_gcs.cli as gcs_cli
import tcpf_gcs.fleet.cli as fleet_cli
from tcpf_core.cli_help import plain

SCRIPTS: dict[str, tuple[Callable[[], argparse.ArgumentParser], Callable[..., int]]] = {
    "tcpf-gcs": (gcs_cli.build_parser, gcs_cli.main),
    "tcpf-agent": (agent_cli.build_parser, agent_cli.main),
    "tcpf-fleet": (fleet_cli.build_parser, fleet_cli.main),
    "tcpf-sim-vehicle": (sim_cli.build_parser, sim_cli.main),
}
MARKUP = re.compile(r"``|:(class|func|meth|mod|attr|data|exc):`")


def _parsers(
    parser: argparse.ArgumentParser, name: str
) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from _parsers(sub, f"{name} {sub_name}")


@pytest.mark.parametrize("script", list(SCRIPTS))
def test_version(script: str) -> None:
    _build, main = SCRIPTS[script]
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            status = main(["--version"])
        except SystemExit as exc:  # argparse's version action exits
            status = exc.code
    assert status in (0, None)
    assert re.fullmatch(rf"{script} \d+\.\d+\.\d+\S*\n", out.getvalue()), out.getvalue()


@pytest.mark.parametrize("script", list(SCRIPTS))
def test_every_option_has_help_and_no_help_shows_markup(script: str) -> None:
    build, _main = SCRIPTS[script]
    for name, parser in _parsers(build(), script):
        text = parser.format_help()
        assert not MARKUP.search(text), (name, MARKUP.search(text).group(0))  # type: ignore[union-attr]
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction | argparse._SubParsersAction):
                continue
            if not action.option_strings and action.dest in ("command",):
                continue
            assert action.help and action.help.strip(), (
                f"{name}: {action.option_strings or action.dest} has no help"
            )


def test_plain_turns_markup_into_text() -> None:
    assert plain("see :class:`~tcpf_core.scenario.Scenario` and ``--clock sim``") == (
        "see Scenario and --clock sim"
    )
    assert plain(":func:`tcpf_gcs.gcs.mission.run_mission`") == "tcpf_gcs.gcs.mission.run_mission"
    assert plain("a block::\n\n    x") == "a block:\n\n    x"
