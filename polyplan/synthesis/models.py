"""Constraint generators: one function per robot model (FORMULATION 4a, 4b).

A generator turns a cell's control problem (:class:`~polyplan.cellspec.CellSpec`, in
cell-local coordinates) and the gains into a :class:`CellProblem`: the decision
variables with their bounds and costs, and the robust constraints as
:class:`~polyplan.synthesis.robust.RobustSet` values. Dualization, solving and the
tie-break are shared (``robust.py``, ``solve.py``); a new model (say a general LTI
system with the landmark controller) is one more generator here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cellspec import CellSpec
from .robust import ErrorFactor, Polytope, RobustSet

BOX_NORMALS = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])


@dataclass(frozen=True)
class BoxSet:
    """``{z : A z <= b}`` as stored in ``controllers.json``, with its vertices."""

    A: np.ndarray
    b: np.ndarray
    vertices: np.ndarray

    @staticmethod
    def box(bound: float) -> BoxSet:
        v = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float) * bound
        return BoxSet(BOX_NORMALS.copy(), np.full(4, float(bound)), v)

    def polytope(self) -> Polytope:
        return Polytope(self.A, self.b, self.vertices)


@dataclass
class Layout:
    """Named blocks of the decision vector theta."""

    blocks: dict[str, slice]

    @staticmethod
    def of(**sizes: int) -> Layout:
        out, start = {}, 0
        for name, size in sizes.items():
            out[name] = slice(start, start + size)
            start += size
        return Layout(out)

    @property
    def size(self) -> int:
        return max(s.stop for s in self.blocks.values())

    def index(self, name: str, i: int = 0) -> int:
        return self.blocks[name].start + i


@dataclass
class CellProblem:
    cell: CellSpec  # in local coordinates
    offset: np.ndarray  # local origin, in map coordinates
    order: int
    layout: Layout
    lb: np.ndarray
    ub: np.ndarray
    cost: np.ndarray
    sets: list[RobustSet]
    gain_blocks: tuple[str, ...]  # minimized in the tie-break
    slack_blocks: tuple[str, ...]
    gains: dict[str, list[float]]  # K_h, K_V (, K_vel): for diagnostics
    u_dirs: np.ndarray | None = None  # (K, 2): row k's term in u is u_dirs[k] . u
    rho: float = 0.0  # landmark measurement-error radius the rows are robust to (4d)
    delta: float = 0.0  # velocity-error radius the rows are robust to (4d)

    @property
    def gain_mask(self) -> np.ndarray:
        m = np.zeros(self.layout.size, dtype=bool)
        for b in self.gain_blocks:
            m[self.layout.blocks[b]] = True
        return m


def _with_slack(D: np.ndarray, lay: Layout, name: str, i: int = 0) -> np.ndarray:
    """``D`` with the constraint's own slack variable entering as ``- S``."""
    D = D.copy()
    D[lay.index(name, i)] = -1.0
    return D


def _bounds(layout: Layout, slack_blocks) -> tuple[np.ndarray, np.ndarray]:
    lb = np.full(layout.size, -np.inf)
    ub = np.full(layout.size, np.inf)
    for b in slack_blocks:
        ub[layout.blocks[b]] = 0.0
    return lb, ub


def _cost(layout: Layout, weights: dict[str, float]) -> np.ndarray:
    cost = np.zeros(layout.size)
    for name, w in weights.items():
        if name in layout.blocks:
            cost[layout.blocks[name]] = w
    return cost


class _Rows:
    """Accumulates the rows of one RobustSet, with their structural patterns: an entry
    that depends on the cell's geometry (a normal, a landmark) is structural even where
    this cell happens to make it zero, so every cell of one shape shares one solver."""

    def __init__(self, n_theta: int, ds: int, C_struct: np.ndarray, D_struct: np.ndarray):
        self.n, self.ds = n_theta, ds
        self.C_struct, self.D_struct = C_struct, D_struct
        self.C, self.c0, self.D, self.d0, self.family, self.index = [], [], [], [], [], []
        self.Dm, self.w = [], []

    def add(self, family, index, C, c0, D, d0, w=None):
        """One row; ``w`` is the direction of its ``w . u`` term (for the error factors)."""
        self.w.append(np.zeros(2) if w is None else np.asarray(w, dtype=float))
        self.C.append(C)
        self.c0.append(c0)
        self.D.append(D)
        self.d0.append(d0)
        self.family.append(family)
        self.index.append(index)
        self.Dm.append(self.D_struct | (D != 0))

    def build(self, Q: Polytope, errors: tuple[ErrorFactor, ...] = ()) -> RobustSet:
        K = len(self.d0)
        return RobustSet(Q, np.array(self.C).reshape(-1, self.ds, self.n), np.array(self.c0),
                         np.array(self.D), np.array(self.d0, dtype=float), self.family, self.index,
                         np.broadcast_to(self.C_struct, (K, self.ds, self.n)).copy(),
                         np.array(self.Dm), errors)

    @property
    def u_dirs(self) -> np.ndarray:
        return np.array(self.w).reshape(-1, 2)


