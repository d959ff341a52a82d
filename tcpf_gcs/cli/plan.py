"""``tcpf-gcs plan SPEC.toml -o SCENARIO.toml``: plan, certify and write trajectories.

Reads a planner spec (:mod:`tcpf_core.trajectories.spec`), checks it against the scenario
(same vehicles, same ``t_f``), plans certified Bézier trajectories
(:func:`tcpf_core.trajectories.planner.plan`), writes them into the scenario's generated block
(:mod:`tcpf_core.trajectories.scenario_block`; the rest of the file is kept byte for byte),
reloads the scenario to verify it, and prints a summary. Exit status: 0 planned and written,
1 infeasible (the message names the constraint, the vehicles and the numbers), 2 bad input.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import TextIO

from tcpf_core.config import ConfigError
from tcpf_core.scenario import Scenario, load_scenario, loads_scenario
from tcpf_core.trajectories.planner import InfeasiblePlanError, Plan, plan
from tcpf_core.trajectories.scenario_block import BlockError, render_block, replace_block
from tcpf_core.trajectories.spec import PlanSpec, load_spec
from tcpf_gcs.cli import EXIT_BAD_INPUT, EXIT_FAIL, EXIT_OK

__all__ = ["check_against_scenario", "print_summary", "register", "write_plan"]


def register(sub: argparse._SubParsersAction) -> None:
    """Install ``plan``."""
    p = sub.add_parser(
        "plan",
        help="plan certified Bézier trajectories from a spec and write them into a scenario",
        description=(
            "Plan trajectories for every vehicle of SPEC (start/end positions and velocities, "
            "t_f, d_safe, v_max, a_max), certify separation, speed and acceleration with "
            "Bernstein bounds, and write the [[trajectories]] tables into SCENARIO between the "
            "'# >>> tcpf-gcs plan' markers (appended if absent, replaced if present; the rest "
            "of the file is preserved). Exit status: 0 ok, 1 infeasible, 2 bad input."
        ),
    )
    p.add_argument("spec", type=Path, help="planner spec TOML file")
    p.add_argument(
        "-o",
        "--output",
        dest="scenario",
        type=Path,
        required=True,
        help="scenario TOML file to write the trajectories into (must exist)",
    )
    p.add_argument(
        "--plot",
        metavar="DIR",
        type=Path,
        help="also write trajectories_3d.png and separation.png into DIR (needs matplotlib)",
    )
    p.set_defaults(handler=_run)


def check_against_scenario(spec: PlanSpec, spec_source: str, scenario: Scenario) -> None:
    """Raise :class:`ConfigError` unless the spec plans exactly the scenario's vehicles with
    the scenario's ``t_f``."""
    t_sc = scenario.mission.t_f_s
    if not math.isclose(spec.t_f_s, t_sc, rel_tol=1e-12, abs_tol=1e-12):
        raise ConfigError(
            spec_source,
            "t_f_s",
            f"is {spec.t_f_s:g} s but {scenario.source} has mission.t_f_s = {t_sc:g} s; "
            "they must be equal",
        )
    ids_spec, ids_sc = set(spec.vehicle_ids), set(scenario.vehicle_ids)
    if ids_spec != ids_sc:
        missing = sorted(ids_sc - ids_spec)
        extra = sorted(ids_spec - ids_sc)
        parts = []
        if missing:
            parts.append(f"scenario vehicles without a spec entry: {missing}")
        if extra:
            parts.append(f"spec vehicles not in {scenario.source}: {extra}")
        raise ConfigError(spec_source, "vehicles", "; ".join(parts))


