"""Every figure polyplan draws. Nothing else imports matplotlib.

Functions return a matplotlib ``Figure``; :func:`render` turns it into bytes per file
format (:func:`to_png` for PNG alone), so that only the pipeline layer writes files.

Figures scale to large maps: the cells, the holes and every family of lines are one
collection each; per-cell ids are drawn only up to :data:`LABEL_LIMIT` cells (the figure
says so when they are omitted; ``cells.json`` has them); exit arrows and vector-field
arrows are decimated to at most :data:`MAX_ARROWS`, evenly over the map. Every map figure
has axis labels with units, an equal aspect, a legend, and a colorbar wherever colour
carries a value.
"""

from __future__ import annotations

import io
import sys
from collections.abc import Callable, Iterable
from functools import lru_cache
from itertools import chain

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib import colormaps  # noqa: E402
from matplotlib.collections import LineCollection, PolyCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch, PathPatch, Polygon, Rectangle  # noqa: E402
from matplotlib.path import Path as MPath  # noqa: E402

from .geometry.decompose import Decomposition  # noqa: E402
from .geometry.polygon import Environment  # noqa: E402
from .models import model_for  # noqa: E402
from .planning import Plan  # noqa: E402
from .vocab import GOAL, STABILIZE

#: Per-cell id labels are drawn up to this many cells (beyond it the figure says so).
LABEL_LIMIT = 200
#: ... and up to this many in the figures that draw more on top of the cells.
SMALL_LABEL_LIMIT = 60
#: Hole names are drawn up to this many holes.
HOLE_LABEL_LIMIT = 40
#: At most this many arrows in one figure (exit arrows, vector field), whatever the map.
MAX_ARROWS = 2000
#: Trajectory ids are written next to their start up to this many trajectories.
TRAJ_LABEL_LIMIT = 30

FORMATS = ("png", "svg", "pdf")
DEFAULT_DPI = 130

XLABEL, YLABEL = "x (map units)", "y (map units)"

_CELL = "#dbe9f6"
_CYCLE = "#fde0b2"
_GOAL = "#cdebc5"
_EDGE = "#4a6fa5"
_HOLE = "#777777"
_CUT = "#f4b183"  # refined: pieces of a cell that failed
_FANNED = "#f9e0a8"  # refined: pieces of a neighbour fanned to stay conforming
_EXIT = "#1f3b73"
_CYCLE_ARROW = "#c45a00"
_ADJ = "#9aa5b1"
_NOT_CERTIFIED = "#f7d08a"
_INVALID = "#f4b6b6"
_NO_VALUE = "#bbbbbb"

#: 20 distinct colours, then the same colours with another line style, and so on.
_TRAJ_COLORS = colormaps["tab20"].colors
_TRAJ_STYLES = ("-", "--", ":", "-.")


# ------------------------------------------------------------------------- rendering


def render(fig: Figure, formats: Iterable[str] = ("png",), dpi: int = DEFAULT_DPI
           ) -> dict[str, bytes]:
    """``{format: bytes}`` for every requested format (png, svg, pdf)."""
    out = {}
    for fmt in formats:
        meta = {"Date": None} if fmt in ("svg", "pdf") else None
        # zlib level 3: as small as the default 6 on these figures, and much faster
        kw = {"pil_kwargs": {"compress_level": 3}} if fmt == "png" else {}
        buf = io.BytesIO()
        try:
            fig.savefig(buf, format=fmt, dpi=dpi, bbox_inches="tight", metadata=meta, **kw)
        except ValueError:  # e.g. "Image size ... is too large": the tight box ran away
            buf = io.BytesIO()
            fig.savefig(buf, format=fmt, dpi=dpi, metadata=meta, **kw)
        out[fmt] = buf.getvalue()
    return out


def _placeholder(formats: Iterable[str]) -> dict[str, bytes]:
    """A small image saying the figure was skipped (so that no report link is dead)."""
    fig = Figure(figsize=(3, 1))
    ax = fig.add_subplot()
    ax.axis("off")
    ax.text(0.5, 0.5, "figure skipped (see the run's warnings)", ha="center", va="center")
    return render(fig, formats, 60)


def _warn(what: str, err: Exception) -> None:
    msg = " ".join(str(err).split())[:120] or type(err).__name__
    print(f"warning: {what} skipped: {type(err).__name__}: {msg}", file=sys.stderr)


def to_png(fig: Figure, dpi: int = DEFAULT_DPI) -> bytes:
    """The figure as PNG bytes; a figure matplotlib cannot render never fails the run: a
    one-line warning on stderr and a small placeholder image instead."""
    try:
        return render(fig, ("png",), dpi)["png"]
    except Exception as err:  # noqa: BLE001 - ValueError, TypeError, ...: never fail the run
        title = fig.axes[0].get_title() if fig.axes else "figure"
        _warn(f"figure '{title}'", err)
        return _placeholder(("png",))["png"]


def figure_files(stem: str, draw: Callable[[], Figure], formats: Iterable[str] = ("png",),
                 dpi: int = DEFAULT_DPI, where: str = "") -> dict[str, bytes]:
    """``{stem.fmt: bytes}`` for every format. A figure never fails a run: any error while
    drawing or rendering becomes one warning line on stderr and a placeholder image."""
    formats = tuple(formats)
    try:
        return {f"{stem}.{fmt}": data for fmt, data in render(draw(), formats, dpi).items()}
    except Exception as err:  # noqa: BLE001 - a figure must never crash a run
        _warn(f"{where + ': ' if where else ''}figure {stem}", err)
        return {f"{stem}.{fmt}": data for fmt, data in _placeholder(formats).items()}


# ---------------------------------------------------------------------------- pieces


def _bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = 0.03 * max(float(np.max(hi - lo)), 1e-300)
    return lo - pad, hi + pad


def _figsize(lo, hi, w: float = 8.0) -> tuple[float, float]:
    span = hi - lo
    ratio = float(span[1] / span[0]) if span[0] > 0 else 1.0
    return w, max(3.0, min(12.0, w * ratio))


def _frame(ax, lo, hi) -> None:
    """Equal aspect, labelled axes (map units) with fixed limits."""
    ax.set_aspect("equal")
    ax.set_xlabel(XLABEL)
    ax.set_ylabel(YLABEL)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])


def _backdrop(ax, env: Environment) -> None:
    """An occupancy map's grid image (``env.backdrop``, decimated when read) under
    everything, placed in world coordinates by its origin and yaw: one image artist."""
    bd = env.backdrop
    if bd is None:
        return
    from matplotlib.transforms import Affine2D

    x0, y0, yaw = bd.origin
    im = ax.imshow(bd.array(), cmap="gray", vmin=0, vmax=255, origin="upper",
                   extent=(0.0, bd.width, 0.0, bd.height), interpolation="nearest",
                   zorder=0)
    im.set_transform(Affine2D().rotate(yaw).translate(x0, y0) + ax.transData)


def _map_axes(ax, env: Environment, lo, hi) -> None:
    """:func:`_frame`, the boundary (one line) and the holes (one collection); an
    occupancy map's grid image under them."""
    _backdrop(ax, env)
    _frame(ax, lo, hi)
    ring = np.vstack([env.boundary, env.boundary[:1]])
    ax.plot(ring[:, 0], ring[:, 1], color="black", lw=1.8, zorder=4)
    if env.original is not None:  # robot.radius: the map as drawn, and its obstacles
        orig = env.original
        rings = [np.asarray(orig.exterior.coords)] + [np.asarray(r.coords) for r in orig.interiors]
        ax.add_artist(PathPatch(_rings([r[:-1] for r in rings[1:]]), facecolor="#bbbbbb",
                               edgecolor="#555555", linewidth=0.6, zorder=3.5))
        ax.plot(rings[0][:, 0], rings[0][:, 1], color="#555555", lw=1.0, ls="--", zorder=4)
    if env.holes:
        ax.add_artist(PathPatch(_rings([h.vertices for h in env.holes]), facecolor=_HOLE,
                               edgecolor=_HOLE, linewidth=0.5, zorder=3))
        if len(env.holes) <= HOLE_LABEL_LIMIT:
            for hole in env.holes:
                c = hole.vertices.mean(axis=0)
                ax.text(c[0], c[1], hole.name, ha="center", va="center", fontsize=7,
                        color="white", zorder=5, clip_on=True)


