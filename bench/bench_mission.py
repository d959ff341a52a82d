"""The paper result and its robustness to the network, measured (issue 7, items 1–2).

Run ``.venv/bin/python -m bench.bench_mission [--quick] [--sitl-repeat N] [--no-sitl]
[--rt-priority N] [--background-load K]``; writes
``out/bench/mission.json`` and the run directories under ``out/bench/mission_runs/``, and prints
the tables of ``docs/benchmarks.md`` § Mission. ``tests/proof`` runs the reduced form (one SITL
flight of the paper and one of the violating schedule; the network cases in lockstep only).

Cases (``bench/mission_cases.py``; every one is the paper scenario with one change):

* **paper** — in the lockstep harness and ``--sitl-repeat`` times in the SITL harness (real
  processes, UDP MAVLink, Zenoh), each SITL flight compared with the lockstep one: arrival
  instants (common shift and per-vehicle deviation), final γ, peak coordination error, peak
  ‖e_PF‖; decay of ‖ξ_TC‖: observed (unforced, in flight), the exact dynamics over the observed
  window (``predicted_fit``), the exact asymptotic rate, the paper's λ_TC;
* **a = 0** — the same disturbance without coordination (lockstep);
* **networks** — loss 0/20/50 % (and 80/95/99 %, where it starts to show), delay 0/20 ms with
  5 ms jitter (and 100, 250, 450 ms), the same delays with the neighbours' extrapolation off (the
  ablation that shows why delay is harmless); lockstep, and loss 20/50 % and the 20 ms delay
  in SITL too (not with ``--quick``);
* **violating schedule** — the groups {1, 2, 3} and {4, 5} never hear each other: the checker's
  verdict, ``mission run``'s refusal, a forced lockstep flight and a forced SITL flight through
  ``tcpf-gcs mission run --force`` (its in-flight warnings counted).

SITL flights keep coordinating 3 s after the last arrival (the report's unforced window); one
fleet at a time, always taken down. ``--rt-priority N`` flies them under ``SCHED_FIFO``
(``FleetOptions.rt_priority``; ``tests/proof`` flies time-shared, as ``tcpf-fleet up`` does);
``--background-load K`` runs K CPU-bound busy loops (default policy) during every SITL flight:
together they measure how much of the SITL–lockstep difference is the machine's load.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import platform
import shutil
import statistics
import time
from pathlib import Path
from typing import Any

from bench import mission_cases as mc
from bench.bench_agent import background_load, scheduling_label
from tcpf_core.ports import find_free_plan
from tcpf_core.scenario import Scenario, load_scenario
from tcpf_gcs.cli import main as gcs_main
from tcpf_gcs.fleet.launcher import FleetLauncher, FleetOptions
from tcpf_gcs.lockstep import run_lockstep
from tcpf_gcs.report import Analysis, analyse, compare

EMULATION: dict[str, dict[str, float]] = {
    "loss20": {"loss": 0.2},
    "loss50": {"loss": 0.5},
    "loss80": {"loss": 0.8},
    "loss95": {"loss": 0.95},
    "loss99": {"loss": 0.99},
    "delay20": {"delay_s": 0.02, "jitter_s": 0.005},
    "delay100": {"delay_s": 0.1, "jitter_s": 0.02},
    "delay250": {"delay_s": 0.25, "jitter_s": 0.05},
    "delay450": {"delay_s": 0.45, "jitter_s": 0.02},
}
NO_EXTRAPOLATION = {"noex0": {}, "noex20": EMULATION["delay20"], "noex100": EMULATION["delay100"]}
SITL_NETWORKS = ("loss20", "loss50", "delay20")


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _agent_summaries(run_dir: Path, ids: tuple[int, ...]) -> dict[int, dict[str, Any]]:
    return {
        v: json.loads((run_dir / "vehicles" / str(v) / "summary.json").read_text()) for v in ids
    }


def measure(a: Analysis) -> dict[str, Any]:
    """The numbers of one flight (from its report analysis and the agents' summaries)."""
    s = a.summary
    c = s.coordination
    e = s.expected
    doc: dict[str, Any] = {
        "kind": s.kind,
        "arrivals_s": {str(k): _num(v) for k, v in s.arrivals_s.items()},
        "spread_s": _num(s.arrival.spread_s),
        "last_arrival_s": _num(s.arrival.last_s),
        "final_max_gamma_diff_s": _num(c.final_max_gamma_diff_s),
        "peak_max_gamma_diff_s": _num(c.peak_max_gamma_diff_s),
        "t_peak_max_gamma_diff_s": _num(c.t_peak_max_gamma_diff_s),
        "final_max_gamma_dot_error": _num(c.final_max_gamma_dot_error),
        "peak_xi_tc": _num(c.peak_xi_tc),
        "max_e_pf_m": _num(s.max_e_pf_m),
        "exact_rate_per_s": _num(e.exact_rate_per_s),
        "lambda_tc_paper_per_s": _num(e.lambda_tc_paper_per_s),
        "log10_lambda_tc_paper": _num(e.log10_lambda_tc_paper),
        "assumption3_holds": e.assumption3.holds,
        "links": {
            "received": s.links.totals.received,
            "dropped_by_schedule": s.links.totals.dropped_by_schedule,
            "dropped_by_loss": s.links.totals.dropped_by_loss,
            "stale": s.links.totals.stale,
            "used": s.links.totals.used,
            "loss_ratio": _num(mc.loss_ratio(s)),
        },
    }
    for which in ("unforced", "in_flight"):
        fit = getattr(c, f"decay_{which}")
        if fit is None:
            doc[f"decay_{which}"] = {"note": getattr(c, f"decay_{which}_note")}
            continue
        pred = mc.predicted_fit(a.series, a.run.scenario, fit)
        doc[f"decay_{which}"] = {
            "rate_per_s": fit.rate_per_s,
            "r_squared": fit.r_squared,
            "window_s": [fit.t_start_s, fit.t_end_s],
            "exact_over_window_per_s": pred.rate_per_s if pred is not None else None,
        }
    agents = _agent_summaries(Path(s.run_dir), s.vehicle_ids)
    ages = [lk["age_at_use_p50_ms"] for d in agents.values() for lk in d["links"].values()]
    doc["age_at_use_p50_ms_median"] = statistics.median(ages) if ages else None
    loops = [d.get("loop", {}) for d in agents.values()]
    if any(loops):  # SITL: was the machine keeping up? (docs/agent.md, loop statistics)
        doc["loop_lateness_p99_ms_max"] = max(lp.get("lateness_p99_ms", 0.0) for lp in loops)
        doc["loop_lateness_max_ms"] = max(lp.get("lateness_max_ms", 0.0) for lp in loops)
        doc["loop_missed_periods"] = sum(lp.get("missed_periods", 0) for lp in loops)
        events = Path(s.run_dir) / "gcs" / "events.csv"
        text = events.read_text(encoding="utf-8") if events.is_file() else ""
        doc["handed_over_events"] = [ln for ln in text.splitlines() if "handed over" in ln]
        doc["overloaded"] = doc["loop_lateness_max_ms"] > 100.0 or bool(doc["handed_over_events"])
    return doc


def sitl_vs_lockstep(sitl: Analysis, lock: Analysis) -> dict[str, Any]:
    """The comparison the issue asks for (differences lockstep − SITL)."""
    c = compare(sitl.summary, lock.summary, ("sitl", "lockstep"))
    diffs = {v.vehicle_id: v.arrival_diff_s for v in c.vehicles}
    shift = statistics.fmean(diffs.values())
    return {
        "arrival_diff_s": {str(k): v for k, v in diffs.items()},
        "arrival_common_shift_s": shift,
        "arrival_max_deviation_s": max(abs(d - shift) for d in diffs.values()),
        "final_gamma_diff_s": {str(v.vehicle_id): v.final_gamma_diff_s for v in c.vehicles},
        "max_abs_final_gamma_diff_s": max(abs(v.final_gamma_diff_s) for v in c.vehicles),
        "peak_max_gamma_diff_diff_s": c.fleet_delta("peak_max_gamma_diff_s").diff,
        "peak_e_pf_diff_m": {str(v.vehicle_id): v.peak_e_pf_diff_m for v in c.vehicles},
        "max_abs_peak_e_pf_diff_m": max(abs(v.peak_e_pf_diff_m) for v in c.vehicles),
    }


def _launcher(scenario_path: Path, run_dir: Path, rt_priority: int | None = None) -> FleetLauncher:
    shutil.rmtree(run_dir, ignore_errors=True)
    plan = find_free_plan(20, start=3000, step=300)
    options = FleetOptions(port_offset=plan.offset, rt_priority=rt_priority)
    return FleetLauncher(scenario_path, run_dir, options)


def fly_lockstep(sc: Scenario, run_dir: Path) -> tuple[Analysis, float]:
    shutil.rmtree(run_dir, ignore_errors=True)
    res = run_lockstep(sc, run_dir)
    return analyse(run_dir), res.wall_s


def fly_sitl_once(
    scenario_path: Path, run_dir: Path, rt_priority: int | None = None
) -> tuple[Analysis, float]:
    """One SITL flight (``mission_cases.fly_sitl``), the fleet always taken down."""
    launcher = _launcher(scenario_path, run_dir, rt_priority)
    t0 = time.perf_counter()
    try:
        mc.fly_sitl(launcher, after_arrival_s=3.0)
    finally:
        launcher.down()
    if launcher.supervisor.running():
        raise RuntimeError(f"processes left running: {launcher.supervisor.running()}")
    return analyse(run_dir), time.perf_counter() - t0


def fly_split_forced_sitl(scenario_path: Path, run_dir: Path) -> dict[str, Any]:
    """``tcpf-gcs mission run --force`` against a fleet flying the split schedule."""
    launcher = _launcher(scenario_path, run_dir)
    out, err = io.StringIO(), io.StringIO()
    try:
        launcher.up()
        argv = ["mission", "run", str(scenario_path), "--force", "--no-land", "--json"]
        argv += ["--port-offset", str(launcher.plan.offset), "--start-lead-s", "1.5"]
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = gcs_main(argv)
        arrivals = json.loads(out.getvalue()).get("arrival_s") or {}
        if arrivals:
            mc.keep_coordinating(launcher, max(arrivals.values()))
    finally:
        launcher.down()
    text = err.getvalue()
    fly_at = text.find("mission: fly\n")
    in_flight = text[fly_at:] if fly_at >= 0 else ""
    return {
        "exit_status": rc,
        "outcome": json.loads(out.getvalue()) if out.getvalue().strip() else None,
        "verdict_before_arm": 0 <= text.find("does NOT hold") < text.find("mission: arm\n"),
        "warnings_in_flight": sum(1 for ln in in_flight.splitlines() if "WARNING" in ln),
        "coordination_warnings_in_flight": sum(
            1 for ln in in_flight.splitlines() if "WARNING: coordination error" in ln
        ),
        "first_coordination_warning": next(
            (ln for ln in in_flight.splitlines() if "WARNING: coordination error" in ln), None
        ),
        "coordination_warnings": [
            ln for ln in in_flight.splitlines() if "WARNING: coordination error" in ln
        ],
        "report": measure(analyse(run_dir)),
    }


def refusal(scenario_path: Path) -> dict[str, Any]:
    """The checker and ``mission run`` (without --force) on the split schedule."""
    nobody = find_free_plan(1, start=9000, step=300)
    results: dict[str, Any] = {}
    for key, argv in (
        ("topology_check", ["topology", "check", str(scenario_path), "--json"]),
        ("mission_run", ["mission", "run", str(scenario_path), "--json"]),
    ):
        if key == "mission_run":
            argv += ["--port-offset", str(nobody.offset)]
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = gcs_main(argv)
        doc = json.loads(out.getvalue())
        results[key] = {"exit_status": rc}
        if key == "topology_check":
            results[key]["holds"] = doc["holds"]
            results[key]["T_min"] = doc["T_min"]
        else:
            results[key]["refused"] = doc.get("refused")
            results[key]["assumption3"] = doc.get("assumption3")
    return results


def _fmt(x: Any, spec: str = ".4g") -> str:
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    return format(x, spec)


def _ms(x: float | None, spec: str = ".2f") -> str:
    return "—" if x is None else format(1000 * x, spec) + " ms"


def _rate(d: dict[str, Any], which: str, key: str = "rate_per_s") -> Any:
    return d[f"decay_{which}"].get(key)


def print_tables(doc: dict[str, Any]) -> None:
    lk = doc["lockstep"]
    paper = lk["paper"]
    print("\n## Paper mission: lockstep and SITL")
    print(
        "| run | spread | last arrival | final max ∣γi−γj∣ | peak max ∣γi−γj∣ | final max ∣γ̇−γ̇d∣ |"
        " max ‖e_PF‖ | unforced rate (window exact) | in-flight rate | loop p99 |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    rows = [("lockstep", paper)] + [(f"SITL {k + 1}", r) for k, r in enumerate(doc["sitl_paper"])]
    for name, r in rows:
        window = _rate(r, "unforced", "exact_over_window_per_s")
        print(
            f"| {name} | {_ms(r['spread_s'])} | {_fmt(r['last_arrival_s'], '.3f')} s"
            f" | {_ms(r['final_max_gamma_diff_s'])} | {_ms(r['peak_max_gamma_diff_s'], '.1f')}"
            f" | {_fmt(r['final_max_gamma_dot_error'], '.2g')} | {_fmt(r['max_e_pf_m'], '.3f')} m"
            f" | {_fmt(_rate(r, 'unforced'), '.4f')} ({_fmt(window, '.4f')})"
            f" | {_fmt(_rate(r, 'in_flight'), '.3f')}"
            f" | {_fmt(r.get('loop_lateness_p99_ms_max'), '.1f')}"
            f"{' OVERLOADED' if r.get('overloaded') else ''} |"
        )
    print(
        f"exact rate {paper['exact_rate_per_s']:.4f} 1/s; paper's λ_TC "
        f"{paper['lambda_tc_paper_per_s']:.3g} 1/s"
    )
    if doc["sitl_vs_lockstep"]:
        print(
            f"\nSITL fleets {doc.get('sitl_scheduling', 'normal')}, "
            f"{doc.get('sitl_background_load', 0)} busy loops beside them"
        )
        print(
            "\n| SITL run | common arrival shift | max deviation | max ∣Δ final γ∣ |"
            " Δ peak max ∣γi−γj∣ | max ∣Δ peak ‖e_PF‖∣ |"
        )
        print("|---|---|---|---|---|---|")
        for k, c in enumerate(doc["sitl_vs_lockstep"]):
            print(
                f"| {k + 1} | {c['arrival_common_shift_s'] * 1000:+.1f} ms"
                f" | {c['arrival_max_deviation_s'] * 1000:.2f} ms"
                f" | {c['max_abs_final_gamma_diff_s'] * 1000:.2f} ms"
                f" | {c['peak_max_gamma_diff_diff_s'] * 1000:+.2f} ms"
                f" | {c['max_abs_peak_e_pf_diff_m']:.3f} m |"
            )
    a0 = lk["a0"]
    print(
        f"\na = 0: spread {a0['spread_s'] * 1000:.1f} ms = "
        f"{a0['spread_s'] / paper['spread_s']:.0f}× the coordinated fleet's; final max ∣γi−γj∣ "
        f"{a0['final_max_gamma_diff_s'] * 1000:.1f} ms"
    )
    print("\n## Networks (lockstep unless marked SITL)")
    print(
        "| case | spread | max ∣Δ arrival∣ vs lossless | final max ∣γi−γj∣ | unforced rate |"
        " in-flight rate | dropped by loss / admitted | stale | used | age p50 |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    net_rows = [("paper", paper)] + [(k, lk[k]) for k in (*EMULATION, *NO_EXTRAPOLATION)]
    net_rows += [
        (f"SITL {k}{' (OVERLOADED)' if v.get('overloaded') else ''}", v)
        for k, v in doc["sitl_networks"].items()
    ]
    for name, r in net_rows:
        # SITL flights differ from each other by a common shift (docs/benchmarks.md): no
        # arrival-by-arrival comparison with another flight for them.
        dmax = (
            "—"
            if name.startswith("SITL")
            else _ms(max(abs(r["arrivals_s"][v] - t) for v, t in paper["arrivals_s"].items()))
        )
        links = r["links"]
        print(
            f"| {name} | {r['spread_s'] * 1000:.2f} ms | {dmax}"
            f" | {r['final_max_gamma_diff_s'] * 1000:.2f} ms"
            f" | {_fmt(_rate(r, 'unforced'), '.3f')} | {_fmt(_rate(r, 'in_flight'), '.3f')}"
            f" | {_fmt(links['loss_ratio'], '.3f')} | {links['stale']} | {links['used']}"
            f" | {_fmt(r['age_at_use_p50_ms_median'], '.1f')} ms |"
        )
    v = doc["violating"]
    print("\n## Violating schedule ({1,2,3} | {4,5})")
    print(json.dumps(v["refusal"], indent=1))
    s = lk["split"]
    print(
        f"lockstep forced: spread {_ms(s['spread_s'], '.1f')}, final max ∣γi−γj∣ "
        f"{_ms(s['final_max_gamma_diff_s'], '.1f')} (peak {_ms(s['peak_max_gamma_diff_s'], '.1f')}"
        f"), unforced rate {_fmt(_rate(s, 'unforced'), '.4f')}, exact {s['exact_rate_per_s']:.3g}"
    )
    if v.get("sitl") is not None:
        f = v["sitl"]
        r = f["report"]
        print(
            f"SITL forced: exit {f['exit_status']}, verdict before arm {f['verdict_before_arm']}, "
            f"{f['coordination_warnings_in_flight']} coordination warnings in flight "
            f"({f['first_coordination_warning']}); spread {_ms(r['spread_s'], '.1f')}, final "
            f"{_ms(r['final_max_gamma_diff_s'], '.1f')}, "
            f"peak {_ms(r['peak_max_gamma_diff_s'], '.1f')}, "
            f"unforced rate {_fmt(_rate(r, 'unforced'), '.4f')}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="out/bench")
    parser.add_argument("--sitl-repeat", type=int, default=3, help="SITL flights of the paper")
    parser.add_argument("--no-sitl", action="store_true", help="lockstep only")
    parser.add_argument(
        "--sitl",
        nargs="+",
        choices=("paper", "networks", "split"),
        default=("paper", "networks", "split"),
        help="which SITL cases to fly (default all)",
    )
    parser.add_argument(
        "--quick", action="store_true", help="one SITL paper flight and the split one"
    )
    parser.add_argument(
        "--rt-priority", type=int, metavar="N", help="SITL fleets under SCHED_FIFO at N"
    )
    parser.add_argument(
        "--background-load",
        type=int,
        default=0,
        metavar="K",
        help="K busy loops during every SITL flight (default 0)",
    )
    parser.add_argument("--tables", metavar="JSON", help="only print the tables of a mission.json")
    args = parser.parse_args()
    if args.tables:
        print_tables(json.loads(Path(args.tables).read_text(encoding="utf-8")))
        return
    out = Path(args.out)
    runs = out / "mission_runs"
    scen_dir = runs / "scenarios"
    t_start = time.perf_counter()
    load_at_start = os.getloadavg()

    texts: dict[str, str] = {"paper": mc.paper_text(), "a0": mc.uncoordinated(mc.paper_text())}
    for k, emu in EMULATION.items():
        texts[k] = mc.with_emulation(mc.paper_text(), **emu)
    for k, emu in NO_EXTRAPOLATION.items():
        base = mc.with_emulation(mc.paper_text(), **emu) if emu else mc.paper_text()
        texts[k] = mc.with_agent(base, extrapolate_neighbours=False)
    texts["split"] = mc.split_groups(mc.paper_text())[0]
    scenarios: dict[str, Scenario] = {"paper": load_scenario(mc.PAPER)}
    for k, t in texts.items():
        if k != "paper":
            scenarios[k] = mc.write_variant(t, scen_dir, k)

    def path_of(k: str) -> Path:
        return Path(scenarios[k].source) if scenarios[k].source else mc.PAPER

    lockstep: dict[str, Any] = {}
    analyses: dict[str, Analysis] = {}
    for k, sc in scenarios.items():
        a, wall = fly_lockstep(sc, runs / "lockstep" / k)
        analyses[k] = a
        lockstep[k] = {**measure(a), "wall_s": wall}
        print(f"lockstep {k}: spread {lockstep[k]['spread_s']} s ({wall:.1f} s wall)", flush=True)

    sitl_paper: list[dict[str, Any]] = []
    comparisons: list[dict[str, Any]] = []
    sitl_networks: dict[str, Any] = {}
    violating: dict[str, Any] = {"refusal": refusal(path_of("split")), "sitl": None}
    sitl_cases = set() if args.no_sitl else set(args.sitl)
    if args.quick:
        sitl_cases -= {"networks"}
    if sitl_cases:
        repeat = (1 if args.quick else args.sitl_repeat) if "paper" in sitl_cases else 0
        for k in range(repeat):
            with background_load(args.background_load):
                a, wall = fly_sitl_once(mc.PAPER, runs / "sitl" / f"paper-{k}", args.rt_priority)
            sitl_paper.append({**measure(a), "wall_s": wall})
            comparisons.append(sitl_vs_lockstep(a, analyses["paper"]))
            print(f"SITL paper {k}: {comparisons[-1]}", flush=True)
        if "networks" in sitl_cases:
            for k in SITL_NETWORKS:
                with background_load(args.background_load):
                    a, wall = fly_sitl_once(path_of(k), runs / "sitl" / k, args.rt_priority)
                sitl_networks[k] = {**measure(a), "wall_s": wall}
                print(f"SITL {k}: spread {sitl_networks[k]['spread_s']} s", flush=True)
        if "split" in sitl_cases:
            violating["sitl"] = fly_split_forced_sitl(path_of("split"), runs / "sitl" / "split")

    doc = {
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "load_average_at_start": load_at_start,
            "load_average_at_end": os.getloadavg(),
        },
        "wall_s": time.perf_counter() - t_start,
        "sitl_scheduling": scheduling_label(args.rt_priority),
        "sitl_background_load": args.background_load,
        "lockstep": lockstep,
        "sitl_paper": sitl_paper,
        "sitl_vs_lockstep": comparisons,
        "sitl_networks": sitl_networks,
        "violating": violating,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "mission.json").write_text(json.dumps(doc, indent=2), encoding="utf-8")
    print_tables(doc)
    print(f"\nwritten {out / 'mission.json'} ({doc['wall_s']:.0f} s); runs in {runs}/")


if __name__ == "__main__":
    main()