def _error_factors(W: np.ndarray, n: int, landmark_cols: list[np.ndarray], rho: np.ndarray,
                   delta: float) -> tuple[ErrorFactor, ...]:
    """FORMULATION 4d: landmark j's measurement error ``delta_j`` (``|delta_j|_inf <= rho``)
    enters every row as ``w . K_j delta_j``, the velocity error ``d`` (``|d|_inf <= delta``)
    as ``w . d``. ``landmark_cols[j][r, c]`` is the index in theta of ``(K_j)_{rc}`` (first
    order: ``K_j = k_j I``, so both diagonal entries name ``k_j`` and the others are -1).
    ``rho`` is per row (the progress row may be asked for more room than the others): the
    box has the largest radius and each row's coefficients are scaled to its own."""
    K = len(W)
    out = []
    R = float(np.max(rho)) if len(rho) else 0.0
    if R > 0:
        box = BoxSet.box(R).polytope()
        scale = (np.asarray(rho, dtype=float) / R)[:, None]
        for j, cols in enumerate(landmark_cols):
            C = np.zeros((K, 2, n))
            mask = np.zeros((K, 2, n), dtype=bool)
            for r in range(2):
                for c in range(2):
                    if cols[r, c] >= 0:
                        # w . K_j delta_j = sum_{r,c} w_r (K_j)_{rc} (delta_j)_c
                        C[:, c, cols[r, c]] += scale[:, 0] * W[:, r]
                        mask[:, c, cols[r, c]] = True
            out.append(ErrorFactor(f"landmark {j}", box, C, np.zeros((K, 2)), mask))
    if delta > 0:
        out.append(ErrorFactor("velocity", BoxSet.box(delta).polytope(), np.zeros((K, 2, n)),
                               W.copy()))
    return tuple(out)


def first_order(cell: CellSpec, offset, K_h, K_V, input_set: BoxSet,
                weights: dict[str, float], rho: float = 0.0, delta: float = 0.0,
                progress_rho: float | None = None) -> CellProblem:
    """FORMULATION 4a: ``xdot = u``, ``u(x) = Y k - (1^T k) x``, s = x, Q = the cell; with
    ``rho``/``delta`` > 0 every row is robust to those measurement/velocity errors (4d).
    ``progress_rho`` (default ``rho``): the landmark-error radius of the progress row alone;
    a value above ``rho`` keeps progress strictly positive under every error of radius
    ``rho``, the boundary included."""
    (c_h,), (c_V,) = K_h, K_V
    Y = cell.landmarks.T  # (2, m)
    m = Y.shape[1]
    nb = len(cell.barrier_faces)
    lay = Layout.of(k=m, beta=1, S_l=1, S_b=nb)
    n = lay.size
    kb = lay.blocks["k"]
    C_struct = np.zeros((2, n), dtype=bool)
    C_struct[:, kb] = True
    D_struct = np.zeros(n, dtype=bool)
    D_struct[kb] = True
    rows = _Rows(n, 2, C_struct, D_struct)

    def u_dot(w):
        """w . u(x) = (Y^T w) . k - (1^T k) (w . x): its C (x-coefficients) and D parts."""
        C = np.zeros((2, n))
        C[:, kb] = -np.asarray(w)[:, None]
        D = np.zeros(n)
        D[kb] = Y.T @ w
        return C, D

    C, D = u_dot(cell.n)
    rows.add("progress", None, C, np.zeros(2), _with_slack(D, lay, "beta"), 0.0, cell.n)
    rows.add("clf", None, C, c_V * cell.n, _with_slack(D, lay, "S_l"), c_V * cell.v0, cell.n)
    for j, i in enumerate(cell.barrier_faces):
        a = cell.A[i]
        C, D = u_dot(a)
        rows.add("barrier", i, C, c_h * a, _with_slack(D, lay, "S_b", j), -c_h * cell.b[i], a)
    for r, (a, bu) in enumerate(zip(input_set.A, input_set.b, strict=True)):
        C, D = u_dot(a)
        rows.add("input", r, C, np.zeros(2), D, -bu, a)
    Q = Polytope(cell.A, cell.b, cell.vertices)
    lb, ub = _bounds(lay, ("beta", "S_l", "S_b"))
    cols = [np.array([[kb.start + j, -1], [-1, kb.start + j]]) for j in range(m)]
    row_rho = np.full(len(rows.d0), float(rho))
    row_rho[0] = rho if progress_rho is None else float(progress_rho)  # row 0: progress
    errors = _error_factors(rows.u_dirs, n, cols, row_rho, delta)
    return CellProblem(cell, np.asarray(offset, float), 1, lay, lb, ub, _cost(lay, weights),
                       [rows.build(Q, errors)], ("k",), ("beta", "S_l", "S_b"),
                       {"K_h": list(K_h), "K_V": list(K_V)}, rows.u_dirs, rho, delta)


