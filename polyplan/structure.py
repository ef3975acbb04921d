"""What the certificates take from the stored cells and must not trust (FORMULATION 5, 5b):
every cell's faces ``A, b`` are those of its vertices (CCW, strictly convex), its barrier
faces are all faces but the exit face, ``n, v0`` are FORMULATION 3's, and an exit cell hands
off to another cell through a face of that cell (the same two end points, reversed) that is
not its exit face. Otherwise a hand-edited ``controllers.json`` could, e.g., hand a cell off
to itself and be "certified".

:func:`cell_failures` is the rule for one cell, and the only code that writes the sentences.
Applied cell by cell it costs about 150 us a cell (numpy's overhead on arrays of a few
numbers: a second on a 6,000-cell map), so :func:`structure_failures` first screens all the
cells at once (:func:`screen`: the same formulas on stacked arrays) and applies the rule only
to the cells the screen does not clear. The screen clears a cell only where the rule would
find nothing: where it recomputes a value (the faces) it compares with half the rule's
tolerances, so that a last-bit difference between a stacked and a per-cell computation
cannot matter, and whatever it does not vouch for (goal cells, unexpected shapes or types,
non-finite numbers, a difference between half the tolerance and the tolerance) goes to the
rule. A screen that clears too little is slower; it can never make a cell pass.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .cellspec import CellSpec, lyapunov
from .geometry.polygon import fmt_point, halfspaces
from .tolerances import STRUCTURE_TOL
from .vocab import EXIT

#: The rule's comparisons are absolute only (``rtol=0``; its tolerances are scaled by the
#: cell's size already): numpy's default relative tolerance of 1e-5 on top let a stored face
#: offset ``b`` move by 5e-3 on a 540-unit hall, 10,000 times the tolerance, and the
#: certificate evaluates the barrier rows with the stored faces. The screen allows no more.
ALLCLOSE_RELATIVE = 0.0
#: The fraction of the rule's tolerances within which the screen clears a recomputed value.
SCREEN_FRACTION = 0.5


def cell_failures(s: CellSpec, by_id: dict[int, CellSpec]) -> list[str]:
    """The inconsistencies of one stored cell ``s`` (``by_id``: the stored cells by id, for
    the next cell), each a sentence, the first that stops the checks last."""
    out: list[str] = []

    def bad(what: str) -> list[str]:
        out.append(f"the stored cell is inconsistent: {what}")
        return out

    d = len(s.vertices)
    scale = float(np.max(np.abs(s.vertices)))  # the coordinates' round-off (no floor: any units)
    tol = STRUCTURE_TOL * scale
    A, b = halfspaces(s.vertices)
    if s.A.shape != A.shape or not np.allclose(s.A, A, rtol=0.0, atol=STRUCTURE_TOL) \
            or not np.allclose(s.b, b, rtol=0.0, atol=tol):
        return bad("its faces A, b are not those of its vertices")
    e1 = np.roll(s.vertices, -1, axis=0) - s.vertices
    e2 = np.roll(e1, -1, axis=0)
    turn = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    if np.any(turn <= 0):
        return bad("its vertices are not strictly convex and counter-clockwise")
    if s.mode == EXIT:
        if s.exit_face is None or not 0 <= s.exit_face < d:
            return bad(f"exit face {s.exit_face} is not a face of the cell")
        want = tuple(i for i in range(d) if i != s.exit_face)
    elif s.goal_point is not None:  # a goal region (FORMULATION 4e): the goal inside it
        if s.goal_vertex is not None:
            return bad("it has both a goal vertex and a goal region's goal")
        if not float(np.min(b - A @ np.asarray(s.goal_point, dtype=float))) > tol:
            return bad(f"the goal {fmt_point(s.goal_point)} is not inside the goal region")
        want = tuple(range(d))
    else:
        if s.goal_vertex is None or not 0 <= s.goal_vertex < d:
            return bad(f"goal vertex {s.goal_vertex} is not a vertex of the cell")
        want = tuple(range(d))
    if tuple(s.barrier_faces) != want:
        bad(f"its barrier faces {list(s.barrier_faces)} are not every face but the "
            f"exit face ({list(want)})")
    n, v0 = lyapunov(s.A, s.b, s.vertices, s.mode, s.exit_face, s.goal_vertex)
    if not np.allclose(s.n, n, rtol=0.0, atol=STRUCTURE_TOL) or not abs(s.v0 - v0) <= tol:
        bad("its Lyapunov direction n, v0 is not FORMULATION 3's")
    if s.mode != EXIT:
        return out
    nxt = by_id.get(s.next_cell)
    if nxt is None or s.next_cell == s.id:
        return bad(f"it hands off to {'itself' if nxt is not None else 'no cell'} "
                   f"(next cell {s.next_cell})")
    p, q = s.vertices[s.exit_face], s.vertices[(s.exit_face + 1) % d]
    nv = nxt.vertices  # the faces (i, i + 1) of the next cell that run from q to p
    shared = np.flatnonzero(np.isclose(nv, q, rtol=0.0, atol=tol).all(axis=1)
                            & np.isclose(np.roll(nv, -1, axis=0), p, rtol=0.0, atol=tol).all(axis=1))
    if not len(shared):
        bad(f"its exit face is not a face of the next cell {nxt.id}")
    elif nxt.mode == EXIT and nxt.exit_face == shared[0]:
        bad(f"the next cell {nxt.id} exits back through the same face")
    return out


def _is_index(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool)


def _plain_polygon(v) -> bool:
    """A float ``(d, 2)`` array with ``d >= 3``: what the stacked formulas assume."""
    return isinstance(v, np.ndarray) and v.dtype == np.float64 and v.ndim == 2 \
        and v.shape[1] == 2 and v.shape[0] >= 3


def _screenable(s: CellSpec, nxt: CellSpec | None) -> bool:
    """An exit cell whose stored values have the shapes and types the rule expects and whose
    integer structure (exit face, barrier faces, next cell) is what the rule asks for."""
    if s.mode != EXIT or nxt is None or s.next_cell == s.id or not _plain_polygon(s.vertices):
        return False
    d = len(s.vertices)
    e = s.exit_face
    if not _is_index(e) or not 0 <= e < d:
        return False
    if not (isinstance(s.A, np.ndarray) and s.A.shape == (d, 2) and isinstance(s.b, np.ndarray)
            and s.b.shape == (d,) and isinstance(s.n, np.ndarray) and s.n.shape == (2,)
            and isinstance(s.v0, (float, np.floating))):
        return False
    if tuple(s.barrier_faces) != tuple(i for i in range(d) if i != e):
        return False
    return _plain_polygon(nxt.vertices) and (nxt.exit_face is None or _is_index(nxt.exit_face))


def _within(x: np.ndarray, y: np.ndarray, atol) -> np.ndarray:
    """``|x - y| <= SCREEN_FRACTION (atol + ALLCLOSE_RELATIVE |y|)`` with both finite: the
    rule's ``np.isclose(x, y, atol=atol)`` with a fraction of its tolerance."""
    return np.isfinite(x) & np.isfinite(y) \
        & (np.abs(x - y) <= SCREEN_FRACTION * (atol + ALLCLOSE_RELATIVE * np.abs(y)))