def _limits(finite_values: np.ndarray) -> tuple[float, float]:
    """The colour limits of a value map: its finite values' range, (0, 1) if there are
    none (matplotlib would autoscale a wholly masked array, which makes numpy warn)."""
    if len(finite_values) == 0:
        return 0.0, 1.0
    return float(finite_values.min()), float(finite_values.max())


def _colorbar(fig: Figure, ax, mappable, label: str) -> None:
    """A horizontal colorbar under the map (the legend is on the right)."""
    fig.colorbar(mappable, ax=ax, label=label, location="bottom", shrink=0.7, pad=0.1,
                 aspect=40)


def _axes(env: Environment, title: str, extra: np.ndarray | None = None):
    pts = env.boundary if extra is None else np.vstack([env.boundary, extra])
    if env.original is not None:
        pts = np.vstack([pts, np.asarray(env.original.exterior.coords)])
    lo, hi = _bounds(pts)
    fig = Figure(figsize=_figsize(lo, hi))
    ax = fig.add_subplot()
    ax.set_title(title)
    _map_axes(ax, env, lo, hi)
    return fig, ax


def _note(text: str) -> Line2D:
    """A legend line without a symbol: what the figure leaves out."""
    return Line2D([], [], ls="none", label=text)


def _rings(rings: list) -> MPath:
    """One compound path of closed rings (each ``(k, 2)``)."""
    if not rings:
        return MPath(np.zeros((0, 2)))
    sizes = np.fromiter((len(r) for r in rings), dtype=int, count=len(rings))
    starts = np.concatenate([[0], np.cumsum(sizes + 1)[:-1]])
    if sizes.min() > 0:  # each ring and its first point again, no stack per ring
        pts = np.concatenate(rings)
        verts = np.empty((len(pts) + len(rings), 2))
        closing = np.zeros(len(verts), dtype=bool)
        closing[starts + sizes] = True
        verts[~closing] = pts
        verts[closing] = pts[np.concatenate([[0], np.cumsum(sizes)[:-1]])]
    else:
        verts = np.concatenate([np.vstack([r, r[:1]]) for r in rings])
    codes = np.full(len(verts), MPath.LINETO, dtype=MPath.code_type)
    codes[starts] = MPath.MOVETO
    codes[starts + sizes] = MPath.CLOSEPOLY
    return MPath(verts, codes)


def _cell_rings(dec: Decomposition, ids) -> MPath:
    """The cells ``ids`` as one compound path (without building a path per cell)."""
    cells = [dec.cells[i] for i in ids]
    if not cells:
        return MPath(np.zeros((0, 2)))
    sizes = np.fromiter((len(c) for c in cells), dtype=int, count=len(cells))
    idx = np.fromiter(chain.from_iterable(c + (c[0],) for c in cells), dtype=int,
                      count=int(sizes.sum()) + len(cells))
    codes = np.full(len(idx), MPath.LINETO, dtype=MPath.code_type)
    starts = np.concatenate([[0], np.cumsum(sizes + 1)[:-1]])
    codes[starts] = MPath.MOVETO
    codes[starts + sizes] = MPath.CLOSEPOLY
    return MPath(dec.vertices[idx], codes)


def _geometry(dec: Decomposition) -> tuple[np.ndarray, np.ndarray]:
    """(centroids, areas) of every cell, vectorized over all cells and computed relative to
    each cell's first vertex (exact for maps far from the origin, where absolute cross
    products cancel); cached on ``dec``."""
    cached = getattr(dec, "_plot_geometry", None)
    if cached is not None:
        return cached
    n = len(dec.cells)
    if n == 0:
        return np.zeros((0, 2)), np.zeros(0)
    sizes = np.fromiter((len(c) for c in dec.cells), dtype=int, count=n)
    idx = np.fromiter(chain.from_iterable(dec.cells), dtype=int, count=int(sizes.sum()))
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    origin = np.repeat(dec.vertices[idx[starts]], sizes, axis=0)
    p = dec.vertices[idx] - origin
    nxt = np.arange(len(idx)) + 1
    nxt[starts + sizes - 1] = starts
    q = p[nxt]
    w = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
    twice_area = np.add.reduceat(w, starts)
    moment = np.add.reduceat((p + q) * w[:, None], starts, axis=0)
    mean = np.add.reduceat(p, starts, axis=0) / sizes[:, None]
    ok = twice_area > 0
    local = np.where(ok[:, None], moment / (3.0 * np.where(ok, twice_area, 1.0))[:, None], mean)
    out = (local + dec.vertices[idx[starts]], 0.5 * twice_area)
    object.__setattr__(dec, "_plot_geometry", out)
    return out


def centroids(dec: Decomposition) -> np.ndarray:
    """Area centroids of the cells (see :func:`_geometry`)."""
    return _geometry(dec)[0]


def _edge_width(n: int) -> float:
    return 0.7 if n <= 500 else 0.35 if n <= 3000 else 0.15


#: The goal star's marker size (points) and the room kept free around it for labels.
GOAL_MS = 16
#: Cells whose id does not fit are listed in the legend note up to this many.
SKIPPED_LIST_LIMIT = 20


@lru_cache(maxsize=4096)
def _text_size(text: str, size: float) -> tuple[float, float]:
    """Width and height (points) of ``text`` at font ``size`` (the default font)."""
    from matplotlib.font_manager import FontProperties
    from matplotlib.textpath import TextToPath

    w, h, _ = TextToPath().get_text_width_height_descent(text, FontProperties(size=size),
                                                         ismath=False)
    return w, h


def _candidates(poly, k: int = 81) -> np.ndarray:
    """Label positions in a cell, best first: its pole of inaccessibility (shapely's
    ``polylabel``), then points of a grid over the cell by their distance to its boundary."""
    import shapely
    from shapely.ops import polylabel

    x0, y0, x1, y1 = poly.bounds
    size = max(x1 - x0, y1 - y0)
    try:
        pole = polylabel(poly, tolerance=max(size * 1e-3, 1e-12))
        first = [(pole.x, pole.y)]
    except Exception:  # noqa: BLE001 - a degenerate cell: the grid below
        first = []
    n = 9
    gx, gy = np.meshgrid(np.linspace(x0, x1, n + 2)[1:-1], np.linspace(y0, y1, n + 2)[1:-1])
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    pts = shapely.points(grid)
    inside = shapely.contains(poly, pts)
    grid, pts = grid[inside], pts[inside]
    depth = shapely.distance(poly.exterior, pts)
    grid = grid[np.argsort(-depth)][:k]
    return np.vstack([np.array(first).reshape(-1, 2), grid])


def _overlaps(box: np.ndarray, boxes: np.ndarray) -> bool:
    """Whether ``box`` (x0, y0, x1, y1) meets any of ``boxes`` (k, 4)."""
    if not len(boxes):
        return False
    return bool(np.any((box[0] < boxes[:, 2]) & (boxes[:, 0] < box[2])
                       & (box[1] < boxes[:, 3]) & (boxes[:, 1] < box[3])))


def _contrast(rgba) -> str:
    """Black or white, whichever reads better on the colour ``rgba`` (WCAG luminance)."""
    from matplotlib.colors import to_rgba

    r, g, b, _ = to_rgba(rgba)
    lin = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in (r, g, b)]
    lum = 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]
    return "black" if (lum + 0.05) / 0.05 >= 1.05 / (lum + 0.05) else "white"


