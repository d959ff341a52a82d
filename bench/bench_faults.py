"""Faults and bad input in SITL: recovery times, drop counts, the mission's outcome.

Run ``.venv/bin/python -m bench.bench_faults [--repeat N]``; writes ``out/bench/faults.json``
and prints the tables of ``docs/benchmarks.md`` § Faults and bad input.

It flies the very flights the integration tests check (``tests/integration/test_sitl_faults.py``
and ``test_sitl_bad_input.py``: the same functions, imported from there), one fleet at a time,
and measures from their records, the agents' flight logs and summaries and the simulators'
counters. The faults overlap in one flight (the link of vehicle 2 cut from 5 s to 7 s,
vehicle 4's simulator killed at 6 s, the GCS at 9 s):

* **vehicle process killed** (SIGKILL of vehicle 4's simulator at mission time 6 s): time until
  its agent declares the MAVLink link lost (its flight log) and sends its WARNING event; whether
  its neighbours drop it as stale; the arrival spread of the others;
* **GCS killed** (SIGKILL of ``tcpf-gcs mission run`` at 9 s): the fleet's arrival spread;
  time from starting a new ``tcpf-gcs monitor`` to its first refresh and to the first refresh
  that shows every vehicle with its γ; wall time of a ``tcpf-gcs status``;
* **MAVLink link loss** (the test's relay drops everything between agent 2 and its vehicle for
  2 s from 5 s): time to the agent's loss detection, to the vehicle's failsafe hold, from the
  link's return to the agent's link OK, to OFFBOARD accepted again, to ‖e_PF‖ < 1 m; the
  largest ‖e_PF‖ and commanded acceleration; setpoints the vehicles refused; arrival delay;
* **bad input**: forgeries and fuzzed datagrams sent, and what the receivers counted.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tests" / "integration")]

from test_sitl_bad_input import (  # noqa: E402  (the flights live with their tests)
    COMMANDED,
    FUZZED_VEHICLE,
    SOURCE,
    BadInputFlight,
    fly_bad_input,
)
from test_sitl_faults import (  # noqa: E402
    DEAD_VEHICLE,
    RELAYED,
    FaultFlight,
    FlightRecord,
    fly_faults,
)

from tcpf_core.transport.wire import DropReason  # noqa: E402

_NAN = float("nan")


def _first(rows: list[dict[str, str]], after_s: float, pred: Any) -> float:
    """Mission time of the first row after ``after_s`` for which ``pred(row)``; NaN if none."""
    for r in rows:
        t = float(r["t_mission_s"])
        if t > after_s and pred(r):
            return t
    return _NAN


def _arrivals(f: FlightRecord) -> dict[int, float]:
    return {v: f.summary(v)["arrival_mission_s"] for v in range(1, 6)}


def _spread(ts: list[float]) -> float:
    return max(ts) - min(ts) if all(t is not None for t in ts) else _NAN


def _sim_counters(f: FlightRecord, vid: int) -> dict[str, int]:
    log = (f.run_dir / "processes" / f"vehicle_{vid}_simulator.log").read_text()
    lines = [x for x in log.splitlines() if x.startswith("tcpf-sim-vehicle stats ")]
    return json.loads(lines[-1].split(" ", 2)[2])["counters"] if lines else {}


def _lateness_p99_ms(f: FlightRecord) -> float:
    return max(f.summary(v)["loop"]["lateness_p99_ms"] for v in range(1, 6))


def measure_gcs_faults(f: FaultFlight) -> dict[str, Any]:
    kill = f.at("kill_vehicle")
    rows = f.rows(DEAD_VEHICLE)
    lost = _first(rows, kill, lambda r: r["link_ok"] == "0")
    event = min(
        (t for t, text in f.events(DEAD_VEHICLE) if "MAVLink link lost" in text and t > kill),
        default=_NAN,
    )
    listeners = [v for v in range(1, 6) if str(DEAD_VEHICLE) in f.summary(v)["links"]]
    stale = {v: f.summary(v)["links"][str(DEAD_VEHICLE)]["stale"] for v in listeners}
    arrivals = _arrivals(f)
    others = [arrivals[v] for v in arrivals if v != DEAD_VEHICLE]
    start = f.marks_ns["monitor_start"]
    lines = [(t - start) / 1e9 for t, _ in f.monitor]
    full = [
        (t - start) / 1e9
        for t, doc in f.monitor
        if len(doc["vehicles"]) == 5
        and all(v["alive"] and v["gamma"] is not None for v in doc["vehicles"])
    ]
    return {
        "vehicle_kill_to_agent_link_lost_s": lost - kill,
        "vehicle_kill_to_agent_event_s": event - kill,
        "neighbours_stale_counts": stale,
        "others_arrival_spread_s": _spread(others),
        "others_arrival_mean_s": statistics.fmean(others),
        "gcs_returncode": f.gcs_returncode,
        "monitor_start_to_first_refresh_s": lines[0] if lines else _NAN,
        "monitor_start_to_every_vehicle_s": full[0] if full else _NAN,
        "status_wall_s": (f.marks_ns["status_end"] - f.marks_ns["status_start"]) / 1e9,
        "status_vehicles": len(f.status.get("vehicles", [])),
        "loop_lateness_p99_ms": _lateness_p99_ms(f),
    }


def measure_link_loss(f: FaultFlight) -> dict[str, Any]:
    cut, resume = f.marks_ns["cut"], f.marks_ns["resume"]
    cut_s, resume_s = f.at("cut"), f.at("resume")
    rows = f.rows(RELAYED)
    lost = _first(rows, cut_s, lambda r: r["link_ok"] == "0")
    back = _first(rows, resume_s, lambda r: r["link_ok"] == "1")
    hold = min((t for t, text in f.texts if t >= cut and "no offboard signal" in text), default=0)
    ack = min((t for t, r in f.set_mode_acks if t >= resume and r == 0), default=0)
    # Back on its path for good: the first row after which ‖e_PF‖ stays below 1 m.
    off = [float(r["t_mission_s"]) for r in rows if not float(r["e_pf_m"]) < 1.0]
    on_path = _first(rows, max([resume_s, *off]), lambda r: True)

    def accel(r: dict[str, str]) -> float:
        cols = ("sp_acc_n_m_s2", "sp_acc_e_m_s2", "sp_acc_d_m_s2")
        values = [float(r[k]) for k in cols]
        return max(abs(x) for x in values) if all(x == x for x in values) else 0.0

    e_max = max((float(r["e_pf_m"]) for r in rows if r["e_pf_m"] != "nan"), default=_NAN)
    refused = {v: _sim_counters(f, v).get("invalid_setpoint", 0) for v in range(1, 6)}
    return {
        "cut_to_agent_link_lost_s": lost - cut_s,
        "cut_to_vehicle_failsafe_hold_s": (hold - cut) / 1e9 if hold else _NAN,
        "resume_to_agent_link_ok_s": back - resume_s,
        "resume_to_offboard_accepted_s": (ack - resume) / 1e9 if ack else _NAN,
        "resume_to_on_path_1m_s": on_path - resume_s,
        "arrival_of_relayed_s": f.summary(RELAYED)["arrival_mission_s"],
        "relayed_e_pf_max_m": e_max,
        "max_commanded_accel_m_s2": {
            v: max((accel(r) for r in f.rows(v) if r["phase"] == "RUNNING"), default=_NAN)
            for v in range(1, 6)
        },
        "setpoints_refused_by_vehicles": refused,
        "relay_dropped_datagrams": f.relay_dropped,
        "loop_lateness_p99_ms": _lateness_p99_ms(f),
    }


def measure_bad_input(f: BadInputFlight) -> dict[str, Any]:
    reasons = [r.value for r in DropReason]
    counted = {v: {k: f.summary(v)["transport"][k] for k in reasons} for v in range(1, 6)}
    mav = f.summary(COMMANDED)["mavlink"]
    sim = _sim_counters(f, FUZZED_VEHICLE)
    mav_keys = ("malformed", "truncated", "bad_crc", "unknown_message", "foreign_system")
    sim_keys = ("malformed", "truncated", "bad_crc", "unknown_message", "wrong_target")
    arrivals = _arrivals(f)
    return {
        "zenoh_sent_to_source_key": f.zenoh_sent,
        "uplink_forgeries_sent": f.uplink_sent,
        "zenoh_counted_by_agent": counted,
        "command_replies": f.command_replies,
        "agent_fuzz_sent": f.agent_fuzz_sent,
        "agent_fuzz_counted": {k: mav[k] for k in mav_keys},
        "vehicle_fuzz_sent_per_port": f.vehicle_fuzz_sent,
        "vehicle_fuzz_counted": {k: sim.get(k, 0) for k in sim_keys},
        "arrival_spread_s": _spread(list(arrivals.values())),
        "arrival_mean_s": statistics.fmean(arrivals.values()),
        "loop_lateness_p99_ms": _lateness_p99_ms(f),
    }


def _range(runs: list[dict[str, Any]], key: str, fmt: str = ".2f") -> str:
    values = [r[key] for r in runs if r[key] == r[key]]
    if not values:
        return "—"
    if len(values) == 1 or min(values) == max(values):
        return format(values[0], fmt)
    lo, hi = format(min(values), fmt), format(max(values), fmt)
    return f"{format(statistics.median(values), fmt)} ({lo}–{hi})"


def print_tables(doc: dict[str, Any]) -> None:
    g, k, b = doc["gcs_faults"], doc["link_loss"], doc["bad_input"]
    print("| fault | measured | |")
    print("|---|---|---|")
    rows = [
        (
            g,
            "vehicle_kill_to_agent_link_lost_s",
            "vehicle 4's simulator killed → its agent declares the link lost",
        ),
        (g, "vehicle_kill_to_agent_event_s", "… → its agent's WARNING event sent"),
        (g, "others_arrival_spread_s", "arrival spread of the 4 others (all three faults)"),
        (g, "others_arrival_mean_s", "mean arrival of the 4 others"),
        (g, "monitor_start_to_first_refresh_s", "new `tcpf-gcs monitor` started → first refresh"),
        (g, "monitor_start_to_every_vehicle_s", "… → first refresh with every vehicle and its γ"),
        (g, "status_wall_s", "`tcpf-gcs status --json`, wall time"),
        (k, "cut_to_agent_link_lost_s", "link cut → agent declares the link lost"),
        (k, "cut_to_vehicle_failsafe_hold_s", "link cut → vehicle's failsafe hold (AUTO.LOITER)"),
        (k, "resume_to_agent_link_ok_s", "link restored → agent's link OK"),
        (k, "resume_to_offboard_accepted_s", "link restored → OFFBOARD accepted again"),
        (k, "resume_to_on_path_1m_s", "link restored → ‖e_PF‖ < 1 m for good"),
        (k, "relayed_e_pf_max_m", "largest ‖e_PF‖ of the relayed vehicle (m)"),
        (b, "arrival_spread_s", "arrival spread under bad input"),
        (b, "arrival_mean_s", "mean arrival under bad input (the fault-free reference)"),
    ]
    for section, key, label in rows:
        print(f"| {label} | {_range(section, key, '.3f')} | |")
    last_k = k[-1]
    print(f"| setpoints refused by the vehicles | {last_k['setpoints_refused_by_vehicles']} | |")
    accel = {v: round(a) for v, a in last_k["max_commanded_accel_m_s2"].items()}
    print(f"| largest commanded acceleration, m/s² | {accel} | |")
    print()
    last = b[-1]
    print("| bad input | sent | counted |")
    print("|---|---|---|")
    sent = last["zenoh_sent_to_source_key"]
    per = last["zenoh_counted_by_agent"]
    listeners = [v for v in per if sum(per[v].values()) and int(v) != COMMANDED]
    for reason, n in sorted(sent.items()):
        got = ", ".join(f"agent {v}: {per[v][reason]}" for v in listeners)
        print(f"| Zenoh `{SOURCE}/coord` {reason} | {n} | {got} |")
    up = per[COMMANDED]["spoofed_sender"] - 1  # one of them is the forged command
    print(
        f"| forged uplink LAND for vehicle {COMMANDED} (sender 3) | "
        f"{last['uplink_forgeries_sent']} | agent {COMMANDED}: spoofed_sender {up} |"
    )
    for what, (status, _msg) in last["command_replies"].items():
        print(f"| command: {what} | 1 | {status} |")
    print(
        f"| MAVLink to agent {COMMANDED}: {last['agent_fuzz_sent']} | "
        f"{sum(last['agent_fuzz_sent'].values())} | {last['agent_fuzz_counted']} |"
    )
    per_port = last["vehicle_fuzz_sent_per_port"]
    print(
        f"| MAVLink to vehicle {FUZZED_VEHICLE}, each of its 2 ports: {per_port} | "
        f"{2 * sum(per_port.values())} | {last['vehicle_fuzz_counted']} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=1, help="flights of each kind")
    parser.add_argument("--out", default="out/bench")
    args = parser.parse_args()
    os.chdir(ROOT)  # the flights name the scenario relative to the repository
    out = Path(args.out)
    runs = out / "faults_runs"
    doc: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "platform": platform.platform(),
            "load_before": os.getloadavg(),
        },
        "gcs_faults": [],
        "link_loss": [],
        "bad_input": [],
    }
    for k in range(args.repeat):
        faults = fly_faults(runs / f"faults{k}")
        doc["gcs_faults"].append(measure_gcs_faults(faults))
        doc["link_loss"].append(measure_link_loss(faults))
        doc["bad_input"].append(measure_bad_input(fly_bad_input(runs / f"bad{k}")))
    doc["machine"]["load_after"] = os.getloadavg()
    out.mkdir(parents=True, exist_ok=True)
    (out / "faults.json").write_text(json.dumps(doc, indent=2, default=str), encoding="utf-8")
    print(f"{doc['date']}, load {doc['machine']['load_before']} → {doc['machine']['load_after']}")
    print_tables(doc)


if __name__ == "__main__":
    main()
