"""The paper mission's cases, shared by the mission benchmark and ``tests/proof``.

* **Variants** of the paper scenario (:func:`uncoordinated`, :func:`with_emulation`,
  :func:`with_agent`, :func:`split_groups`; :func:`write_variant` writes one as a file).
* **Flights**: :func:`fly_sitl` flies a scenario in the SITL harness through the ground
  station's mission sequence and keeps the fleet coordinating after the arrivals, so that the
  report's unforced decay window exists (as the lockstep harness's ``margin_s`` does);
  :func:`keep_coordinating` does the same after a ``tcpf-gcs mission run --no-land``.
* **Measurements** the report does not make: :func:`predicted_fit`, the decay rate the exact
  linear coordination dynamics give over the *same* window and from the *same* state as an
  observed fit; :func:`loss_ratio`, the fraction of schedule-admitted samples lost.

Every variant is the text of ``scenarios/paper_5quad.toml`` with one thing changed — the
trajectories, initial offsets ("the same disturbance"), gains and pace stay those of the paper —
so that the benchmark (``bench/bench_mission.py``) and the tests fly exactly the same scenarios.
Each edit checks that it changed what it meant to change: if the paper file is reformatted, a
variant fails loudly instead of silently flying the paper scenario.

The SITL launcher needs a scenario *file*: :func:`write_variant` writes one (and copies the
planner spec beside it, so that the report finds d_safe as it does for the paper scenario).

The violating schedule (:func:`split_groups`): the paper schedule without every edge between
the groups {1, 2, 3} and {4, 5} (:data:`SPLIT_GROUPS`). The edges inside the groups are kept
(1 → 2 → 3 → 1 and 4 → 5), so γ is still exchanged in every slot, but the groups never hear
each other: the union graph over all time has no spanning tree, so Assumption 3 fails for every
(T, δ), not only the claimed one, and the monodromy has the eigenvalue 1 twice (each group's
consensus value is undamped). The coordination error then settles at the difference between the
two groups' consensus values — set by the initial disturbances (1, 2, 3 start ahead, 4 behind) —
instead of decaying. Two weaker "violations" are *not* used, because the fleet still converges:
claiming T = 0.06 s for the paper schedule violates only the claim (the schedule flown is the
paper's, exact rate 0.56 1/s), and a vehicle that never receives (e.g. the paper schedule
without (4, 2) and (4, 3)) is merely the root of the spanning tree: Assumption 3 still holds with
T = 0.09 s, δ = 0.03 s (exact rate 0.054 1/s, a leader-follower fleet).
"""

from __future__ import annotations

import json
import math
import re
import shutil
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from scipy.linalg import expm

from tcpf_core.clock import SystemClock, WaitClock
from tcpf_core.scenario import Scenario, load_scenario
from tcpf_core.theory.rates import full_error_matrix
from tcpf_core.topology import laplacian
from tcpf_gcs.cli.gcs_common import fleet_clock
from tcpf_gcs.fleet.launcher import FleetLauncher
from tcpf_gcs.gcs.fleet_view import FleetView
from tcpf_gcs.gcs.mission import MissionOutcome, run_mission
from tcpf_gcs.report.series import FleetSeries
from tcpf_gcs.report.summary import DecayFit, RunSummary, fit_decay

__all__ = [
    "PAPER",
    "SPLIT_GROUPS",
    "fly_sitl",
    "keep_coordinating",
    "loss_ratio",
    "paper_text",
    "predicted_fit",
    "split_groups",
    "uncoordinated",
    "wait_for_mission_time",
    "with_agent",
    "with_emulation",
    "write_variant",
]

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper_5quad.toml"
"""The paper scenario (never edited: variants are written elsewhere)."""

SPLIT_GROUPS: tuple[tuple[int, ...], ...] = ((1, 2, 3), (4, 5))
"""The two groups of :func:`split_groups` (they never hear each other)."""


def paper_text() -> str:
    """The text of ``scenarios/paper_5quad.toml``."""
    return PAPER.read_text(encoding="utf-8")


def uncoordinated(text: str) -> str:
    """The same scenario with a = 0: no coordination, the same disturbance."""
    out, n = re.subn(r"(?m)^a = [0-9.eE+-]+[ \t]*$", "a = 0.0", text)
    if n != 1:
        raise ValueError(f"expected one 'a = ...' line in [mission.gains], found {n}")
    return out