def screen(specs: Sequence[CellSpec], by_id: dict[int, CellSpec]) -> np.ndarray:
    """For every stored cell: True when :func:`cell_failures` would find nothing in it,
    decided for all cells at once (False: apply the rule). Exit cells are screened, grouped
    by their number of vertices; goal cells (a few per map) are left to the rule."""
    clear = np.zeros(len(specs), dtype=bool)
    row = {id(s): i for i, s in enumerate(specs)}
    groups: dict[int, list[int]] = {}
    nxt_of = np.full(len(specs), -1)
    for i, s in enumerate(specs):
        nxt = by_id.get(s.next_cell) if s.mode == EXIT else None
        if _screenable(s, nxt):
            groups.setdefault(len(s.vertices), []).append(i)
            nxt_of[i] = row[id(nxt)]
    if not groups:
        return clear
    # every cell's vertices and their successors (row k: the face k -> k + 1), NaN-padded to
    # the largest cell (NaN is close to nothing)
    by_size: dict[int, list[int]] = {}
    for i, s in enumerate(specs):
        if _plain_polygon(s.vertices):
            by_size.setdefault(len(s.vertices), []).append(i)
    dmax = max(by_size)
    head = np.full((len(specs), dmax, 2), np.nan)
    tail = np.full((len(specs), dmax, 2), np.nan)
    for d, members in by_size.items():
        P = np.stack([specs[i].vertices for i in members])
        head[members, :d] = P
        tail[members, :d] = np.roll(P, -1, axis=1)
    nxt_exit = np.array([-1 if s.mode != EXIT or s.exit_face is None or not _is_index(s.exit_face)
                         else int(s.exit_face) for s in specs])
    with np.errstate(invalid="ignore", divide="ignore"):  # a degenerate cell is not cleared
        for d, members in groups.items():
            clear[members] = _screen_group(specs, members, d, head, tail, nxt_of, nxt_exit)
    return clear


