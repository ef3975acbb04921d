"""Every figure polyplan draws. Nothing else imports matplotlib.

Functions return a matplotlib ``Figure``; :func:`to_png` renders it to bytes, so that
only the pipeline layer writes files.
"""

from __future__ import annotations

import io
import sys

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .geometry.decompose import Decomposition  # noqa: E402
from .geometry.polygon import Environment  # noqa: E402
from .planning import Plan  # noqa: E402

_CELL = "#dbe9f6"
_CYCLE = "#fde0b2"
_GOAL = "#cdebc5"


def to_png(fig: Figure, dpi: int = 130) -> bytes:
    """The figure as PNG bytes. A figure matplotlib cannot render (e.g. "image size too
    large" for extreme coordinates) never fails the run: a one-line warning on stderr and
    a small placeholder image instead."""
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    except Exception as err:  # noqa: BLE001 - ValueError, TypeError, ... : never fail the run
        plt.close(fig)
        title = fig.axes[0].get_title() if fig.axes else "figure"
        print(f"warning: figure '{title}' skipped: {' '.join(str(err).split())[:120]}",
              file=sys.stderr)
        fig, ax = plt.subplots(figsize=(3, 1))
        ax.axis("off")
        ax.text(0.5, 0.5, "figure skipped (see the run's warnings)", ha="center", va="center")
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=60)
    plt.close(fig)
    return buf.getvalue()


def _axes(env: Environment, title: str):
    span = np.ptp(env.boundary, axis=0)
    w = 8.0
    h = max(3.0, min(12.0, w * span[1] / max(span[0], 1e-12)))
    fig, ax = plt.subplots(figsize=(w, h))
    ax.set_aspect("equal")
    ax.set_title(title)
    ring = np.vstack([env.boundary, env.boundary[:1]])
    ax.plot(ring[:, 0], ring[:, 1], color="black", lw=1.8, zorder=4)
    for hole in env.holes:
        ax.fill(hole.vertices[:, 0], hole.vertices[:, 1], color="#777777", zorder=3)
        c = hole.vertices.mean(axis=0)
        ax.text(c[0], c[1], hole.name, ha="center", va="center", fontsize=7, color="white",
                zorder=5)
    return fig, ax


def _cells(ax, dec: Decomposition, colors, labels: bool = True):
    polys = [dec.cell_vertices(c) for c in range(len(dec.cells))]
    ax.add_collection(PolyCollection(polys, facecolors=colors, edgecolors="#4a6fa5",
                                     linewidths=0.7, zorder=1))
    if labels and len(dec.cells) <= 400:
        size = 8 if len(dec.cells) <= 60 else 5
        for c, p in enumerate(dec.centroids):
            ax.text(p[0], p[1], str(c), ha="center", va="center", fontsize=size, zorder=6)


def _goal(ax, dec: Decomposition):
    if dec.goal_vertex is not None:
        g = dec.vertices[dec.goal_vertex]
        ax.plot(*g, marker="*", ms=16, color="#d62728", mec="black", zorder=8, label="goal")


def cells_figure(env: Environment, dec: Decomposition, name: str) -> Figure:
    fig, ax = _axes(env, f"{name}: {len(dec.cells)} convex cells ({dec.method})")
    _cells(ax, dec, [_CELL] * len(dec.cells))
    ax.plot(dec.vertices[:, 0], dec.vertices[:, 1], ".", color="#4a6fa5", ms=3, zorder=2)
    _goal(ax, dec)
    ax.autoscale_view()
    return fig


def plan_figure(env: Environment, dec: Decomposition, plan: Plan, name: str) -> Figure:
    if plan.objective == "stabilize":
        title = f"{name}: plan to the goal"
    elif plan.around is not None:
        title = f"{name}: patrol {plan.direction} around '{plan.around}' ({len(plan.cycle)} cells)"
    else:
        title = f"{name}: patrol through the waypoints ({len(plan.cycle)} cells)"
    fig, ax = _axes(env, title)
    cycle = set(plan.cycle or ())
    colors = [_GOAL if p.mode == "goal" else _CYCLE if p.cell in cycle else _CELL
              for p in plan.cells]
    _cells(ax, dec, colors)
    cen = dec.centroids
    for a in dec.adjacency:
        m = dec.face_midpoint(a.i, a.face_i)
        pts = np.array([cen[a.i], m, cen[a.j]])
        ax.plot(pts[:, 0], pts[:, 1], color="#9aa5b1", lw=0.6, ls=":", zorder=2)
    for p in plan.cells:
        if p.exit_face is None:
            continue
        start = cen[p.cell]
        mid = dec.face_midpoint(p.cell, p.exit_face)
        d = mid - start
        # run the arrow through the exit face, a little into the next cell
        end = mid + 0.3 * d
        color = "#c45a00" if p.cell in cycle else "#1f3b73"
        ax.annotate("", xy=end, xytext=start, zorder=7,
                    arrowprops=dict(arrowstyle="-|>", color=color, lw=1.2,
                                    mutation_scale=12))
    _goal(ax, dec)
    ax.autoscale_view()
    return fig


_TRAJ_COLORS = plt.get_cmap("tab10").colors


def _trajectories(ax, sim) -> None:
    """Paths with start markers; a red cross where a trajectory failed."""
    for i, r in enumerate(sim.runs):
        col = _TRAJ_COLORS[i % len(_TRAJ_COLORS)]
        ax.plot(r.z[:, 0], r.z[:, 1], color=col, lw=1.3, zorder=7)
        ax.plot(*r.trajectory.start, marker="o", ms=5, color=col, mec="black", zorder=8)
        if not r.trajectory.ok:
            ax.plot(*r.z[-1, :2], marker="x", ms=10, color="red", mew=2, zorder=9)


