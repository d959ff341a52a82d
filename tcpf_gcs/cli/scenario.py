"""``tcpf-gcs scenario``: validate a scenario file, or print the reference of every key."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tcpf_core.scenario import load_scenario, reference_markdown
from tcpf_gcs.cli import EXIT_BAD_INPUT, EXIT_FAIL, EXIT_OK
from tcpf_gcs.cli.gcs_common import assumption3_verdict

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Install ``scenario check`` and ``scenario keys``."""
    p = sub.add_parser("scenario", help="validate scenario files, document their keys")
    ssub = p.add_subparsers(dest="scenario_command", metavar="ACTION", required=True)
    c = ssub.add_parser(
        "check",
        help="load and validate a scenario and check its schedule against Assumption 3 for "
        "the (T, δ) it claims; exit 2 with the error, 1 if the schedule violates its claim",
    )
    c.add_argument("scenario", help="scenario TOML file")
    c.set_defaults(handler=_check)
    k = ssub.add_parser("keys", help="print the Markdown reference of every scenario key")
    k.add_argument(
        "--update", metavar="DOC", help="rewrite the generated block of DOC instead of printing"
    )
    k.set_defaults(handler=_keys)


def _check(args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario)
    sched = sc.schedule
    flying = "every vehicle has a trajectory" if sc.has_trajectories else "no trajectories yet"
    print(
        f"{sc.source}: OK — fleet {sc.mission.fleet!r}, {sc.n} vehicles {list(sc.vehicle_ids)}, "
        f"t_f = {sc.mission.t_f_s} s, {len(sched.slots)} slots ({sc.network.mode}, period "
        f"{float(sched.period_s):g} s), {flying}"
    )
    result, verdict = assumption3_verdict(sc)
    print(f"{sc.source}: {verdict}")
    return EXIT_FAIL if result is not None and not result.holds else EXIT_OK


BEGIN = "<!-- BEGIN GENERATED KEY REFERENCE -->\n"
END = "<!-- END GENERATED KEY REFERENCE -->"


def _keys(args: argparse.Namespace) -> int:
    if args.update is None:
        print(reference_markdown(), end="")
        return EXIT_OK
    path = Path(args.update)
    text = path.read_text(encoding="utf-8")
    if BEGIN not in text or END not in text:
        print(f"tcpf-gcs scenario keys: error: {path}: no generated-block markers", file=sys.stderr)
        return EXIT_BAD_INPUT
    head, rest = text.split(BEGIN, 1)
    tail = rest[rest.index(END) :]
    path.write_text(head + BEGIN + reference_markdown() + tail, encoding="utf-8")
    print(f"{path}: key reference updated")
    return EXIT_OK