def _screen_group(specs, members: list[int], d: int, head, tail, nxt_of, nxt_exit) -> np.ndarray:
    """:func:`screen` of the exit cells ``members``, all of ``d`` vertices (``head``,
    ``tail``: every cell's faces' end points, NaN-padded; ``nxt_of``: the row of each cell's
    next cell; ``nxt_exit``: each cell's exit face, -1 for none)."""
    P = np.stack([specs[i].vertices for i in members])  # (N, d, 2)
    A = np.stack([specs[i].A for i in members])
    b = np.stack([specs[i].b for i in members])
    n = np.stack([specs[i].n for i in members])
    v0 = np.array([float(specs[i].v0) for i in members])
    e = np.array([int(specs[i].exit_face) for i in members])
    k = np.arange(len(members))
    tol = STRUCTURE_TOL * np.abs(P).max(axis=(1, 2))
    # the faces of the vertices (geometry.polygon.halfspaces, stacked), within half the rule's
    # tolerances of the stored ones
    edge = np.roll(P, -1, axis=1) - P
    normal = np.stack([edge[..., 1], -edge[..., 0]], axis=-1)
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    offset = np.einsum("kij,kij->ki", normal, P)
    ok = np.isfinite(P).all(axis=(1, 2)) & _within(A, normal, STRUCTURE_TOL).all(axis=(1, 2)) \
        & _within(b, offset, tol[:, None]).all(axis=1)
    # strictly convex and counter-clockwise: the rule's formula, element for element
    e2 = np.roll(edge, -1, axis=1)
    ok &= (edge[..., 0] * e2[..., 1] - edge[..., 1] * e2[..., 0] > 0).all(axis=1)
    # FORMULATION 3 for an exit cell: n = -a_e, v0 = b_e (of the stored faces); the rule
    # compares v0 with its absolute tolerance only
    ok &= _within(n, -A[k, e], STRUCTURE_TOL).all(axis=1) \
        & (np.abs(v0 - b[k, e]) <= SCREEN_FRACTION * tol)
    # the handoff face: faces of the next cell from q = p_(e+1) to p = p_e, the first of them
    # not the next cell's exit face (np.isclose as the rule calls it, on the same numbers)
    p, q = P[k, e], P[k, (e + 1) % d]
    nx = nxt_of[members]
    at = np.where(np.isfinite(tol), tol, 0.0)[:, None, None]  # a non-finite cell is not cleared
    shared = np.isclose(head[nx], q[:, None, :], rtol=0.0, atol=at).all(axis=2) \
        & np.isclose(tail[nx], p[:, None, :], rtol=0.0, atol=at).all(axis=2)
    back = (nxt_exit[nx] >= 0) & (nxt_exit[nx] == np.argmax(shared, axis=1))
    return ok & shared.any(axis=1) & ~back


def failures(specs: Sequence[CellSpec]) -> dict[int, list[str]]:
    """The inconsistencies of the stored cells ``specs``, by cell id (the cells of a
    duplicated id together, in order): :func:`cell_failures` of every cell that
    :func:`screen` does not clear."""
    by_id = {s.id: s for s in specs}
    clear = screen(specs, by_id)
    out: dict[int, list[str]] = {}
    for s, ok in zip(specs, clear, strict=True):
        if not ok:
            lines = cell_failures(s, by_id)
            if lines:
                out.setdefault(s.id, []).extend(lines)
    return out


def structure_failures(ctrl) -> dict[int, list[str]]:
    """:func:`failures` of the cells of ``ctrl`` (a Controllers value)."""
    return failures([c.spec for c in ctrl.cells])