def trajectories_figure(env: Environment, dec: Decomposition, plan: Plan, sim, name: str) -> Figure:
    """Trajectories over the cells (the paper's Fig. 3, 5, 7a)."""
    fig, ax = _axes(env, f"{name}: {len(sim.runs)} trajectories (order {sim.order})")
    cycle = set(plan.cycle or ())
    colors = [_GOAL if p.mode == "goal" else _CYCLE if p.cell in cycle else _CELL
              for p in plan.cells]
    _cells(ax, dec, colors)
    _trajectories(ax, sim)
    _goal(ax, dec)
    ax.autoscale_view()
    return fig


def vector_field_figure(env: Environment, dec: Decomposition, ctrl, loops) -> Figure:
    """The closed-loop field of every cell, clipped to the cell (second order: the
    acceleration at zero velocity)."""
    what = "velocity u(x)" if ctrl.order == 1 else "acceleration u(x, v = 0)"
    fig, ax = _axes(env, f"{ctrl.map}: closed-loop {what} per cell")
    _cells(ax, dec, [_CELL] * len(dec.cells), labels=len(dec.cells) <= 60)
    span = float(np.max(np.ptp(env.boundary, axis=0)))
    step = span / 40.0
    from matplotlib.path import Path as MPath

    for c, loop in enumerate(loops):
        P = dec.cell_vertices(c)
        lo, hi = P.min(axis=0), P.max(axis=0)
        gx, gy = np.meshgrid(np.arange(lo[0] + step / 2, hi[0], step),
                             np.arange(lo[1] + step / 2, hi[1], step))
        pts = np.column_stack([gx.ravel(), gy.ravel()])
        if not len(pts):
            pts = P.mean(axis=0, keepdims=True)
        inside = MPath(P).contains_points(pts, radius=-1e-9 * span)
        pts = pts[inside] if inside.any() else P.mean(axis=0, keepdims=True)
        if ctrl.order == 1:
            U = pts @ loop.M.T + loop.c
        else:
            Z = np.hstack([pts, np.zeros_like(pts)])
            U = (Z @ loop.M.T + loop.c)[:, 2:]
        norm = np.hypot(U[:, 0], U[:, 1])
        scale = np.where(norm > 0, 1.0 / np.maximum(norm, 1e-300), 0.0)
        ax.quiver(pts[:, 0], pts[:, 1], U[:, 0] * scale, U[:, 1] * scale, norm, cmap="viridis",
                  angles="xy", scale_units="xy", scale=1.0 / (0.8 * step), width=0.002,
                  zorder=6)
    _goal(ax, dec)
    ax.autoscale_view()
    return fig


def states_figure(sim) -> Figure:
    """States against time (the paper's Fig. 7b)."""
    rows = 2 if sim.order == 1 else 4
    fig, axes = plt.subplots(rows, 1, figsize=(8, 1.8 * rows + 0.6), sharex=True)
    labels = ["x", "y", "v_x", "v_y"]
    for i, r in enumerate(sim.runs):
        col = _TRAJ_COLORS[i % len(_TRAJ_COLORS)]
        for k in range(rows):
            axes[k].plot(r.t, r.z[:, k], color=col, lw=1.0)
    for k in range(rows):
        axes[k].set_ylabel(labels[k])
        axes[k].grid(alpha=0.3)
    axes[-1].set_xlabel("t")
    axes[0].set_title(f"{sim.map}: states against time")
    return fig


def deformation_figure(env: Environment, dec: Decomposition, plan: Plan, sim, variant,
                       title: str) -> Figure:
    """Original and deformed map side by side, with trajectories (Fig. 4, 6, 8)."""
    fig, axes = plt.subplots(1, 2, figsize=(13, 6))
    deformed = Decomposition(variant.vertices, dec.cells, dec.method, dec.goal_vertex)
    for ax, d, s, name in ((axes[0], dec, sim, "original"),
                           (axes[1], deformed, variant.simulation, variant.label)):
        ax.set_aspect("equal")
        bad = set(getattr(variant, "invalid", {})) if d is deformed else set()
        colors = ["#f4b6b6" if c in bad else (_GOAL if p.mode == "goal" else _CELL)
                  for c, p in enumerate(plan.cells)]
        if d is deformed:
            ok = set(variant.certified)
            colors = [col if c in ok or c in bad else "#f7d08a" for c, col in enumerate(colors)]
        _cells(ax, d, colors, labels=len(d.cells) <= 60)
        if s is not None:
            _trajectories(ax, s)
        _goal(ax, d)
        ax.set_title(name)
        ax.autoscale_view()
    fig.suptitle(title + "  (orange: not certified, red: invalid deformation)")
    return fig


def jitter_figure(result, name: str) -> Figure:
    fig, ax = plt.subplots(figsize=(6, 4))
    r = [p[0] for p in result.jitter_curve]
    f = [100 * p[1] for p in result.jitter_curve]
    ax.plot(r, f, "o-")
    ax.set_xlabel("jitter radius")
    ax.set_ylabel("samples with every cell certified [%]")
    ax.set_ylim(-5, 105)
    ax.grid(alpha=0.3)
    ax.set_title(f"{name}: {result.name}")
    return fig


def sweep_figure(result, name: str) -> Figure:
    fig, ax = plt.subplots(figsize=(6, 4))
    m = [v.magnitude for v in result.variants]
    ax.plot(m, [len(v.certified) for v in result.variants], "o-", label="certified cells")
    ax.axhline(result.variants[0].total, color="gray", ls=":", label="all cells")
    ax.set_xlabel("fraction of the deformation")
    ax.set_ylabel("cells")
    ax.legend()
    ax.grid(alpha=0.3)
    ax.set_title(f"{name}: {result.name}")
    return fig