def write_plan(result: Plan, spec_name: str, scenario_path: Path) -> Scenario:
    """Write ``result`` into the generated block of ``scenario_path`` and reload it.

    The new text is validated (as a scenario) before the file is replaced atomically; the
    reloaded scenario must give every vehicle a trajectory.

    Raises
    ------
    ConfigError
        If the markers are malformed or the resulting scenario does not validate.
    """
    source = str(scenario_path)
    try:
        old = scenario_path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(source, None, f"cannot read file ({exc})") from exc
    newline = "\r\n" if "\r\n" in old else "\n"
    try:
        new = replace_block(old, render_block(result, spec_name, newline))
    except BlockError as exc:
        raise ConfigError(source, None, str(exc)) from exc
    loads_scenario(new, source)  # validate before touching the file
    fd, tmp = tempfile.mkstemp(prefix=f".{scenario_path.name}.", dir=scenario_path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(new.encode("utf-8"))
        os.chmod(tmp, scenario_path.stat().st_mode & 0o7777)
        os.replace(tmp, scenario_path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    scenario = load_scenario(scenario_path)
    if not scenario.has_trajectories:
        have = sorted(t.vehicle for t in scenario.trajectories)
        raise ConfigError(
            source,
            "trajectories",
            f"after writing, vehicles {scenario.vehicle_ids} have trajectories only for {have}",
        )
    return scenario


def print_summary(result: Plan, elapsed_s: float, out: TextIO) -> None:
    """Per vehicle: length, certified max speed and acceleration; per pair: certified min
    separation."""
    spec, cert, rep = result.spec, result.certificate, result.solver
    print(
        f"planned {len(result.vehicles)} trajectories (degree {spec.degree}, t_f = "
        f"{spec.t_f_s:g} s) in {elapsed_s:.2f} s: {rep.rounds} round(s), {rep.solves} SLSQP "
        f"solve(s), {rep.iterations} iterations, {rep.samples} samples, cost {rep.cost:.6g}",
        file=out,
    )
    vertical = "".join(
        f", {name} = {limit:g} m/s (certified ≤ {max(c.upper for c in certs):.3f})"
        for name, limit, certs in (
            ("v_up_max", spec.v_up_max_m_s, [v.climb for v in cert.vehicles if v.climb]),
            ("v_down_max", spec.v_down_max_m_s, [v.descent for v in cert.vehicles if v.descent]),
        )
        if limit is not None and certs
    )
    print(
        f"limits: v_max = {spec.v_max_m_s:g} m/s, a_max = {spec.a_max_m_s2:g} m/s², "
        f"d_safe = {spec.d_safe_m:g} m{vertical} (certified bounds, ≤ / ≥)",
        file=out,
    )
    print(
        f"{'vehicle':>7}  {'length m':>9}  {'max speed m/s':>13}  {'max accel m/s²':>14}", file=out
    )
    for v in cert.vehicles:
        print(
            f"{v.vehicle_id:>7}  {v.length_m:>9.2f}  {v.speed.upper:>13.3f}  "
            f"{v.acceleration.upper:>14.3f}",
            file=out,
        )
    if cert.pairs:
        print(f"{'pair':>7}  {'min separation m':>16}  {'at t s':>7}", file=out)
        for p in sorted(cert.pairs, key=lambda p: p.lower_m):
            assert p.vehicles is not None
            i, j = p.vehicles
            print(f"{f'{i}-{j}':>7}  {p.lower_m:>16.3f}  {p.t_min_s:>7.2f}", file=out)


def _run(args: argparse.Namespace) -> int:
    spec_path: Path = args.spec
    scenario_path: Path = args.scenario
    spec = load_spec(spec_path)
    scenario = load_scenario(scenario_path)
    check_against_scenario(spec, str(spec_path), scenario)
    t0 = time.perf_counter()
    try:
        result = plan(spec)
    except InfeasiblePlanError as exc:
        print(f"tcpf-gcs plan: {spec_path}: {exc}", file=sys.stderr)
        return EXIT_FAIL
    elapsed = time.perf_counter() - t0
    write_plan(result, spec_path.name, scenario_path)
    print_summary(result, elapsed, sys.stdout)
    print(f"wrote {len(result.vehicles)} [[trajectories]] into {scenario_path}", file=sys.stdout)
    if args.plot is not None:
        try:
            from tcpf_core.trajectories.plots import plot_separation, plot_trajectories_3d

            args.plot.mkdir(parents=True, exist_ok=True)
            trajs = result.trajectories()
            a = plot_trajectories_3d(trajs, args.plot / "trajectories_3d.png")
            b = plot_separation(
                trajs,
                spec.d_safe_m,
                args.plot / "separation.png",
                certificates=result.certificate.pairs,
            )
        except ImportError as exc:
            print(f"tcpf-gcs plan: --plot needs matplotlib ({exc})", file=sys.stderr)
            return EXIT_BAD_INPUT
        print(f"wrote {a} and {b}", file=sys.stdout)
    return EXIT_OK