def second_order(cell: CellSpec, offset, K_h, K_V, K_vel, input_set: BoxSet | None,
                 velocity_set: BoxSet, weights: dict[str, float], Q: Polytope | None = None,
                 walls: tuple = ()) -> CellProblem:
    """FORMULATION 4b: ``xddot = u``, ``u = sum_j K1_j (y_j - x) + K2 v``,
    s = (x, v), Q = cell x velocity set. The handoff design (5b) passes the cell's
    certified set as ``Q`` and its carried walls ``(a, b)`` (``h = b - a . x``): each gets
    the ECBF row of a face (family ``handoff``, slack ``S_h``, weighted like ``S_b``)."""
    k0, k1 = K_h
    c0, c1 = K_V
    (c_w,) = K_vel
    Ybar = cell.landmarks.ravel()  # (2m,)
    m = len(cell.landmarks)
    nb = len(cell.barrier_faces)
    nw = len(velocity_set.b)
    nh = len(walls)
    lay = Layout.of(K1=2 * 2 * m, K2=4, S_l=1, S_b=nb, S_w=nw, S_h=nh)
    n = lay.size
    k1s, k2s = lay.blocks["K1"], lay.blocks["K2"]
    C_struct = np.zeros((4, n), dtype=bool)
    C_struct[0:2, k1s] = True
    C_struct[2:4, k2s] = True
    D_struct = np.zeros(n, dtype=bool)
    D_struct[k1s] = True
    rows = _Rows(n, 4, C_struct, D_struct)

    def u_dot(w):
        """w . u = w^T K1 Ybar - w^T Kbar x + w^T K2 v, with K1 and K2 stored row-major."""
        w = np.asarray(w, dtype=float)
        C = np.zeros((4, n))
        D = np.zeros(n)
        D[k1s] = np.outer(w, Ybar).ravel()
        K1c = np.zeros((2, 2, 2 * m))  # [x-coordinate c, row r, column]
        for c in range(2):
            K1c[c, :, c::2] = -w[:, None]
        C[0:2, k1s] = K1c.reshape(2, -1)
        K2c = np.zeros((2, 2, 2))
        for c in range(2):
            K2c[c, :, c] = w
        C[2:4, k2s] = K2c.reshape(2, -1)
        return C, D

    z2 = np.zeros(2)
    C, D = u_dot(cell.n)
    rows.add("clf", None, C, np.concatenate([c0 * cell.n, c1 * cell.n]), _with_slack(D, lay, "S_l"),
             c0 * cell.v0, cell.n)
    for j, i in enumerate(cell.barrier_faces):
        a = cell.A[i]
        C, D = u_dot(a)
        rows.add("barrier", i, C, np.concatenate([k0 * a, k1 * a]), _with_slack(D, lay, "S_b", j),
                 -k0 * cell.b[i], a)
    for j, (a, bw) in enumerate(zip(velocity_set.A, velocity_set.b, strict=True)):
        C, D = u_dot(a)
        rows.add("velocity", j, C, np.concatenate([z2, c_w * a]), _with_slack(D, lay, "S_w", j),
                 -c_w * bw, a)
    for j, (a, bh) in enumerate(walls):
        a = np.asarray(a, dtype=float)
        C, D = u_dot(a)
        rows.add("handoff", j, C, np.concatenate([k0 * a, k1 * a]), _with_slack(D, lay, "S_h", j),
                 -k0 * float(bh), a)
    if input_set is not None:
        for r, (a, bu) in enumerate(zip(input_set.A, input_set.b, strict=True)):
            C, D = u_dot(a)
            rows.add("input", r, C, np.zeros(4), D, -bu, a)
    if Q is None:
        Q = Polytope(cell.A, cell.b, cell.vertices).product(velocity_set.polytope())
    lb, ub = _bounds(lay, ("S_l", "S_b", "S_w", "S_h"))
    weights = dict(weights)
    if nh and "S_b" in weights:
        weights.setdefault("S_h", weights["S_b"])
    return CellProblem(cell, np.asarray(offset, float), 2, lay, lb, ub, _cost(lay, weights),
                       [rows.build(Q)], ("K1", "K2"), ("S_l", "S_b", "S_w", "S_h"),
                       {"K_h": list(K_h), "K_V": list(K_V), "K_vel": list(K_vel)}, rows.u_dirs)
