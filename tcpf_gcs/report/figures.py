"""The report's figures, in the style of the paper's (matplotlib, the optional ``plot`` extra).

matplotlib is imported inside the functions only; every figure is a ``matplotlib.figure.Figure``
rendered by the Agg canvas (no pyplot, no global state), written as one PNG per figure.
Every vehicle keeps its colour across figures (:func:`vehicle_colours`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tcpf_core.topology import Digraph, Schedule
from tcpf_core.trajectories import FleetTrajectories
from tcpf_gcs.report.rundir import RunData
from tcpf_gcs.report.series import FleetSeries, mission_rows
from tcpf_gcs.report.summary import RunSummary

__all__ = [
    "FIGURE_NAMES",
    "distinct_graphs",
    "plot_comparison",
    "plot_e_pf",
    "plot_gamma_differences",
    "plot_gamma_dot",
    "plot_paths_3d",
    "plot_topologies",
    "plot_xi_tc",
    "vehicle_colours",
    "write_figures",
]

FIGURE_NAMES: tuple[str, ...] = (
    "paths_3d",
    "topologies",
    "gamma_differences",
    "gamma_dot",
    "e_pf",
    "xi_tc",
)
"""The figures of a single-run report, in order (``<name>.png``)."""

_DPI = 130
_MAX_TOPOLOGY_PANELS = 24
_MAX_LEGEND = 12


def vehicle_colours(vehicle_ids: Sequence[int]) -> dict[int, Any]:
    """A fixed colour per vehicle (tab10 up to 10 vehicles, tab20 up to 20, then viridis)."""
    from matplotlib import colormaps

    n = len(vehicle_ids)
    if n <= 10:
        cmap, pick = colormaps["tab10"], list(range(n))
        return {v: cmap(k) for v, k in zip(vehicle_ids, pick, strict=True)}
    if n <= 20:
        cmap = colormaps["tab20"]
        return {v: cmap(k) for k, v in enumerate(vehicle_ids)}
    cmap = colormaps["viridis"]
    return {v: cmap(k / max(n - 1, 1)) for k, v in enumerate(vehicle_ids)}


def _figure(size: tuple[float, float]) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, constrained_layout=True)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Any, path: str | Path) -> Path:
    out = Path(path)
    fig.savefig(out, dpi=_DPI)
    return out


def _mark_events(ax: Any, summary: RunSummary | None) -> None:
    """Pace changes (grey dash-dot) and the last arrival (grey dotted)."""
    if summary is None:
        return
    for k, t in enumerate(summary.coordination.pace_changes_s):
        ax.axvline(t, color="0.5", ls="-.", lw=0.8, label="γ̇_d change" if k == 0 else None)
    if summary.arrival.last_s is not None:
        ax.axvline(summary.arrival.last_s, color="0.5", ls=":", lw=0.8, label="last arrival")


def _legend(ax: Any, entries: int, **kw: Any) -> None:
    if entries <= _MAX_LEGEND:
        ax.legend(fontsize=8, **kw)


# ------------------------------------------------------------------------------------ (1) paths


def _common_value(values: np.ndarray) -> float | None:
    """The value if all entries agree to 1 mm, else None (as in trajectories.plots)."""
    return float(values[0]) if np.ptp(values) < 1e-3 else None


def plot_paths_3d(run: RunData, path: str | Path, *, samples: int = 400) -> Path:
    """(1) Planned (solid) and flown (dotted) paths in 3-D ENU, start points blue, end points
    red; the planes through the start points and through the end points are drawn when the
    points share a y (the paper's y = 0 and y = 150 m)."""
    from matplotlib.ticker import MaxNLocator

    sc = run.scenario
    ids = run.vehicle_ids
    colours = vehicle_colours(ids)
    fleet = FleetTrajectories.from_scenario_configs(sc.trajectories, sc.mission.t_f_s)
    t = np.linspace(0.0, fleet.t_f_s, samples)
    planned = {v: fleet[v].position(t) for v in ids}
    flown = {v: run.logs[v].p_enu_m[mission_rows(run.logs[v])] for v in ids}
    fig = _figure((8.5, 6.8))
    ax = fig.add_subplot(projection="3d")
    for v in ids:
        p, q = planned[v], flown[v]
        ax.plot(
            p[:, 0], p[:, 1], p[:, 2], color=colours[v], lw=1.2, alpha=0.6, label=f"vehicle {v}"
        )
        ax.plot(q[:, 0], q[:, 1], q[:, 2], color=colours[v], lw=2.2, ls=":")
    starts = np.array([planned[v][0] for v in ids])
    ends = np.array([planned[v][-1] for v in ids])
    ax.scatter(*starts.T, color="tab:blue", s=28, depthshade=False, label="start")
    ax.scatter(*ends.T, color="tab:red", s=28, depthshade=False, label="end")
    every = np.concatenate([starts, ends, *(q for q in flown.values() if q.size)])
    every = every[np.isfinite(every).all(axis=1)]
    lo, hi = every.min(axis=0), every.max(axis=0)
    pad = 0.15 * max(hi[0] - lo[0], hi[2] - lo[2], 1.0)
    xs = np.array([lo[0] - pad, hi[0] + pad])
    zs = np.array([max(lo[2] - pad, 0.0), hi[2] + pad])
    gx, gz = np.meshgrid(xs, zs)
    for pts, colour, name in ((starts, "tab:blue", "start"), (ends, "tab:red", "end")):
        y = _common_value(pts[:, 1])
        if y is not None:
            ax.plot_surface(gx, np.full_like(gx, y), gz, color=colour, alpha=0.12, linewidth=0)
            ax.text(xs[1], y, zs[1], f"{name} plane y = {y:g} m", color=colour, fontsize=8)
    span = np.maximum(hi - lo, 1.0)
    ax.set_box_aspect((1.0, float(np.clip(span[1] / max(span[0], span[2]), 1.0, 2.5)), 0.8))
    ax.view_init(elev=22.0, azim=-55.0)
    ax.xaxis.set_major_locator(MaxNLocator(5))
    ax.zaxis.set_major_locator(MaxNLocator(5))
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    ax.set_title("Planned (solid) and flown (dotted) paths")
    _legend(ax, len(ids) + 2, loc="upper left")
    return _save(fig, path)


# ------------------------------------------------------------------------------------ (2) graphs


def distinct_graphs(schedule: Schedule) -> list[tuple[Digraph, str]]:
    """The schedule's distinct digraphs (slots and tail), in order of first appearance, each
    with a caption: its name and how long it is held (per slot; ×k if it recurs)."""
    seen: dict[frozenset, tuple[Digraph, list[float]]] = {}
    order: list[frozenset] = []
    for s in schedule.slots:
        key = s.graph.edges
        if key not in seen:
            seen[key] = (s.graph, [])
            order.append(key)
        seen[key][1].append(float(s.duration_s))
    out = []
    for k, key in enumerate(order):
        g, durations = seen[key]
        name = g.name if g.name and not g.name.startswith("slot") else f"D{k + 1}"
        if len(set(durations)) == 1:
            held = f"{durations[0]:g} s" + (f" ×{len(durations)}" if len(durations) > 1 else "")
        else:
            held = " + ".join(f"{d:g}" for d in durations) + " s"
        out.append((g, f"{name}: {held}"))
    if schedule.tail is not None:
        out.append((schedule.tail, f"tail: after {float(schedule.period_s):g} s"))
    return out


def plot_topologies(schedule: Schedule, path: str | Path) -> Path:
    """(2) The distinct slot graphs of the schedule (D1–D3 for the paper): vehicles on a
    circle, an arrow j → i for each edge (i, j) — the direction information flows."""
    graphs = distinct_graphs(schedule)
    shown = graphs[:_MAX_TOPOLOGY_PANELS]
    cols = min(len(shown), 4)
    rows = math.ceil(len(shown) / cols)
    fig = _figure((3.2 * cols, 3.3 * rows + 0.4))
    ids = schedule.vehicle_ids
    n = len(ids)
    angle = np.pi / 2 + 2 * np.pi * np.arange(n) / n
    xy = {v: (math.cos(a), math.sin(a)) for v, a in zip(ids, angle, strict=True)}
    colours = vehicle_colours(ids)
    node_pts = 11 if n <= 10 else 7
    for k, (g, caption) in enumerate(shown):
        ax = fig.add_subplot(rows, cols, k + 1)
        for i, j in sorted(g.edges):
            rad = 0.15 if (j, i) in g.edges else 0.0
            ax.annotate(
                "",
                xy=xy[i],
                xytext=xy[j],
                arrowprops={
                    "arrowstyle": "-|>",
                    "color": "0.2",
                    "lw": 1.2,
                    "shrinkA": node_pts,
                    "shrinkB": node_pts,
                    "mutation_scale": 12,
                    "connectionstyle": f"arc3,rad={rad}",
                },
            )
        for v in ids:
            x, y = xy[v]
            ax.scatter([x], [y], s=(2 * node_pts) ** 2, color=colours[v], zorder=3, ec="k")
            ax.text(
                x,
                y,
                str(v),
                ha="center",
                va="center",
                fontsize=9 if n <= 10 else 6,
                zorder=4,
                color="white",
                fontweight="bold",
            )
        ax.set_title(caption, fontsize=10)
        ax.set_xlim(-1.35, 1.35)
        ax.set_ylim(-1.35, 1.35)
        ax.set_aspect("equal")
        ax.axis("off")
    more = len(graphs) - len(shown)
    title = "Link schedule: arrow j → i means i receives from j"
    if more > 0:
        title += f" (first {len(shown)} of {len(graphs)} graphs)"
    fig.suptitle(title, fontsize=11)
    return _save(fig, path)


# ------------------------------------------------------------------------------------ (3)-(5)


def plot_gamma_differences(
    series: FleetSeries, path: str | Path, summary: RunSummary | None = None
) -> Path:
    """(3) γ_i − γ_j for every pair i < j versus mission time."""
    fig = _figure((8.0, 4.6))
    ax = fig.add_subplot()
    ids = series.vehicle_ids
    pairs = list(itertools.combinations(range(len(ids)), 2))
    for a, b in pairs:
        ax.plot(
            series.t_s,
            series.gamma_s[a] - series.gamma_s[b],
            lw=1.0,
            label=f"γ{ids[a]} − γ{ids[b]}",
        )
    _mark_events(ax, summary)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("mission time t (s)")
    ax.set_ylabel("γ_i − γ_j (s)")
    ax.set_xlim(series.t_s[0], series.t_s[-1])
    ax.set_title("Coordination errors γ_i − γ_j (i < j)")
    ax.grid(alpha=0.3)
    if len(pairs) <= 15:
        ax.legend(fontsize=7, ncol=3 if len(pairs) > 5 else 1, loc="upper right")
    return _save(fig, path)


def plot_gamma_dot(
    series: FleetSeries, path: str | Path, summary: RunSummary | None = None
) -> Path:
    """(4) γ̇_i of every vehicle and the desired pace γ̇_d versus mission time."""
    fig = _figure((8.0, 4.6))
    ax = fig.add_subplot()
    colours = vehicle_colours(series.vehicle_ids)
    for k, v in enumerate(series.vehicle_ids):
        ax.plot(series.t_s, series.gamma_dot[k], color=colours[v], lw=1.1, label=f"γ̇{v}")
    ax.plot(series.t_s, series.gamma_dot_d[0], color="k", ls="--", lw=1.4, label="γ̇_d")
    _mark_events(ax, summary)
    ax.set_xlabel("mission time t (s)")
    ax.set_ylabel("γ̇ (s/s)")
    ax.set_xlim(series.t_s[0], series.t_s[-1])
    ax.set_title("Virtual-time rates γ̇_i and the desired pace γ̇_d")
    ax.grid(alpha=0.3)
    _legend(ax, len(series.vehicle_ids) + 1, loc="best")
    return _save(fig, path)


def plot_e_pf(run: RunData, path: str | Path, summary: RunSummary | None = None) -> Path:
    """(5) ‖e_PF,i‖ = ‖p_i − p_d,i(γ_i)‖ versus mission time (each vehicle's mission rows)."""
    fig = _figure((8.0, 4.6))
    ax = fig.add_subplot()
    colours = vehicle_colours(run.vehicle_ids)
    t_end = 0.0
    for v in run.vehicle_ids:
        log = run.logs[v]
        m = mission_rows(log)
        ax.plot(log.t_mission_s[m], log.e_pf_m[m], color=colours[v], lw=1.1, label=f"vehicle {v}")
        if m.any():
            t_end = max(t_end, float(log.t_mission_s[m][-1]))
    _mark_events(ax, summary)
    ax.set_xlabel("mission time t (s)")
    ax.set_ylabel("‖e_PF‖ (m)")
    ax.set_xlim(0.0, t_end or 1.0)
    ax.set_ylim(bottom=0.0)
    ax.set_title("Path-following errors ‖e_PF,i‖")
    ax.grid(alpha=0.3)
    _legend(ax, len(run.vehicle_ids), loc="upper right")
    return _save(fig, path)


# ------------------------------------------------------------------------------------ (6) ξ_TC


def plot_xi_tc(series: FleetSeries, summary: RunSummary, path: str | Path) -> Path:
    """(6) ‖ξ_TC‖ on a log scale with the fitted decay windows, the exact-rate slope drawn
    from the start of each window, and the paper's guaranteed λ_TC for scale."""
    fig = _figure((8.0, 4.8))
    ax = fig.add_subplot()
    t, xi = series.t_s, series.xi_tc_norm
    pos = xi > 0
    ax.semilogy(t[pos], xi[pos], color="k", lw=1.1, label="‖ξ_TC‖")
    exact = summary.expected.exact_rate_per_s
    c = summary.coordination
    styles = {"in flight": "tab:orange", "unforced": "tab:green"}
    exact_label = f"exact rate {exact:.3g} 1/s (slope from each window's start)"
    for fit in (c.decay_in_flight, c.decay_unforced):
        if fit is None:
            continue
        colour = styles[fit.window]
        ax.axvspan(fit.t_start_s, fit.t_end_s, color=colour, alpha=0.12)
        tt = np.array([fit.t_start_s, fit.t_end_s])
        fitted = fit.xi_start * np.exp(-fit.rate_per_s * (tt - tt[0]))
        label = f"fit, {fit.window}: {fit.rate_per_s:.3g} 1/s"
        ax.semilogy(tt, fitted, color=colour, lw=2.0, label=label)
        if math.isfinite(exact):
            slope = fit.xi_start * np.exp(-exact * (tt - tt[0]))
            ax.semilogy(tt, slope, color="tab:blue", lw=1.2, ls="--", label=exact_label)
            exact_label = None
    lam = summary.expected.lambda_tc_paper_per_s
    if lam is not None and c.decay_in_flight is not None:
        fit = c.decay_in_flight
        tt = np.array([fit.t_start_s, t[-1]])
        ax.semilogy(
            tt,
            fit.xi_start * np.exp(-lam * (tt - tt[0])),
            color="tab:red",
            lw=1.0,
            ls=":",
            label=f"paper's λ_TC = {lam:.2g} 1/s",
        )
    _mark_events(ax, summary)
    # ξ_TC(0) is often exactly 0 and the first ticks ~1e-17: keep six decades below the peak.
    peak = float(np.nanmax(xi)) if pos.any() else 1.0
    floor = float(np.nanmin(xi[pos])) if pos.any() else peak
    ax.set_ylim(max(floor / 2.0, peak * 1e-6), peak * 3.0)
    ax.set_xlabel("mission time t (s)")
    ax.set_ylabel("‖ξ_TC‖ = ‖[Qγ; γ̇ − γ̇_d 1]‖")
    ax.set_xlim(t[0], t[-1])
    ax.set_title("Coordination error ‖ξ_TC‖ and its decay")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="lower left")
    return _save(fig, path)


