"""Figures in the paper's style: matplotlib Figure + Agg canvas (no pyplot, so no global figure state).

Campaign: :func:`fig_xz_paths` (figure 13), :func:`fig_time_series` (figure 14), :func:`fig_progress` (|delta| and
closest X over the iterations), :func:`fig_trim` (figure 16); :func:`fig_hover` (figure 8), :func:`fig_track`
(figure 11). :func:`render` writes one as PNG atomically.
"""
from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from bee_common.atomic_io import atomic_write_bytes
from bee_experiments.report.records import (CONTROLLER_LABELS, AttemptTrajectory, by_iteration, error_stats, finite,
                                            iteration_deltas)

BODY_LENGTH_M = 0.013                            # drawn body length in figure 13 (robot-parameters.md)
CONTROLLER_COLORS = {"single_loop": "tab:red", "cascaded": "tab:blue"}
AXES = ("X", "Y", "Z")

_STYLE = {"font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "legend.fontsize": 7, "xtick.labelsize": 7,
          "ytick.labelsize": 7, "axes.spines.top": False, "axes.spines.right": False, "lines.linewidth": 1.0,
          "axes.grid": True, "grid.alpha": 0.3, "grid.linewidth": 0.5, "legend.frameon": False}
_PERCHED, _FAILED = "tab:green", "tab:red"


def render(path: Path, make, *args) -> Path:
    """Build a figure with ``make(*args)`` in the house style and write it as PNG atomically."""
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    with matplotlib.rc_context(_STYLE):
        fig = make(*args)
        FigureCanvasAgg(fig)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=150)
    atomic_write_bytes(str(path), buf.getvalue())
    return path


def _new(w_in: float, h_in: float, nrows: int = 1, ncols: int = 1, **kw):
    from matplotlib.figure import Figure
    fig = Figure(figsize=(w_in, h_in), layout="constrained")
    return fig, fig.subplots(nrows, ncols, squeeze=False, **kw)


def _body_segments(tr: AttemptTrajectory, every_s: float) -> np.ndarray:
    """(m, 2, 2) body-axis segments [bottom (landing gear), top] in (X, Z) m, one per ``every_s`` of flight."""
    t = tr.t_ref_s
    bins = np.floor(np.maximum(t, 0.0) / every_s)
    idx = np.flatnonzero((t >= 0.0) & np.r_[True, np.diff(bins) > 0])
    # body k in the X-Z plane for theta about -J: k = (-sin theta, cos theta)
    k = np.stack([-np.sin(tr.tilt_rad[idx]), np.cos(tr.tilt_rad[idx])], axis=1)
    c = np.stack([tr.x_m[idx], tr.z_m[idx]], axis=1)
    return np.stack([c - 0.5 * BODY_LENGTH_M * k, c + 0.5 * BODY_LENGTH_M * k], axis=1)


def _wall(ax, wall_cm: float, xmax_cm: float) -> None:
    ax.axvspan(wall_cm, xmax_cm, color="0.88", lw=0, zorder=0)
    ax.axvline(wall_cm, color="0.35", lw=1.5, zorder=1)