def _labels(ax, dec: Decomposition, limit: int, colors=None, avoid=()) -> list:
    """Cell ids on the cells up to ``limit`` cells; beyond it, a legend note that says
    they are omitted (``cells.json`` has them).

    Each id goes where its box fits inside its cell without touching the goal star, the
    points ``avoid`` (data coordinates, each kept free like the star) or an id placed
    before: the cell's pole of inaccessibility first, then other points deep in the cell,
    at the normal font size and then a smaller one. Cells where none fits are listed in a
    legend note. ``colors``: each cell's fill colour (the id is black or white on it). Call
    it once the axes' size is final (after any colorbar): it measures in points."""
    import shapely

    n = len(dec.cells)
    if n > limit:
        return [_note(f"cell ids omitted ({n:,} cells > {limit})")]
    sizes = (8, 6.5, 5) if n <= 60 else (5, 4)
    fig = ax.figure
    ax.apply_aspect()
    to_pt = 72.0 / fig.dpi
    T = ax.transData

    def pts(xy):  # data -> points
        return T.transform(np.atleast_2d(xy)) * to_pt

    ax_box = ax.get_window_extent().get_points().ravel() * to_pt
    keep = [np.asarray(p, dtype=float) for p in avoid]
    if dec.goal is not None:
        keep.append(np.asarray(dec.goal, dtype=float))
    r = 0.5 * GOAL_MS + 1.0
    taken = [np.r_[q - r, q + r] for q in pts(np.array(keep))] if keep else []
    for t in ax.texts:  # e.g. hole names: centred texts already on the axes
        w, h = _text_size(t.get_text(), t.get_fontsize())
        q = pts(t.get_position())[0]
        taken.append(np.r_[q[0] - 0.5 * w, q[1] - 0.5 * h, q[0] + 0.5 * w, q[1] + 0.5 * h])
    placed = np.array(taken).reshape(-1, 4)
    polys = [shapely.Polygon(dec.cell_vertices(c)) for c in range(n)]
    area = _geometry(dec)[1]
    skipped = []
    for c in np.argsort(-area, kind="stable"):  # big cells first: small ones take what is left
        poly = polys[c]
        if not poly.is_valid:
            poly = poly.buffer(0)
        if poly.is_empty:
            skipped.append(int(c))
            continue
        cand = _candidates(poly)
        cand_pt = pts(cand)
        outline = shapely.Polygon(pts(np.asarray(poly.exterior.coords)))
        done = False
        for size in sizes:
            w, h = _text_size(str(c), size)
            hw, hh = 0.5 * w + 0.5, 0.5 * h + 0.5
            for xy, q in zip(cand, cand_pt, strict=True):
                box = np.r_[q[0] - hw, q[1] - hh, q[0] + hw, q[1] + hh]
                if (box[0] < ax_box[0] or box[2] > ax_box[2] or box[1] < ax_box[1]
                        or box[3] > ax_box[3]):
                    continue
                if not outline.contains(shapely.box(*box)) or _overlaps(box, placed):
                    continue
                placed = np.vstack([placed, box])
                color = "black" if colors is None else _contrast(colors[c])
                t = ax.text(xy[0], xy[1], str(c), ha="center", va="center", fontsize=size,
                            zorder=6, clip_on=True, color=color)
                t.set_gid("cell-label")
                done = True
                break
            if done:
                break
        if not done:
            skipped.append(int(c))
    if not skipped:
        return []
    skipped.sort()
    shown = ", ".join(map(str, skipped[:SKIPPED_LIST_LIMIT]))
    more = f" and {len(skipped) - SKIPPED_LIST_LIMIT} more" if len(skipped) > SKIPPED_LIST_LIMIT else ""
    return [_note(f"no room for the id of cell{'s' if len(skipped) > 1 else ''} "
                  f"{shown}{more}")]


def _cells(ax, dec: Decomposition, colors, limit: int = LABEL_LIMIT, labels: bool = True,
           avoid=()) -> list:
    """The cells, one compound patch per fill colour (``colors``: one colour, or one per
    cell), and their ids (:func:`_labels`). Returns the legend notes."""
    n = len(dec.cells)
    per_cell = [colors] * n if isinstance(colors, str) else list(colors)
    groups: dict[str, list[int]] = {}
    for c, col in enumerate(per_cell):
        groups.setdefault(col, []).append(c)
    for col, ids in groups.items():
        ax.add_artist(PathPatch(_cell_rings(dec, ids), facecolor=col, edgecolor=_EDGE,
                               linewidth=_edge_width(n), zorder=1))
    return _labels(ax, dec, limit, per_cell, avoid) if labels else []


def _goal(ax, dec: Decomposition, ball: float | None = None) -> list:
    """The goal's star; with a goal region (FORMULATION 4e) its outline, and ``ball``: the
    certified arrival box about the goal (the inf-norm ball of that radius)."""
    g = dec.goal
    if g is None:
        return []
    out = []
    if dec.goal_cell is not None:
        P = dec.cell_vertices(dec.goal_cell)
        ax.add_patch(Polygon(P, closed=True, fill=False, edgecolor="#d62728", linewidth=1.6,
                             zorder=7))
        out.append(Line2D([], [], color="#d62728", linewidth=1.6,
                          label=f"goal region (radius {dec.goal_radius:.3g})"))
        if ball is not None and ball > 0:
            ax.add_patch(Rectangle((g[0] - ball, g[1] - ball), 2 * ball, 2 * ball, fill=False,
                                   edgecolor="#d62728", linewidth=1.0, linestyle="--",
                                   zorder=7))
            out.append(Line2D([], [], color="#d62728", linewidth=1.0, linestyle="--",
                              label=f"certified arrival box (radius {ball:.3g})"))
    ax.plot(*g, marker="*", ms=GOAL_MS, color="#d62728", mec="black", zorder=8, ls="none")
    return out + [Line2D([], [], marker="*", ms=12, color="#d62728", mec="black", ls="none",
                         label="goal")]


def _hole_handle(env: Environment) -> list:
    grown = "the robot radius" if env.eroded_by == "robot.radius" else env.eroded_by
    out = [Patch(facecolor=_HOLE, label="hole" if env.original is None
                 else f"hole, grown by {grown}")] if env.holes else []
    if env.original is not None:
        out += [Patch(facecolor="#bbbbbb", edgecolor="#555555", label="obstacle as drawn"),
                Line2D([], [], color="#555555", ls="--", label="wall as drawn")]
    if env.backdrop is not None:
        out += [Patch(facecolor="black", label="grid: occupied"),
                Patch(facecolor="#cdcdcd", label="grid: unknown (not free)")]
    return out


def _legend(ax, handles: list) -> None:
    """The legend outside the map, on the right (notes are entries without a symbol)."""
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8,
              frameon=False, borderaxespad=0.0, handlelength=1.6)


def _cell_colors(plan: Plan) -> tuple[list[str], list]:
    cycle = set(plan.cycle or ())
    colors = [_GOAL if p.mode == GOAL else _CYCLE if p.cell in cycle else _CELL
              for p in plan.cells]
    handles = []
    if any(p.mode == GOAL for p in plan.cells):
        handles.append(Patch(facecolor=_GOAL, edgecolor=_EDGE, label="goal cell"))
    if any(p.mode != GOAL and p.cell not in cycle for p in plan.cells):
        handles.append(Patch(facecolor=_CELL, edgecolor=_EDGE, label="exit cell"))
    if cycle:
        handles.append(Patch(facecolor=_CYCLE, edgecolor=_EDGE, label="cycle cell"))
    return colors, handles


