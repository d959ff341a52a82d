"""``tcpf-gcs``: the ground-station command line.

Each sub-command lives in its own module of this package and exposes ``register(subparsers)``;
the handler it installs returns the process exit status: 0 success (or "holds"), 1 a negative
verdict or a failed operation, 2 bad input (unreadable or invalid files, bad arguments).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from tcpf_core.cli_help import CliParser, add_version
from tcpf_core.config import ConfigError

__all__ = ["main"]

EXIT_OK = 0
EXIT_FAIL = 1
EXIT_BAD_INPUT = 2

# Sub-command modules, in help order. A module missing here is not a command.
_COMMANDS = (
    "scenario",
    "topology",
    "plan",
    "simulate",
    "montecarlo",
    "report",
    "fleet_commands",
    "monitor",
    "mission",
    "bridge",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command registered."""
    parser = CliParser(
        prog="tcpf-gcs",
        description="Ground station and tools for time-coordinated path following (tcpf).",
    )
    add_version(parser, "tcpf-gcs")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in _COMMANDS:
        module = importlib.import_module(f"tcpf_gcs.cli.{name}")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``tcpf-gcs``; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad arguments, 0 on --help
        return int(exc.code or 0)
    try:
        return int(args.handler(args))
    except ConfigError as exc:
        print(f"tcpf-gcs: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return EXIT_OK