def _append_table(text: str, header: str, values: dict[str, float | int | bool]) -> str:
    if re.search(rf"(?m)^\[{re.escape(header)}\]", text):
        raise ValueError(f"the scenario already has a [{header}] table")

    def fmt(v: float | int | bool) -> str:
        return ("true" if v else "false") if isinstance(v, bool) else repr(v)

    body = "\n".join(f"{k} = {fmt(v)}" for k, v in values.items())
    return f"{text.rstrip()}\n\n[{header}]\n{body}\n"


def with_emulation(
    text: str, *, loss: float = 0.0, delay_s: float = 0.0, jitter_s: float = 0.0, seed: int = 1
) -> str:
    """The same scenario with ``[network.emulation]``: random loss, delay and jitter on receive,
    on top of the schedule (``docs/scenarios.md``)."""
    values = {"loss": float(loss), "delay_s": float(delay_s), "jitter_s": float(jitter_s)}
    return _append_table(text, "network.emulation", {**values, "seed": int(seed)})


def with_agent(text: str, **settings: float | int | bool) -> str:
    """The same scenario with an ``[agent]`` table (e.g. ``extrapolate_neighbours=False``)."""
    return _append_table(text, "agent", settings)


def split_groups(
    text: str, groups: tuple[tuple[int, ...], ...] = SPLIT_GROUPS
) -> tuple[str, tuple[tuple[int, int], ...]]:
    """The scenario without every schedule edge between different ``groups``.

    Returns the text and the edges removed. The claimed (T, δ) is kept, so the Assumption-3
    checker (and ``mission run``) judge the schedule against the paper's claim.
    """
    group_of = {v: g for g, members in enumerate(groups) for v in members}
    removed: list[tuple[int, int]] = []

    def edit(m: re.Match[str]) -> str:
        edges = json.loads(m.group(2))
        keep = [e for e in edges if group_of[e[0]] == group_of[e[1]]]
        removed.extend((e[0], e[1]) for e in edges if group_of[e[0]] != group_of[e[1]])
        if not keep:
            raise ValueError(f"graph {m.group(1)} would have no edge left")
        return f"{m.group(1)} = {json.dumps(keep)}"

    section = re.search(r"(?ms)^\[network\.graphs\][^\n]*\n(.*?)(?=^\[)", text)
    if section is None:
        raise ValueError("the scenario has no [network.graphs] table")
    body, n = re.subn(r"(?m)^(\w+) = (\[\[.*\]\])[ \t]*$", edit, section.group(1))
    if n == 0 or not removed:
        raise ValueError("no graph edited: the schedule already splits into these groups?")
    return text[: section.start(1)] + body + text[section.end(1) :], tuple(removed)