def fig_xz_paths(attempts, reference, origin, wall_x_m, hover):
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    groups = by_iteration(attempts)
    ncols = min(len(groups), 4)
    nrows = -(-len(groups) // ncols)
    fig, axs = _new(2.2 * ncols + 0.3, 2.0 * nrows + 0.4, nrows, ncols)
    rx = 100 * (reference.position_m[:, 0] + origin[0])
    rz = 100 * (reference.position_m[:, 2] + origin[2])
    xlim = (min(rx.min(), 100 * hover[0]) - 2.0, 100 * wall_x_m + 1.5)
    ylim = (min(rz.min(), 100 * hover[2]) - 6.0, max(rz.max(), 100 * hover[2]) + 4.0)
    for ax, (it, group) in zip(axs.flat, groups):
        _wall(ax, 100 * wall_x_m, xlim[1])
        ax.plot(rx, rz, "k--", lw=0.9, zorder=3)
        ax.plot(100 * hover[0], 100 * hover[2], "k+", ms=6)
        for a in group:
            color = _PERCHED if a.perched else _FAILED
            ax.plot(100 * a.traj.x_m, 100 * a.traj.z_m, color=color, lw=0.7, alpha=0.8)
            seg = 100 * _body_segments(a.traj, 0.04)
            ax.add_collection(LineCollection(seg, colors=color, linewidths=1.8, alpha=0.55))
            ax.plot(seg[:, 0, 0], seg[:, 0, 1], ".", color=color, ms=2.5)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(f"iteration {it}: {sum(a.perched for a in group)}/{len(group)} perched")
        ax.set_xlabel("X [cm]")
        ax.set_ylabel("Z [cm]")
    for ax in list(axs.flat)[len(groups):]:
        ax.set_visible(False)
    axs[0, 0].legend(handles=[Line2D([], [], color="k", ls="--", label="reference"),
                              Line2D([], [], color=_PERCHED, lw=1.5, label="perched"),
                              Line2D([], [], color=_FAILED, lw=1.5, label="not perched")], loc="lower left")
    fig.suptitle("Perching attempts in the I-K plane (body axis every 40 ms, dot = landing gear)", fontsize=8)
    return fig


def _final_iteration(groups) -> int:
    return max(groups, key=lambda g: (sum(a.perched for a in g[1]), g[0]))[0]


def fig_time_series(attempts, reference, origin, wall_x_m):
    import matplotlib
    groups = by_iteration(attempts)
    fig, axs = _new(7.2, 5.0, 3, 2, sharex=True)
    t_ref = reference.t_s
    ref = (100 * (reference.position_m[:, 0] + origin[0]), 100 * (reference.position_m[:, 2] + origin[2]),
           np.degrees(reference.tilt_rad))
    cmap = matplotlib.colormaps["viridis"]
    its = [it for it, _ in groups]
    span = max(1, max(its) - min(its))
    final = _final_iteration(groups)
    for col in range(2):
        for row, name in enumerate(("X [cm]", "Z [cm]", "tilt [deg]")):
            ax = axs[row, col]
            ax.plot(t_ref, ref[row], "k--", lw=1.0, label="reference", zorder=3)
            ax.set_ylabel(name)
            if row == 0:
                ax.axhline(100 * wall_x_m, color="0.35", lw=1.2, label="wall")
            if row == 2:
                ax.axhline(90.0, color="0.6", lw=0.6, ls=":")
        axs[2, col].set_xlabel("reference time [s]")
        axs[0, col].set_xlim(-0.05, float(t_ref[-1]) + 0.25)
    for it, group in groups:
        a = next((a for a in group if a.ilc_accepted), None) or max(
            group, key=lambda a: a.closest_x_m if finite(a.closest_x_m) else -math.inf)
        color = cmap(0.9 * (it - min(its)) / span)
        for row, y in enumerate((100 * a.traj.x_m, 100 * a.traj.z_m, np.degrees(a.traj.tilt_rad))):
            axs[row, 0].plot(a.traj.t_ref_s, y, color=color, lw=1.0, label=f"iteration {it}" if row == 0 else None)
    for a in dict(groups)[final]:
        color, ls = (_PERCHED, "-") if a.perched else (_FAILED, "--")
        for row, y in enumerate((100 * a.traj.x_m, 100 * a.traj.z_m, np.degrees(a.traj.tilt_rad))):
            axs[row, 1].plot(a.traj.t_ref_s, y, color=color, ls=ls, lw=1.0)
    zlo = min(float(ref[1].min()), float(np.min([100 * a.traj.z_m[0] for a in attempts]))) - 10.0
    for col in range(2):
        axs[1, col].set_ylim(bottom=max(axs[1, col].get_ylim()[0], zlo))
    axs[0, 0].set_title("per iteration: the attempt the ILC learned from")
    axs[0, 1].set_title(f"iteration {final}: perched (solid), not perched (dashed)")
    fig.legend(*axs[0, 0].get_legend_handles_labels(), loc="outside lower center", ncol=min(len(groups) + 2, 7))
    return fig


def fig_progress(attempts, reference, origin, wall_x_m):
    fig, axs = _new(5.0, 4.2, 2, 1, sharex=True)
    ax_d, ax_x = axs[:, 0]
    it = np.array([a.iteration for a in attempts], dtype=float)
    jit = np.array([0.06 * (a.attempt - 1) for a in attempts])
    d = np.array([a.delta_norm for a in attempts])
    acc = np.array([a.ilc_accepted for a in attempts])
    fin = np.isfinite(d)
    if fin.any():
        trend = iteration_deltas(attempts)
        ax_d.plot([t for t, _ in trend], [v for _, v in trend], "k-", lw=0.8, label="mean per iteration")
        ax_d.plot(it[fin & acc] + jit[fin & acc], d[fin & acc], "o", color="tab:blue", ms=4, label="accepted update")
        ax_d.plot(it[fin & ~acc] + jit[fin & ~acc], d[fin & ~acc], "o", mfc="none", color="tab:blue", ms=4,
                  label="not used")
        pos = d[fin & (d > 0)]
        if pos.size and pos.max() / pos.min() > 20:
            ax_d.set_yscale("log")
        ax_d.legend(loc="upper right")
    else:
        ax_d.text(0.5, 0.5, "no |delta| computed", transform=ax_d.transAxes, ha="center")
    ax_d.set_ylabel("|delta| (dimensionless)")
    x = np.array([100 * a.closest_x_m for a in attempts])
    per = np.array([a.perched for a in attempts])
    ax_x.axhline(100 * wall_x_m, color="0.35", lw=1.2, label="wall")
    ax_x.axhline(100 * (reference.position_m[-1, 0] + origin[0]), color="k", ls="--", lw=0.8, label="reference end")
    ax_x.plot(it[per] + jit[per], x[per], "*", color=_PERCHED, ms=8, label="perched")
    ax_x.plot(it[~per] + jit[~per], x[~per], "x", color=_FAILED, ms=5, label="not perched")
    ax_x.set_ylabel("closest X [cm]")
    ax_x.set_xlabel("iteration (version of U_d)")
    ax_x.xaxis.get_major_locator().set_params(integer=True)
    ax_x.legend(loc="lower right", ncol=2)
    return fig


def fig_trim(trim_flights):
    fig, axs = _new(6.4, 4.6, 3, 1, sharex=True)
    gap = 0.1 * max(f.duration_s for f in trim_flights) + 1e-3
    t0 = 0.0
    for f in trim_flights:
        t = f.t_s - f.t_s[0] + t0
        t_end = t0 + f.duration_s
        for k, (color, ls) in enumerate((("tab:blue", "-"), ("tab:orange", "--"), ("tab:green", ":"))):
            axs[0, 0].plot([t0, t_end], [100 * f.rms_error_m[k]] * 2, color=color, ls=ls, lw=2.0,
                           label=f"{AXES[k]}" if f is trim_flights[0] else None)
        for row, y in ((1, f.tau_o_x_n_m), (2, f.tau_o_y_n_m)):
            axs[row, 0].plot(t, 1e6 * y, color="k", lw=0.9)
            axs[row, 0].plot(t[0], 1e6 * y[0], "*", color="tab:red", ms=7)
        t0 = t_end + gap
    axs[0, 0].set_ylabel("RMS error [cm]")
    axs[0, 0].set_ylim(bottom=0.0)
    axs[0, 0].legend(loc="upper right", ncol=3)
    axs[1, 0].set_ylabel("roll offset est. [uNm]")
    axs[2, 0].set_ylabel("pitch offset est. [uNm]")
    axs[2, 0].set_xlabel("flight time [s] (flights back to back; gaps = breaks, * = flight start)")
    axs[0, 0].set_title(f"{len(trim_flights)} trimming flights: adaptive torque-offset estimates and RMS error")
    return fig


def _stat_boxes(ax_mean, ax_rms, flights, t_from_s) -> None:
    """Per axis and controller: boxes over flights of the per-flight mean error and RMS error (cm)."""
    ctrls = list(dict.fromkeys(f.controller for f in flights))
    w = 0.7 / len(ctrls)
    for j, c in enumerate(ctrls):
        stats = [error_stats(f.t_s, f.position_m, f.reference_m, t_from_s) for f in flights if f.controller == c]
        color = CONTROLLER_COLORS.get(c, f"C{j + 2}")
        pos = np.arange(3) + (j - (len(ctrls) - 1) / 2) * w
        for ax, key in ((ax_mean, "mean_m"), (ax_rms, "rms_m")):
            data = [[100 * getattr(s, key)[k] for s in stats] for k in range(3)]
            bp = ax.boxplot(data, positions=pos, widths=0.8 * w, patch_artist=True, showfliers=False,
                            medianprops={"color": "k"}, manage_ticks=False)
            for b in bp["boxes"]:
                b.set(facecolor=color, alpha=0.35, edgecolor=color)
            for line in bp["whiskers"] + bp["caps"]:
                line.set(color=color)
            for k in range(3):
                ax.plot([pos[k]] * len(data[k]), data[k], ".", color=color, ms=3)
            ax.plot([], [], "s", color=color, alpha=0.5, label=f"{CONTROLLER_LABELS.get(c, c)} ({len(stats)})")
    for ax, name in ((ax_mean, "mean error [cm]"), (ax_rms, "RMS error [cm]")):
        ax.set_xticks(range(3), AXES)
        ax.set_ylabel(name)
    ax_mean.axhline(0.0, color="0.5", lw=0.6)
    ax_rms.set_ylim(0.0, 1.5 * ax_rms.get_ylim()[1])
    ax_rms.legend(loc="upper center")


def fig_hover(flights, t_from_s):
    from matplotlib.figure import Figure
    fig = Figure(figsize=(6.4, 4.4), layout="constrained")
    m = fig.subplot_mosaic([["mean"] * 3 + ["rms"] * 3, ["X", "X", "Y", "Y", "Z", "Z"]])
    _stat_boxes(m["mean"], m["rms"], flights, t_from_s)
    for k, name in enumerate(AXES):
        ax = m[name]
        for f in flights:
            ax.plot(f.t_s, 100 * (f.position_m[:, k] - f.reference_m[:, k]), lw=0.6, alpha=0.7,
                    color=CONTROLLER_COLORS.get(f.controller, "C2"))
        ax.axvline(t_from_s, color="0.5", ls=":", lw=0.8)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"{name} error [cm]")
    fig.suptitle("Hover: position error per axis (boxes over flights; dotted = start of the RMS window)", fontsize=8)
    return fig