# ------------------------------------------------------------------------------------ (7) compare


def plot_comparison(
    series: tuple[FleetSeries, FleetSeries],
    summaries: tuple[RunSummary, RunSummary],
    labels: tuple[str, str],
    rows: Sequence[Sequence[str]],
    path: str | Path,
) -> Path:
    """(7) Two runs overlaid (A solid, B dashed): max|γ_i − γ_j|, ‖ξ_TC‖, max_i‖e_PF,i‖ and
    max_i|γ̇_i − γ̇_d| versus mission time, and the table of differences ``rows`` (first row:
    the header)."""
    fig = _figure((12.0, 8.0 + 0.22 * len(rows)))
    grid = fig.add_gridspec(3, 2, height_ratios=[1.0, 1.0, 0.12 * len(rows) + 0.3])
    panels = [
        ("max |γ_i − γ_j| (s)", lambda s: s.coordination_error_s, True),
        ("‖ξ_TC‖", lambda s: s.xi_tc_norm, True),
        ("max_i ‖e_PF,i‖ (m)", lambda s: np.nanmax(s.e_pf_m, axis=0), False),
        ("max_i |γ̇_i − γ̇_d| (s/s)", lambda s: s.gamma_dot_error, True),
    ]
    for k, (ylabel, f, log) in enumerate(panels):
        ax = fig.add_subplot(grid[k // 2, k % 2])
        peak = 0.0
        for s, summ, label, ls in zip(series, summaries, labels, ("-", "--"), strict=True):
            y = f(s)
            if log:
                keep = y > 0
                ax.semilogy(s.t_s[keep], y[keep], ls=ls, lw=1.2, label=label)
                peak = max(peak, float(np.nanmax(y)) if keep.any() else 0.0)
            else:
                ax.plot(s.t_s, y, ls=ls, lw=1.2, label=label)
            if summ.arrival.last_s is not None:
                ax.axvline(summ.arrival.last_s, color="0.5", ls=":" if ls == "-" else "--", lw=0.8)
        if log and peak > 0:
            ax.set_ylim(bottom=peak * 1e-6)
        ax.set_xlabel("mission time t (s)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    ax = fig.add_subplot(grid[2, :])
    ax.axis("off")
    table = ax.table(
        cellText=[list(r) for r in rows[1:]], colLabels=list(rows[0]), loc="center", cellLoc="right"
    )
    table.auto_set_font_size(False)
    table.set_fontsize(8)
    table.auto_set_column_width(col=list(range(len(rows[0]))))
    table.scale(1.0, 1.2)
    fig.suptitle(f"{labels[0]} (solid) vs {labels[1]} (dashed); Δ = B − A", fontsize=11)
    return _save(fig, path)


# ------------------------------------------------------------------------------------ all


def write_figures(
    run: RunData, series: FleetSeries, summary: RunSummary, out_dir: str | Path
) -> dict[str, Path]:
    """Write the six figures of a single-run report into ``out_dir``; returns name → path."""
    out = Path(out_dir)
    return {
        "paths_3d": plot_paths_3d(run, out / "paths_3d.png"),
        "topologies": plot_topologies(run.scenario.schedule, out / "topologies.png"),
        "gamma_differences": plot_gamma_differences(series, out / "gamma_differences.png", summary),
        "gamma_dot": plot_gamma_dot(series, out / "gamma_dot.png", summary),
        "e_pf": plot_e_pf(run, out / "e_pf.png", summary),
        "xi_tc": plot_xi_tc(series, summary, out / "xi_tc.png"),
    }
