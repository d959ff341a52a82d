"""Figures of planned trajectories (matplotlib, the optional ``plot`` extra).

matplotlib is imported inside the functions, so importing this module (or the package) does
not need it. The figures are drawn with the object-oriented API (``matplotlib.figure.Figure``)
and never touch pyplot's global state.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from tcpf_core.trajectories.separation import SeparationCertificate, certify_fleet_separation
from tcpf_core.trajectories.trajectory import Trajectory

__all__ = ["plot_separation", "plot_trajectories_3d"]


def _common_value(values: np.ndarray) -> float | None:
    """The value if all entries agree to 1 mm, else None."""
    return float(values[0]) if np.ptp(values) < 1e-3 else None


def plot_trajectories_3d(
    trajectories: Mapping[int, Trajectory],
    path: str | Path,
    *,
    title: str = "Planned trajectories",
    samples: int = 400,
) -> Path:
    """3-D view of the trajectories (ENU), start points blue, end points red.

    When all start points share one y (or all end points do), that plane is drawn, as in the
    paper's figure (start plane y = 0, end plane y = 150 m). Writes ``path`` (format from the
    suffix) and returns it.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 6.5), constrained_layout=True)
    ax = fig.add_subplot(projection="3d")
    t_f = next(iter(trajectories.values())).t_f_s
    t = np.linspace(0.0, t_f, samples)
    starts = np.array([tr.position(0.0) for tr in trajectories.values()])
    ends = np.array([tr.position(t_f) for tr in trajectories.values()])
    for vid, tr in trajectories.items():
        p = tr.position(t)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=1.6, label=f"vehicle {vid}")
    ax.scatter(starts[:, 0], starts[:, 1], starts[:, 2], color="tab:blue", s=30, depthshade=False)
    ax.scatter(ends[:, 0], ends[:, 1], ends[:, 2], color="tab:red", s=30, depthshade=False)
    every = np.concatenate([starts, ends])
    lo, hi = every.min(axis=0), every.max(axis=0)
    pad = 0.15 * max(hi[0] - lo[0], hi[2] - lo[2], 1.0)
    xs = np.array([lo[0] - pad, hi[0] + pad])
    zs = np.array([max(lo[2] - pad, 0.0), hi[2] + pad])
    gx, gz = np.meshgrid(xs, zs)
    for pts, color, name in ((starts, "tab:blue", "start"), (ends, "tab:red", "end")):
        y = _common_value(pts[:, 1])
        if y is not None:
            ax.plot_surface(gx, np.full_like(gx, y), gz, color=color, alpha=0.12, linewidth=0)
            ax.text(xs[1], y, zs[1], f"{name} y = {y:g} m", color=color, fontsize=8)
    span = np.maximum(every.max(axis=0) - every.min(axis=0), 1.0)
    ax.set_box_aspect((1.0, float(np.clip(span[1] / max(span[0], span[2]), 1.0, 2.5)), 0.8))
    ax.view_init(elev=22.0, azim=-55.0)
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    ax.set_title(title)
    if len(trajectories) <= 10:
        ax.legend(loc="upper left", fontsize=8)
    out = Path(path)
    fig.savefig(out, dpi=130)
    return out


def plot_separation(
    trajectories: Mapping[int, Trajectory],
    d_safe_m: float,
    path: str | Path,
    *,
    certificates: tuple[SeparationCertificate, ...] | None = None,
    samples: int = 1000,
) -> Path:
    """Distance between every pair versus time, with ``d_safe`` drawn and each pair's
    certified minimum marked (computed here unless ``certificates`` are given).

    Writes ``path`` and returns it.
    """
    from matplotlib.figure import Figure

    if certificates is None:
        certificates = certify_fleet_separation(trajectories, d_safe_m)
    by_pair = {c.vehicles: c for c in certificates}
    fig = Figure(figsize=(8.0, 4.8), constrained_layout=True)
    ax = fig.add_subplot()
    t_f = next(iter(trajectories.values())).t_f_s
    t = np.linspace(0.0, t_f, samples)
    pos = {vid: tr.position(t) for vid, tr in trajectories.items()}
    for i, j in itertools.combinations(trajectories, 2):
        dist = np.linalg.norm(pos[i] - pos[j], axis=1)
        (line,) = ax.plot(t, dist, lw=1.2, label=f"{i}–{j}")
        c = by_pair.get((i, j))
        if c is not None:
            ax.plot([c.t_min_s], [c.lower_m], "v", color=line.get_color(), ms=5)
    ax.axhline(d_safe_m, color="k", ls="--", lw=1.2, label=f"d_safe = {d_safe_m:g} m")
    ax.set_xlabel("t_d (s)")
    ax.set_ylabel("separation (m)")
    ax.set_xlim(0.0, t_f)
    ax.set_ylim(bottom=0.0)
    ax.set_title("Pairwise separation (▼ certified minimum)")
    n_pairs = len(trajectories) * (len(trajectories) - 1) // 2
    if n_pairs <= 45:
        ax.legend(ncol=max(1, n_pairs // 12 + 1), fontsize=7, loc="upper right")
    out = Path(path)
    fig.savefig(out, dpi=130)
    return out