def fig_track(flights, t_from_s):
    from matplotlib.figure import Figure
    fig = Figure(figsize=(7.2, 5.0), layout="constrained")
    m = fig.subplot_mosaic([["X", "mean"], ["X", "mean"], ["Y", "mean"], ["Y", "rms"], ["Z", "rms"], ["Z", "rms"]],
                           width_ratios=[1.6, 1.0])
    ref = flights[0]
    for k, name in enumerate(AXES):
        ax = m[name]
        for j, c in enumerate(dict.fromkeys(f.controller for f in flights)):
            fl = [f for f in flights if f.controller == c]
            color = CONTROLLER_COLORS.get(c, f"C{j + 2}")
            for f in fl:
                ax.plot(f.t_s, 100 * f.position_m[:, k], color=color, lw=0.5, alpha=0.3)
            grid = fl[0].t_s[(fl[0].t_s >= max(f.t_s[0] for f in fl)) & (fl[0].t_s <= min(f.t_s[-1] for f in fl))]
            mean = np.mean([np.interp(grid, f.t_s, f.position_m[:, k]) for f in fl], axis=0)
            ax.plot(grid, 100 * mean, color=color, lw=1.3, label=CONTROLLER_LABELS.get(c, c))
        ax.plot(ref.t_s, 100 * ref.reference_m[:, k], "k--", lw=1.0, label="reference")
        ax.set_ylabel(f"{name} [cm]")
    m["X"].legend(loc="best")
    m["Z"].set_xlabel("time [s]")
    _stat_boxes(m["mean"], m["rms"], flights, t_from_s)
    m["X"].set_title("flights (light) and their mean (solid) vs the reference")
    return fig