def spread(points: np.ndarray, limit: int, priority: np.ndarray | None = None) -> np.ndarray:
    """Indices of at most ``limit`` of ``points``, evenly over their bounding box: one per
    square of a grid of at most ``limit`` squares (the one of highest ``priority``)."""
    n = len(points)
    if n <= limit:
        return np.arange(n)
    lo, hi = points.min(axis=0), points.max(axis=0)
    big = float(np.max(hi - lo))
    if not big > 0:  # all at one point
        return np.arange(limit)
    span = np.maximum(hi - lo, 1e-9 * big)
    nx = int(np.clip(round(np.sqrt(limit * span[0] / span[1])), 1, limit))
    ny = max(1, limit // nx)
    ix = np.minimum(((points[:, 0] - lo[0]) / span[0] * nx).astype(int), nx - 1)
    iy = np.minimum(((points[:, 1] - lo[1]) / span[1] * ny).astype(int), ny - 1)
    key = ix * ny + iy
    pri = np.zeros(n) if priority is None else np.asarray(priority, dtype=float)
    order = np.lexsort((-pri, key))  # by square, best first
    first = np.ones(n, dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    return np.sort(order[first])


# --------------------------------------------------------------------------- figures


def cells_figure(env: Environment, dec: Decomposition, name: str) -> Figure:
    fig, ax = _axes(env, f"{name}: {len(dec.cells):,} convex cells ({dec.method})")
    notes = _cells(ax, dec, _CELL)
    ax.plot(dec.vertices[:, 0], dec.vertices[:, 1], ".", color=_EDGE,
            ms=3 if len(dec.vertices) <= 2000 else 1, zorder=2)
    handles = [Patch(facecolor=_CELL, edgecolor=_EDGE, label="cell"),
               Line2D([], [], marker=".", color=_EDGE, ls="none", label="vertex"),
               *_hole_handle(env), *_goal(ax, dec), *notes]
    _legend(ax, handles)
    return fig


def refinement_figure(env: Environment, before: Decomposition, ref, name: str) -> Figure:
    """The refined cells: pieces of cells that failed and were cut, pieces of neighbours
    fanned to stay conforming, the rest; the first decomposition's edges drawn over them."""
    dec = ref.decomposition
    palette = {"cut": _CUT, "conforming": _FANNED, "kept": _CELL}
    fig, ax = _axes(env, f"{name}: {ref.cells_before:,} -> {len(dec.cells):,} cells after "
                         f"{ref.rounds} refinement round(s)")
    notes = _cells(ax, dec, [palette[h] for h in ref.how])
    ax.add_artist(PathPatch(_cell_rings(before, range(len(before.cells))), facecolor="none",
                           edgecolor="black", linewidth=_edge_width(len(before.cells)) * 1.6,
                           zorder=3))
    handles = [Patch(facecolor=_CELL, edgecolor=_EDGE, label="cell"),
               Patch(facecolor=_CUT, edgecolor=_EDGE, label="cut (it failed)"),
               Patch(facecolor=_FANNED, edgecolor=_EDGE, label="fanned (conforming)"),
               Line2D([], [], color="black", label="first decomposition"),
               *_hole_handle(env), *_goal(ax, dec), *notes]
    _legend(ax, handles)
    return fig


def _exit_arrows(dec: Decomposition, plan: Plan) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per cell with an exit: (cell id, start, vector) of the arrow from its centroid through
    its exit face, a little into the next cell."""
    faces = [(p.cell, p.exit_face) for p in plan.cells if p.exit_face is not None]
    ids = np.array([c for c, _ in faces], dtype=int)
    if not len(ids):
        return ids, np.zeros((0, 2)), np.zeros((0, 2))
    cen = centroids(dec)[ids]
    return ids, cen, 1.3 * (_midpoints(dec, faces) - cen)


def _midpoints(dec: Decomposition, faces: list[tuple[int, int]]) -> np.ndarray:
    """Midpoints of the faces ``(cell, face)`` (vectorized :meth:`Decomposition.face_midpoint`)."""
    cells = dec.cells
    a = [cells[c][f] for c, f in faces]
    b = [cells[c][(f + 1) % len(cells[c])] for c, f in faces]
    return 0.5 * (dec.vertices[a] + dec.vertices[b])


def plan_figure(env: Environment, dec: Decomposition, plan: Plan, name: str) -> Figure:
    if plan.objective == STABILIZE:
        title = f"{name}: plan to the goal"
    elif plan.around is not None:
        title = f"{name}: patrol {plan.direction} around '{plan.around}' ({len(plan.cycle)} cells)"
    else:
        title = f"{name}: patrol through the waypoints ({len(plan.cycle)} cells)"
    fig, ax = _axes(env, title)
    lo, hi = env.boundary.min(axis=0), env.boundary.max(axis=0)
    colors, handles = _cell_colors(plan)
    notes = _cells(ax, dec, colors)
    cen = centroids(dec)
    adj = dec.adjacency
    if adj:  # one line: centroid, face midpoint, centroid, gap, ...
        i, j = np.array([a.i for a in adj]), np.array([a.j for a in adj])
        pts = np.full((4 * len(adj), 2), np.nan)
        pts[0::4], pts[2::4] = cen[i], cen[j]
        pts[1::4] = _midpoints(dec, [(a.i, a.face_i) for a in adj])
        ax.plot(pts[:, 0], pts[:, 1], color=_ADJ, lw=0.6, ls=":", zorder=2)
        handles.append(Line2D([], [], color=_ADJ, lw=0.8, ls=":", label="adjacency"))
    ids, start, vec = _exit_arrows(dec, plan)
    if len(ids):
        keep = spread(start, MAX_ARROWS, _geometry(dec)[1][ids])
        ids, start, vec = ids[keep], start[keep], vec[keep]
        on_cycle = np.isin(ids, list(plan.cycle or ()))
        for sel, color, label in ((~on_cycle, _EXIT, "exit arrow"),
                                  (on_cycle, _CYCLE_ARROW, "cycle exit arrow")):
            if sel.any():
                _arrow_paths(ax, start[sel], vec[sel], color, span=float(np.max(hi - lo)))
                handles.append(Line2D([], [], color=color, marker=">", ms=6, lw=1.2,
                                      label=label))
        n_exit = sum(p.exit_face is not None for p in plan.cells)
        if len(ids) < n_exit:
            notes.append(_note(f"exit arrows of {len(ids):,} of {n_exit:,} cells shown"))
    handles += _hole_handle(env) + _goal(ax, dec) + notes
    _legend(ax, handles)
    return fig


def _arrow_paths(ax, start: np.ndarray, vec: np.ndarray, color, span: float) -> None:
    """Arrows from ``start`` along ``vec`` (data units) as two artists, however many: the
    shafts as one line with gaps, the heads as one compound patch of triangles (gid
    ``arrow-heads``)."""
    n = len(start)
    tip = start + vec
    shafts = np.full((3 * n, 2), np.nan)
    shafts[0::3], shafts[1::3] = start, tip
    ax.plot(shafts[:, 0], shafts[:, 1], color=color, lw=1.0, zorder=7, solid_capstyle="butt")
    length = np.hypot(vec[:, 0], vec[:, 1])
    head = np.minimum(0.25 * length, 0.015 * span)
    unit = vec / np.maximum(length, 1e-300)[:, None]
    normal = np.column_stack([-unit[:, 1], unit[:, 0]])
    base = tip - unit * head[:, None]
    tri = np.stack([tip, base + 0.4 * normal * head[:, None], base - 0.4 * normal * head[:, None],
                    tip], axis=1).reshape(-1, 2)
    codes = np.tile([MPath.MOVETO, MPath.LINETO, MPath.LINETO, MPath.CLOSEPOLY], n)
    patch = PathPatch(MPath(tri, codes.astype(MPath.code_type)), facecolor=color,
                      edgecolor=color, linewidth=0.3, zorder=7)
    patch.set_gid("arrow-heads")
    ax.add_artist(patch)


def arrow_heads(fig: Figure) -> np.ndarray:
    """The tips of the exit arrows drawn by :func:`_arrow_paths` in ``fig`` (for tests)."""
    tips = [p.get_path().vertices[0::4] for ax in fig.axes for p in ax.patches
            if p.get_gid() == "arrow-heads"]
    return np.vstack(tips) if tips else np.zeros((0, 2))


def _traj_style(i: int) -> tuple[tuple, str]:
    return _TRAJ_COLORS[i % len(_TRAJ_COLORS)], _TRAJ_STYLES[(i // len(_TRAJ_COLORS))
                                                             % len(_TRAJ_STYLES)]


def _trajectories(ax, sim, ids: bool = True) -> list:
    """Paths (one collection; tab20 colours, then other line styles), start markers (with
    the trajectory's id up to :data:`TRAJ_LABEL_LIMIT` trajectories, if ``ids``), and a
    red cross where a trajectory failed. Returns the legend handles."""
    runs = sim.runs
    if not runs:
        return []
    styles = [_traj_style(i) for i in range(len(runs))]
    ax.add_collection(LineCollection([r.z[:, :2] for r in runs], colors=[s[0] for s in styles],
                                     linestyles=[s[1] for s in styles], linewidths=1.3,
                                     zorder=7))
    starts = np.array([r.trajectory.start[:2] for r in runs], dtype=float)
    ax.scatter(starts[:, 0], starts[:, 1], s=25, c=[s[0] for s in styles], edgecolors="black",
               linewidths=0.6, zorder=8)
    ids = ids and len(runs) <= TRAJ_LABEL_LIMIT
    if ids:
        for i, p in enumerate(starts):
            ax.annotate(str(i), p, xytext=(3, 3), textcoords="offset points", fontsize=6,
                        zorder=9, annotation_clip=True)
    failed = np.array([r.z[-1, :2] for r in runs if not r.trajectory.ok]).reshape(-1, 2)
    handles = [Line2D([], [], color=_TRAJ_COLORS[0], lw=1.3,
                      label="trajectory" + (" (ids at starts)" if ids else "")),
               Line2D([], [], marker="o", color="white", mec="black", ls="none", label="start")]
    if len(failed):
        ax.scatter(failed[:, 0], failed[:, 1], marker="x", s=80, color="red", linewidths=2,
                   zorder=9)
        handles.append(Line2D([], [], marker="x", color="red", mew=2, ls="none",
                              label="failure"))
    return handles


def trajectories_figure(env: Environment, dec: Decomposition, plan: Plan, sim, name: str,
                        ball: float | None = None) -> Figure:
    """Trajectories over the cells (the paper's Fig. 3, 5, 7a); ``ball``: a goal region's
    certified arrival radius (drawn as its box about the goal)."""
    robot = (sim.dynamics or {}).get("model")
    fig, ax = _axes(env, f"{name}: {len(sim.runs)} trajectories "
                    + (f"({robot})" if robot else f"(order {sim.order})"))
    colors, handles = _cell_colors(plan)
    notes = _cells(ax, dec, colors, limit=SMALL_LABEL_LIMIT)
    handles += _trajectories(ax, sim)
    handles += _bodies(ax, env, sim)
    handles += _hole_handle(env) + _goal(ax, dec, ball) + notes
    _legend(ax, handles)
    return fig


def _bodies(ax, env: Environment, sim) -> list:
    """The unicycle: each trajectory's axle path (thin grey) and its body disc at the start
    and at the end (the trajectories drawn are those of its look-ahead point)."""
    dyn = getattr(sim, "dynamics", None)  # a Simulation (tests draw stand-ins without it)
    if not sim.runs or dyn is None or any(getattr(r, "body", None) is None for r in sim.runs):
        return []
    from matplotlib.patches import Circle

    radius = max(env.radius - float(dyn["lookahead"]), 0.0)  # robot.radius
    ax.add_collection(LineCollection([r.body.axle for r in sim.runs], colors="0.45",
                                     linewidths=0.6, zorder=2.5))
    for r in sim.runs:
        for k in (0, -1):
            ax.add_patch(Circle(tuple(r.body.axle[k]), radius, fill=False, ec="0.3", lw=0.6,
                                zorder=2.6))
    return [Line2D([], [], color="0.45", lw=0.6, label="axle path; body at start and end")]


def _field_points(env: Environment, dec: Decomposition, limit: int
                  ) -> tuple[np.ndarray, np.ndarray, float]:
    """At most ``limit`` sample points of the free space on a square grid, each with the
    cell holding it (plus the centroid of every cell without one while room remains)."""
    import shapely

    lo, hi = env.boundary.min(axis=0), env.boundary.max(axis=0)
    span = hi - lo
    step = max(float(np.max(span)) / 40.0, float(np.sqrt(span[0] * span[1] / limit)))
    nx, ny = max(1, int(span[0] // step)), max(1, int(span[1] // step))
    gx = lo[0] + (np.arange(nx) + 0.5) * span[0] / nx
    gy = lo[1] + (np.arange(ny) + 0.5) * span[1] / ny
    X, Y = np.meshgrid(gx, gy)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    sizes = np.array([len(c) for c in dec.cells])
    coords = dec.vertices[np.concatenate([np.asarray(c) for c in dec.cells])]
    polys = shapely.polygons(shapely.linearrings(coords, indices=np.repeat(np.arange(len(sizes)),
                                                                           sizes)))
    tree = shapely.STRtree(polys)
    p_idx, c_idx = tree.query(shapely.points(pts), predicate="within")
    _, first = np.unique(p_idx, return_index=True)  # a point on a shared face: one cell
    pts, cells = pts[p_idx[first]], c_idx[first]
    room = limit - len(pts)
    if room > 0:
        missing = np.setdiff1d(np.arange(len(dec.cells)), cells)[:room]
        pts = np.vstack([pts, centroids(dec)[missing]])
        cells = np.concatenate([cells, missing])
    return pts, cells.astype(int), step


def vector_field_figure(env: Environment, dec: Decomposition, ctrl, loops) -> Figure:
    """The closed-loop field of every cell, clipped to the cell (second order: the
    acceleration at zero velocity): unit arrows on a grid of at most :data:`MAX_ARROWS`
    points, coloured by the magnitude (colorbar)."""
    model = getattr(ctrl, "model", None) or model_for(ctrl.order)  # (tests: stand-ins)
    fig, ax = _axes(env, f"{ctrl.map}: closed-loop {model.field_label} per cell")
    _cells(ax, dec, _CELL, labels=False)
    pts, cells, step = _field_points(env, dec, MAX_ARROWS)
    M = np.stack([loop.M for loop in loops])[cells]
    c = np.stack([loop.c for loop in loops])[cells]
    Z = np.zeros((len(pts), model.state_dim))  # the positions, at rest
    Z[:, model.position] = pts
    U = (np.einsum("nij,nj->ni", M, Z) + c)[:, model.input_rows]
    norm = np.hypot(U[:, 0], U[:, 1])
    scale = np.where(norm > 0, 1.0 / np.maximum(norm, 1e-300), 0.0)
    q = ax.quiver(pts[:, 0], pts[:, 1], U[:, 0] * scale, U[:, 1] * scale, norm, cmap="viridis",
                  angles="xy", scale_units="xy", scale=1.0 / (0.8 * step), width=0.002,
                  zorder=6)
    _colorbar(fig, ax, q, f"|u| ({model.input_unit})")
    notes = _labels(ax, dec, SMALL_LABEL_LIMIT, [_CELL] * len(dec.cells))
    handles = [Patch(facecolor=_CELL, edgecolor=_EDGE, label="cell"),
               Line2D([], [], color=colormaps["viridis"](0.6), marker=">", ms=6, lw=1.0,
                      label="direction of u\n(unit length; colour: |u|)"), *_hole_handle(env),
               *_goal(ax, dec), *notes]
    if len(pts) < len(dec.cells):
        handles.append(_note(f"{len(pts):,} arrows for {len(dec.cells):,} cells"))
    _legend(ax, handles)
    return fig


def _speed_and_input(sim, model, loops) -> tuple[list, list] | None:
    """Per run: the speed |v| and max_i |u_i| at its samples, from each sample's cell's
    closed loop (the nominal loop: under simulated errors the drawn loop differs a little);
    without ``loops``: the speed alone, from the samples (|u| is None)."""
    speeds, inputs = [], []
    if loops:
        Ms = np.stack([lp.M for lp in loops])
        cs = np.stack([lp.c for lp in loops])
    for r in sim.runs:
        z = np.asarray(r.z, dtype=float)
        cell = getattr(r, "cell", None)
        if loops and cell is not None and z.shape[1] == Ms.shape[1]:
            cell = np.asarray(cell, dtype=int)
            zdot = np.einsum("nij,nj->ni", Ms[cell], z) + cs[cell]
            v = model.velocity_of(z.T, zdot.T).T
            inputs.append(np.abs(zdot[:, model.input_rows]).max(axis=1))
        elif z.shape[1] >= 4:  # (stand-ins) second order: the velocity is in the state
            v = z[:, 2:4]
            inputs.append(None)
        else:
            t = np.asarray(r.t, dtype=float)  # forward differences (samples may repeat a time)
            dt = np.diff(t)[:, None]
            d = np.divide(np.diff(z[:, :2], axis=0), dt, out=np.full((len(dt), 2), np.nan),
                          where=dt > 0)
            v = np.vstack([d, d[-1:]]) if len(d) else np.zeros((len(t), 2))
            inputs.append(None)
        speeds.append(np.hypot(v[:, 0], v[:, 1]))
    return speeds, inputs


def states_figure(sim, loops=None) -> Figure:
    """States against time (the paper's Fig. 7b), one colour (and style) per trajectory as
    in the trajectories figure, a legend of trajectory ids (up to :data:`TRAJ_LABEL_LIMIT`),
    then the speed |v| and, with the closed ``loops`` of the cells, max_i |u_i| against the
    input bound."""
    dyn = getattr(sim, "dynamics", None)  # a Simulation (tests draw stand-ins without it)
    model = model_for(dyn["model"] if dyn else sim.order)
    labels = list(model.state_labels)
    series = [lambda r, k=k: r.z[:, k] for k in range(len(labels))]
    if dyn and sim.runs and all(r.body is not None for r in sim.runs):  # the unicycle's body
        labels += ["heading th (rad)", "body clearance\n(map units)"]
        series += [lambda r: r.body.th, lambda r: r.body.clearance]
    n_state = len(labels)
    speeds, inputs = _speed_and_input(sim, model, loops) if sim.runs else ([], [])
    labels.append("speed |v|\n(map units / time)")
    series.append(lambda r, i: speeds[i])
    has_u = bool(inputs) and all(u is not None for u in inputs)
    if has_u:
        labels.append("max_i |u_i|\n(" + getattr(model, "input_unit", "input") + ")")
        series.append(lambda r, i: inputs[i])
    rows = len(labels)
    fig = Figure(figsize=(8, 1.6 * rows + 0.6))
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    styles = [_traj_style(i) for i in range(len(sim.runs))]
    for k in range(rows):
        if sim.runs:
            get = series[k]
            ys = [get(r) if k < n_state else get(r, i) for i, r in enumerate(sim.runs)]
            axes[k].add_collection(LineCollection(
                [np.column_stack([r.t, y]) for r, y in zip(sim.runs, ys, strict=True)],
                colors=[s[0] for s in styles], linestyles=[s[1] for s in styles],
                linewidths=1.0))
            axes[k].autoscale_view()
        axes[k].set_ylabel(labels[k], fontsize=8)
        axes[k].grid(alpha=0.3)
    if n_state > len(model.state_labels):  # the body's clearance: >= 0 is safe
        axes[n_state - 1].axhline(0.0, color="crimson", linewidth=0.8)
    bound = getattr(sim, "input_bound", None)
    if has_u and bound:
        ax_u = axes[-1]
        ax_u.axhline(bound, color="crimson", linewidth=1.0, ls="--", gid="input-bound")
        ax_u.set_ylim(0.0, 1.08 * max(bound, max(float(u.max()) for u in inputs if len(u))))
        ax_u.legend(handles=[Line2D([], [], color="crimson", ls="--",
                                    label=f"input bound {bound:.3g}")],
                    loc="lower right", fontsize=7)
    axes[-1].set_xlabel("t (time units)")
    axes[0].set_title(f"{sim.map}: states against time ({len(sim.runs)} trajectories, "
                      "colours as in trajectories)")
    if sim.runs and len(sim.runs) <= TRAJ_LABEL_LIMIT:
        handles = [Line2D([], [], color=c, ls=ls, lw=1.2,
                          label=f"#{i}" + ("" if sim.runs[i].trajectory.ok else " (failed)"))
                   for i, (c, ls) in enumerate(styles)]
        axes[0].legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                       fontsize=7, frameon=False, borderaxespad=0.0, handlelength=1.8,
                       ncol=1 + len(handles) // 16, title="trajectory", title_fontsize=7)
        axes[0].get_legend().set_gid("trajectory-ids")
    elif sim.runs:
        axes[0].legend(handles=[_note(f"{len(sim.runs):,} trajectories: ids in the "
                                      "trajectories figure's order")],
                       loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
    return fig


def deformation_figure(env: Environment, dec: Decomposition, plan: Plan, sim, variant,
                       title: str) -> Figure:
    """Original and deformed map side by side, with trajectories (Fig. 4, 6, 8); both
    panels share their axis limits."""
    deformed = Decomposition(variant.vertices, dec.cells, dec.method, dec.goal_vertex,
                             goal_point=dec.goal_point, goal_radius=dec.goal_radius)
    lo, hi = _bounds(np.vstack([env.boundary, dec.vertices, deformed.vertices]))
    w, h = _figsize(lo, hi, 6.0)
    fig = Figure(figsize=(2 * w + 1.5, h))
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    bad = set(getattr(variant, "invalid", {}))
    ok = set(variant.certified)
    traj, goal_handles, failed_handles = [], [], []
    for ax, d, s, name in ((axes[0], dec, sim, "original"),
                           (axes[1], deformed, variant.simulation, variant.label)):
        if d is dec:
            _map_axes(ax, env, lo, hi)
            colors = [_GOAL if p.mode == GOAL else _CELL for p in plan.cells]
        else:  # the deformed holes are the gaps between the deformed cells (grey)
            _frame(ax, lo, hi)
            _deformed_holes(ax, d)
            colors = [_INVALID if c in bad else _NOT_CERTIFIED if c not in ok
                      else (_GOAL if p.mode == GOAL else _CELL)
                      for c, p in enumerate(plan.cells)]
        from .summaries import failed_trajectories

        stops = [] if s is None or d is dec else [f["point"] for f in failed_trajectories(s)]
        notes = _cells(ax, d, colors, limit=SMALL_LABEL_LIMIT, avoid=stops)
        if s is not None:
            traj = _trajectories(ax, s, ids=False) or traj
        goal_handles = _goal(ax, d) or goal_handles
        if s is not None and d is not dec:
            failed_handles = _failure_marks(ax, s, d)
        ax.set_title(name)
    handles = [Patch(facecolor=_CELL, edgecolor=_EDGE, label="certified cell")]
    if any(p.mode == GOAL for p in plan.cells):
        handles.append(Patch(facecolor=_GOAL, edgecolor=_EDGE, label="certified goal cell"))
    handles += [Patch(facecolor=_NOT_CERTIFIED, edgecolor=_EDGE, label="not certified"),
                Patch(facecolor=_INVALID, edgecolor=_EDGE, label="invalid deformation"),
                *_hole_handle(env), *traj, *failed_handles, *goal_handles, *notes]
    _legend(axes[1], handles)
    fig.suptitle(f"{title}: {len(ok):,} of {len(dec.cells):,} cells certified, "
                 f"{len(bad):,} invalid")
    return fig


def _deformed_holes(ax, dec: Decomposition) -> None:
    """The gaps between the deformed cells, filled in the hole grey (gid ``deformed-holes``),
    and the deformed boundary (the outline of the cells' union)."""
    import shapely

    polys = [shapely.Polygon(dec.cell_vertices(c)).buffer(0) for c in range(len(dec.cells))]
    union = shapely.unary_union([p for p in polys if not p.is_empty])
    parts = getattr(union, "geoms", [union])
    outer = [np.asarray(p.exterior.coords)[:-1] for p in parts if not p.is_empty]
    inner = [np.asarray(r.coords)[:-1] for p in parts if not p.is_empty for r in p.interiors]
    if inner:
        patch = PathPatch(_rings(inner), facecolor=_HOLE, edgecolor=_HOLE, linewidth=0.5,
                          zorder=3)
        patch.set_gid("deformed-holes")
        ax.add_artist(patch)
    for ring in outer:
        closed = np.vstack([ring, ring[:1]])
        ax.plot(closed[:, 0], closed[:, 1], color="black", lw=1.8, zorder=4)


def _failure_marks(ax, sim, dec: Decomposition) -> list:
    """Each failed trajectory's last point as a large black-edged cross drawn above the goal
    star (gid ``failure-marks``), with its id on a leader line pushed away from the goal."""
    from .summaries import failed_trajectories

    rows = failed_trajectories(sim)
    if not rows:
        return []
    pts = np.array([f["point"] for f in rows], dtype=float)
    marks = ax.scatter(pts[:, 0], pts[:, 1], marker="X", s=110, color="red", edgecolors="black",
                       linewidths=1.0, zorder=11)
    marks.set_gid("failure-marks")
    g = None if dec.goal is None else np.asarray(dec.goal, dtype=float)
    if len(rows) <= TRAJ_LABEL_LIMIT:
        for k, (f, p) in enumerate(zip(rows, pts, strict=True)):
            away = p - g if g is not None else np.array([1.0, 1.0])
            n = float(np.hypot(*away))
            ang = np.arctan2(away[1], away[0]) if n > 0 else 0.0
            ang += 0.5 * (k - 0.5 * (len(rows) - 1))  # fan out failures that share a point
            off = 32.0 * np.array([np.cos(ang), np.sin(ang)])
            ax.annotate(f"#{f['index']}", p, xytext=tuple(off), textcoords="offset points",
                        fontsize=7, color="darkred", ha="center", va="center", zorder=12,
                        annotation_clip=True,
                        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "darkred",
                              "lw": 0.5, "alpha": 0.9},
                        arrowprops={"arrowstyle": "-", "color": "darkred", "lw": 0.6})
    return [Line2D([], [], marker="X", ms=9, color="red", mec="black", ls="none",
                   label=f"failed trajectory ({len(rows)}): where it stopped, #id")]


def value_map_figure(env: Environment, dec: Decomposition, values, label: str,
                     name: str, goal_cells=None) -> Figure:
    """Cells coloured by one value per cell (e.g. ``rho_design``), with a colorbar labelled
    ``label``; NaN (no value) is grey. The goal cells (``goal_cells``; default: the goal
    region) are hatched (gid ``goal-cells``) and the legend gives their values; ids are black
    or white, whichever reads on their cell's colour."""
    vals = np.asarray(values, dtype=float).ravel()
    if len(vals) != len(dec.cells):
        raise ValueError(f"{len(vals)} values for {len(dec.cells)} cells")
    fig, ax = _axes(env, f"{name}: {label} per cell")
    finite = np.isfinite(vals)
    cmap = colormaps["viridis"].with_extremes(bad=_NO_VALUE)
    coll = PolyCollection([dec.cell_vertices(c) for c in range(len(dec.cells))],
                          array=np.ma.masked_invalid(vals), cmap=cmap, edgecolors=_EDGE,
                          linewidths=_edge_width(len(dec.cells)), zorder=1)
    ax.add_collection(coll)
    # the limits are set here: autoscaling a wholly masked array converts a masked element
    # to NaN, and numpy warns about it
    coll.set_clim(*_limits(vals[finite]))
    _colorbar(fig, ax, coll, label)
    fills = [cmap(coll.norm(v)) if np.isfinite(v) else _NO_VALUE for v in vals]
    notes = _labels(ax, dec, LABEL_LIMIT, fills)
    if goal_cells is None:
        goal_cells = [] if dec.goal_cell is None else [dec.goal_cell]
    goal_cells = sorted(int(c) for c in goal_cells)
    handles = [*_hole_handle(env), *_goal(ax, dec), *notes]
    if goal_cells:
        hatch = PathPatch(_cell_rings(dec, goal_cells), facecolor="none", edgecolor="#d62728",
                          hatch="//", linewidth=0.0, zorder=1.5)
        hatch.set_gid("goal-cells")
        ax.add_artist(hatch)
        gv = vals[goal_cells]
        what = label.split(" ", 1)[0]
        shown = ("no value" if not np.isfinite(gv).any() else
                 f"{what} {np.nanmin(gv):.3g}" if np.nanmin(gv) == np.nanmax(gv) else
                 f"{what} {np.nanmin(gv):.3g} to {np.nanmax(gv):.3g}")
        kind = ("goal region" if goal_cells == [dec.goal_cell] else
                "goal cell" if len(goal_cells) == 1 else f"{len(goal_cells)} goal cells")
        handles.insert(0, Patch(facecolor="none", edgecolor="#d62728", hatch="//",
                                label=f"{kind}: {shown}"
                                + (" (0 by design)" if np.isfinite(gv).any()
                                   and np.nanmax(gv) == 0 else "")))
    if not finite.all():
        handles.insert(0, Patch(facecolor=_NO_VALUE, edgecolor=_EDGE,
                                label=f"no value ({int((~finite).sum()):,} cells)"))
    if handles:
        _legend(ax, handles)
    return fig


#: start_speed.png: at most this many grid points (the image is interpolated between them).
SPEED_GRID = 90_000


def _speed_grid(env: Environment, dec: Decomposition, ctrl, limit: int = SPEED_GRID):
    """A regular grid over the map and, at each point, the certified start speed of the
    cell holding it (of the nearest cell for points just outside every cell, so that the
    image has no gaps along the walls: it is clipped to the cells when drawn). NaN where the
    cell has no certified set. Returns ``(extent, values (ny, nx), cell per point)``."""
    import shapely

    lo, hi = env.boundary.min(axis=0), env.boundary.max(axis=0)
    span = np.maximum(hi - lo, 1e-300)
    step = float(np.sqrt(span[0] * span[1] / limit))
    nx, ny = (max(2, int(np.ceil(v / step))) for v in span)
    gx = lo[0] + (np.arange(nx) + 0.5) * span[0] / nx
    gy = lo[1] + (np.arange(ny) + 0.5) * span[1] / ny
    X, Y = np.meshgrid(gx, gy)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    polys = [shapely.Polygon(dec.cell_vertices(c)) for c in range(len(dec.cells))]
    tree = shapely.STRtree(polys)
    geoms = shapely.points(pts)
    p_idx, c_idx = tree.query(geoms, predicate="intersects")
    cells = np.full(len(pts), -1)
    cells[p_idx[::-1]] = c_idx[::-1]  # a point on a shared face: the first cell
    out = np.flatnonzero(cells < 0)
    if len(out):  # near a wall or a hole: the nearest cell (the image is clipped to the cells)
        q_idx, n_idx = tree.query_nearest(geoms[out], all_matches=False)
        cells[out[q_idx]] = n_idx
    vals = np.full(len(pts), np.nan)
    for c in np.unique(cells[cells >= 0]):
        es = ctrl.cells[c].entry_set
        if es is not None and ctrl.cells[c].status == "optimal":
            k = cells == c
            r = np.maximum(es.safe_speed(pts[k]), 0.0)  # -inf (no velocity): 0
            vals[k] = np.where(np.isfinite(r), r, np.nan)
    extent = (lo[0], hi[0], lo[1], hi[1])
    return extent, vals.reshape(ny, nx), cells


def start_speed_figure(env: Environment, dec: Decomposition, ctrl, name: str) -> Figure:
    """Second order, handoff design: at each point, the largest speed r such that every
    velocity with |v_i| <= r starts inside the cell's certified set (5b): a smooth image
    (interpolated over a grid of at most :data:`SPEED_GRID` points) clipped to the cells,
    with the cells' outlines and ids. It is small near walls and near the corners whose
    speed limits the cells carry."""
    extent, vals, cells = _speed_grid(env, dec, ctrl)
    fig, ax = _axes(env, f"{name}: certified start speed\n(largest r such that every start "
                         "velocity with |v_x|, |v_y| <= r is certified, FORMULATION 5b)")
    ax.title.set_fontsize(10)
    cmap = colormaps["viridis"].with_extremes(bad=_NO_VALUE)
    finite = np.isfinite(vals)
    lo, hi = _limits(vals[finite])
    im = ax.imshow(np.ma.masked_invalid(vals), origin="lower", extent=extent, cmap=cmap,
                   vmin=lo, vmax=hi, interpolation="bilinear", zorder=1, aspect="equal")
    im.set_gid("start-speed")
    clip = PathPatch(_cell_rings(dec, range(len(dec.cells))), facecolor="none",
                     edgecolor="none", transform=ax.transData)
    ax.add_patch(clip)
    im.set_clip_path(clip)
    coll = PolyCollection([dec.cell_vertices(c) for c in range(len(dec.cells))],
                          facecolors="none", edgecolors="white",
                          linewidths=_edge_width(len(dec.cells)), zorder=2)
    ax.add_collection(coll)
    _colorbar(fig, ax, im, "certified start speed r (map units / time)")
    flat = vals.ravel()
    fills = []
    norm = im.norm
    for c in range(len(dec.cells)):
        v = flat[cells == c]
        v = v[np.isfinite(v)]
        fills.append(cmap(norm(float(np.median(v)))) if len(v) else _NO_VALUE)
    notes = _labels(ax, dec, LABEL_LIMIT, fills)
    handles = [*_hole_handle(env), *_goal(ax, dec), *notes]
    none = [c for c in range(len(dec.cells)) if ctrl.cells[c].entry_set is None
            or ctrl.cells[c].status != "optimal"]
    if none:
        handles.insert(0, Patch(facecolor=_NO_VALUE, edgecolor=_EDGE,
                                label="no certified set (every cell infeasible)"
                                if len(none) == len(dec.cells)
                                else f"no certified set ({len(none):,} cells)"))
    if handles:
        _legend(ax, handles)
    return fig


def jitter_figure(result, name: str) -> Figure:
    fig = Figure(figsize=(6, 4))
    ax = fig.add_subplot()
    r = [p[0] for p in result.jitter_curve]
    f = [100 * p[1] for p in result.jitter_curve]
    ax.plot(r, f, "o-", label="every exit cell certified" + (" (margin design)"
                                                           if result.paper_curve else ""))
    if result.paper_curve:
        ax.plot(r, [100 * p[1] for p in result.paper_curve], "s--",
                label="every exit cell certified (paper's design)")
    if result.goal_curve:
        ax.plot(r, [100 * p[1] for p in result.goal_curve], "^:", color="gray",
                label="goal cells, practical criterion")
    ax.set_xlabel("jitter radius (map units)")
    ax.set_ylabel("samples certified (%)")
    ax.set_ylim(-5, 105)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{name}: {result.name}")
    return fig


def sweep_figure(result, name: str) -> Figure:
    fig = Figure(figsize=(6, 4))
    ax = fig.add_subplot()
    m = [v.magnitude for v in result.variants]
    ax.plot(m, [len(v.certified) for v in result.variants], "o-", label="certified cells")
    ax.axhline(result.variants[0].total, color="gray", ls=":", label="all cells")
    ax.set_xlabel("fraction of the deformation")
    ax.set_ylabel("cells")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title(f"{name}: {result.name}")
    return fig


def pareto_figure(rows: list[dict], front: list[int], best: int | None, name: str) -> Figure:
    """A parameter sweep (``name``: its title, ``sweep.sweep_title``): robustness (smallest
    design radius of the exit cells) against the mean arrival time, one point per setting;
    the Pareto front joined (a marker per point), the suggested point ringed, points that are
    not fully certified (or do not all arrive) greyed."""
    fig = Figure(figsize=(6.5, 4.5))
    ax = fig.add_subplot()
    usable = [i for i, r in enumerate(rows)
              if r["mean_arrival_time"] is not None and r["min_rho_design"] is not None]
    ok = [i for i in usable if _row_ok(rows[i])]
    bad = [i for i in usable if not _row_ok(rows[i])]
    if bad:
        ax.scatter([rows[i]["mean_arrival_time"] for i in bad],
                   [rows[i]["min_rho_design"] for i in bad], marker="x", color=_NO_VALUE,
                   label="not fully certified / not all arrive")
    if ok:
        ax.scatter([rows[i]["mean_arrival_time"] for i in ok],
                   [rows[i]["min_rho_design"] for i in ok], color="#4c72b0", label="settings")
    if front:  # a marker on each point: a front of one point is drawn (and in the legend)
        f = sorted(front, key=lambda i: rows[i]["mean_arrival_time"])
        ax.plot([rows[i]["mean_arrival_time"] for i in f], [rows[i]["min_rho_design"] for i in f],
                "-D", color="#dd8452", lw=1.5, ms=9, mfc="none", mew=1.5, zorder=1,
                label="Pareto front" + (" (one point)" if len(f) == 1 else ""), gid="pareto-front")
    if best is not None:
        b = rows[best]
        ax.scatter([b["mean_arrival_time"]], [b["min_rho_design"]], s=220, facecolors="none",
                   edgecolors="#c44e52", linewidths=2, label=f"suggested: {b['point']}")
    at: dict[tuple, tuple[tuple, list[str]]] = {}  # points with (nearly) equal results share a label
    for i in _sweep_labels(rows, usable):
        xy = (rows[i]["mean_arrival_time"], rows[i]["min_rho_design"])
        key = tuple(float(f"{v:.4g}") for v in xy)
        at.setdefault(key, (xy, []))[1].append(rows[i]["point"].rsplit("-", 1)[-1])
    for xy, ids in at.values():
        ax.annotate(",".join(ids), xy, textcoords="offset points", xytext=(5, 5), fontsize=7,
                    color="#444444")
    ax.margins(0.12)
    ax.set_xlabel("mean arrival time (time units)")
    ax.set_ylabel("min rho_design over exit cells (map units)")
    ax.grid(alpha=0.3)
    if usable:
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no point has arrival times", ha="center", va="center",
                transform=ax.transAxes)
    ax.set_title(f"{name}:\nrobustness against arrival time", fontsize=10)
    return fig


def _row_ok(row: dict) -> bool:
    return (row.get("error") is None and row.get("certified_fraction") == 1
            and row.get("arrived") == 1)


def _sweep_labels(rows: list[dict], idx: list[int], limit: int = 40) -> list[int]:
    """At most ``limit`` point labels (evenly spaced in the list)."""
    if len(idx) <= limit:
        return idx
    step = len(idx) / limit
    return [idx[int(k * step)] for k in range(limit)]