def write_variant(text: str, directory: Path, name: str) -> Scenario:
    """Write ``directory/paper_5quad_<name>.toml`` (and its planner spec) and load it."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"paper_5quad_{name}.toml"
    path.write_text(text, encoding="utf-8")
    spec = PAPER.with_name(PAPER.stem + ".plan.toml")
    if spec.is_file():  # so that the report finds d_safe beside the variant, as for the paper
        shutil.copyfile(spec, path.with_name(path.stem + ".plan.toml"))
    return load_scenario(path)


# ------------------------------------------------------------------------------------ flights


def wait_for_mission_time(
    view: FleetView,
    vehicle_ids: Iterable[int],
    target_s: float,
    timeout_s: float,
    clock: WaitClock | None = None,
) -> None:
    """Wait (on ``clock``, the fleet's; default the wall clock) until every vehicle's telemetry
    shows mission time ≥ ``target_s`` (bounded by ``timeout_s`` of that clock)."""
    ids = list(vehicle_ids)

    def there() -> bool:
        snap = view.snapshot()  # (a NaN mission time compares False: not there yet)
        return all(v in snap and snap[v].mission_time_s >= target_s for v in ids)

    if not (clock or SystemClock()).wait_until(there, timeout_s):
        raise TimeoutError(f"mission time {target_s:.1f} s not reached in {timeout_s:g} s")


def fly_sitl(
    launcher: FleetLauncher,
    *,
    start_lead_s: float = 1.5,
    after_arrival_s: float = 3.0,
    timeout_s: float = 15.0,
) -> MissionOutcome:
    """Bring ``launcher``'s fleet up and fly its scenario (arm … start, arrival), no landing.

    After the last arrival the fleet keeps coordinating (phase ARRIVED, holding at the end
    points) until every vehicle's mission time is ``after_arrival_s`` past the last arrival
    (bounded by ``timeout_s`` of the fleet's time): that is the report's unforced window. On a
    ``--clock sim`` fleet this takes part in the fleet clock as ``mission run`` does. The
    mission start is recorded in ``run.json``. The caller takes the fleet down
    (``launcher.down()`` in a ``finally``), so that a failure here leaves nothing running.
    """
    launcher.up()
    clock = fleet_clock(launcher.session, participate=True)
    view = FleetView(launcher.session, clock.monotonic, launcher.run_dir / "gcs" / "events.csv")
    try:
        out = run_mission(
            launcher.session,
            launcher.scenario,
            view,
            start_lead_s=start_lead_s,
            land=False,
            clock=clock,
        )
        target = max(out.arrival_s.values()) + after_arrival_s
        wait_for_mission_time(view, out.arrival_s, target, timeout_s, clock)
    finally:
        view.close()
        if hasattr(clock, "close"):
            clock.close()
    launcher.record(
        t0_utc_ns=out.t0_utc_ns,
        mission_steps_s=out.steps_s,
        gcs_arrival_estimate_s={str(k): v for k, v in out.arrival_s.items()},
    )
    return out


def keep_coordinating(
    launcher: FleetLauncher, last_arrival_s: float, after_arrival_s: float = 3.0
) -> None:
    """After a mission flown without landing (e.g. ``tcpf-gcs mission run --no-land``), let the
    fleet coordinate until ``after_arrival_s`` past the last arrival (the unforced window)."""
    clock = fleet_clock(launcher.session, participate=True)
    view = FleetView(launcher.session, clock.monotonic)
    try:
        target = last_arrival_s + after_arrival_s
        wait_for_mission_time(
            view, launcher.scenario.vehicle_ids, target, after_arrival_s + 12.0, clock
        )
    finally:
        view.close()
        if hasattr(clock, "close"):
            clock.close()


# ------------------------------------------------------------------------------------ measurements


def predicted_fit(series: FleetSeries, scenario: Scenario, fit: DecayFit) -> DecayFit | None:
    """The fit the exact coordination dynamics give over ``fit``'s window, from the flight's state.

    Take every vehicle's γ and γ̇ − γ̇_d on the grid at the window start, propagate the linear
    system γ̈ = −b(γ̇ − γ̇_d) − aL(t)γ exactly (a matrix exponential per piece of the schedule,
    cut at its switches, L held by mission time as the agents apply it) to every grid time of
    the window, and fit ln‖ξ_TC‖ over the same samples. This is the window's *exact* answer: the
    asymptotic exact rate of the theory is only reached as t → ∞ (the paper's slowest modes are a
    complex pair, so ‖ξ_TC‖ over a finite window is not a pure exponential), while this
    prediction differs from the observed fit only by what the implementation adds — sampling,
    one-tick-old neighbour samples, RK4 — and, if the window is not truly unforced, by ᾱ.
    """
    t = series.t_s
    sel = (t >= fit.t_start_s) & (t <= fit.t_end_s)
    idx = np.flatnonzero(sel)
    if idx.size < 3:
        return None
    n = len(series.vehicle_ids)
    index = {v: k for k, v in enumerate(series.vehicle_ids)}
    sched = scenario.schedule
    a, b = scenario.mission.gains.a, scenario.mission.gains.b
    k0 = int(idx[0])
    x = np.concatenate([series.gamma_s[:, k0], series.gamma_dot[:, k0] - series.gamma_dot_d[:, k0]])
    cache: dict[frozenset, np.ndarray] = {}

    def step(x: np.ndarray, t0: float, t1: float) -> np.ndarray:
        tt = t0
        while tt < t1 - 1e-12:
            tn = min(t1, sched.next_switch_after_s(tt))
            if tn <= tt + 1e-12:  # float rounding at a switch
                tn = t1
            edges = sched.graph_at(0.5 * (tt + tn)).edges
            A = cache.get(edges)
            if A is None:
                A = cache[edges] = full_error_matrix(laplacian(edges, index), a, b)
            x = expm(A * (tn - tt)) @ x
            tt = tn
        return x

    xi = np.empty(idx.size)
    for m, k in enumerate(idx):
        if m > 0:
            x = step(x, float(t[idx[m - 1]]), float(t[k]))
        g, e = x[:n], x[n:]
        xi[m] = math.sqrt(float(np.sum((g - g.mean()) ** 2) + np.sum(e**2)))
    return fit_decay(t[idx], xi, float(t[idx[0]]), float(t[idx[-1]]), f"{fit.window} (exact)")


def loss_ratio(summary: RunSummary) -> float:
    """dropped_by_loss / (received − dropped_by_schedule), over every link.

    Loss is drawn only for the samples the schedule admits (``LinkEmulator.deliver``), so this
    estimates the emulated loss probability.
    """
    t = summary.links.totals
    eligible = t.received - t.dropped_by_schedule
    return t.dropped_by_loss / eligible if eligible > 0 else math.nan
