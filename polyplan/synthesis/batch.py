"""The LP data of many first-order exit cells of one structure, built at once (FORMULATION
4a, 4d; the margin design's cells).

Cells with the same numbers of vertices, barrier faces and landmarks have rows, radius LPs,
dual LPs and tie-break QPs of the same shapes and sparsity patterns. Building them one cell
at a time costs more than solving them (some 700 small numpy calls per cell); this module
builds each array for all the cells of a structure in one vectorized pass, with the same
operations on the same numbers, so that every cell's data is **bit for bit** what the
one-cell builders give (``single_integrator.first_order`` and ``with_errors``,
``margins._rows``, ``robust.dual_program``, ``robust.vertex_program``;
``tests/test_batch.py`` compares them array by array). The solving stays per cell, in
``designs/margin.py``, with the same calls in the same order for each solver, so the
gains are the same as a cell-by-cell design's, to the last digit.

What is not of this form (goal cells, a cell whose design radius is 0, so that its rows
have no norm term) is left to the one-cell path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cellspec import CellSpec
from ..frame import Frame, snap_relative
from .problem import BoxSet, CellProblem, Layout, cost_vector, slack_bounds
from .robust import LinearProgram, NormTerm, Polytope, RobustSet, _norm_rows


def structure(cell: CellSpec) -> tuple[int, int, int]:
    """What a cell's LP shapes depend on: its vertices, barrier faces and landmarks."""
    return (len(cell.vertices), len(cell.barrier_faces), len(cell.landmarks))


@dataclass
class Nominal:
    """The nominal rows (FORMULATION 4a) of ``B`` cells of one structure, stacked: what
    :func:`~polyplan.models.single_integrator.first_order` builds for each."""

    cells: list[CellSpec]  # each in its nondimensional frame
    frames: list[Frame]
    layout: Layout
    lb: np.ndarray
    ub: np.ndarray
    cost: np.ndarray
    gains: list[dict[str, list[float]]]  # per cell, in its frame
    W: np.ndarray  # (B, K, 2): each row's direction in u
    C: np.ndarray  # (B, K, 2, n)
    c0: np.ndarray  # (B, K, 2)
    D: np.ndarray  # (B, K, n)
    d0: np.ndarray  # (B, K)
    C_mask: np.ndarray  # (K, 2, n), the same for every cell
    D_mask: np.ndarray  # (B, K, n)
    family: list[str]
    index: list[list[int | None]]  # per cell
    A: np.ndarray  # (B, nv, 2): the cells' face normals
    b: np.ndarray  # (B, nv)
    V: np.ndarray  # (B, nv, 2): their vertices
    coef: np.ndarray  # (B, K, nv, n): the rows at the vertices, theta's coefficients
    const: np.ndarray  # (B, K, nv): ... and constants
    slack_rows: tuple | None = None  # CellProblem.slack_rows() of every cell (shared)

    def problem(self, i: int, norm: NormTerm | None = None, rho: float = 0.0,
                delta: float = 0.0) -> CellProblem:
        """Cell ``i``'s :class:`CellProblem`, as ``first_order`` builds it (views); with
        ``norm``, as ``with_errors`` makes it at the radii ``rho`` and ``delta``."""
        rset = RobustSet(Polytope(self.A[i], self.b[i], self.V[i]), self.C[i], self.c0[i],
                         self.D[i], self.d0[i], self.family, self.index[i],
                         self.C_mask, self.D_mask[i], (), norm)
        prob = CellProblem(self.cells[i], self.frames[i], 1, self.layout, self.lb, self.ub,
                           self.cost, [rset], ("k",), ("beta", "S_l", "S_b"), self.gains[i],
                           self.W[i], rho=rho, delta=delta)
        # the slacks' rows are the structure's (its slack columns of D hold the own-slack
        # -1 entries only): computed for the first problem built, shared with the others
        if self.slack_rows is None:
            self.slack_rows = prob.slack_rows()
        else:
            prob.share_slack_rows(self.slack_rows)
        return prob

    def rows(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell ``i``'s vertex rows over the gains, as ``margins._rows`` gives them."""
        kb = self.layout.blocks["k"]
        nv = self.V.shape[1]
        G = self.coef[i][:, :, kb].reshape(-1, kb.stop - kb.start)
        w1 = np.abs(self.W[i]).sum(axis=1)
        return G, self.const[i].ravel(), np.repeat(w1, nv)


def nominal(cells: list[CellSpec], frames: list[Frame], K_h, K_V, input_set: BoxSet,
            weights: dict[str, float]) -> Nominal:
    """:func:`~polyplan.models.single_integrator.first_order` (without errors) of the exit
    cells ``cells`` (each in its ``frames`` entry, one structure), for all at once; the
    gains ``K_h``, ``K_V`` and ``input_set`` in map units (moved to each cell's frame here,
    as ``Setup.nominal`` does)."""
    T = np.array([f.time for f in frames])
    # (B,): Model.frame_gains, per cell
    c_h, c_V = snap_relative(float(K_h[0]) * T), snap_relative(float(K_V[0]) * T)
    B = len(cells)
    first = cells[0]
    m, nb = len(first.landmarks), len(first.barrier_faces)
    lay = Layout.of(k=m, beta=1, S_l=1, S_b=nb)
    n = lay.size
    kb = lay.blocks["k"]
    A = np.stack([c.A for c in cells])
    b = np.stack([c.b for c in cells])
    V = np.stack([c.vertices for c in cells])
    Y = np.stack([c.landmarks for c in cells])  # (B, m, 2): each cell's Y.T
    bf = np.array([c.barrier_faces for c in cells], dtype=int).reshape(B, nb)
    nvec = np.stack([c.n for c in cells])
    v0 = np.array([c.v0 for c in cells], dtype=float)
    rows = np.arange(B)[:, None]
    Abf = A[rows, bf]  # (B, nb, 2)
    nI = len(input_set.A)
    input_b = np.stack([input_set.in_frame(f, 1).b for f in frames])  # (B, nI)
    W = np.concatenate([nvec[:, None], nvec[:, None], Abf,
                        np.broadcast_to(input_set.A, (B, nI, 2))], axis=1)  # (B, K, 2)
    K = W.shape[1]
    C = np.zeros((B, K, 2, n))
    C[:, :, :, kb] = -W[:, :, :, None]
    D = np.zeros((B, K, n))
    D[:, :, kb] = np.matmul(Y[:, None], W[:, :, :, None])[:, :, :, 0]
    c0 = np.zeros((B, K, 2))
    c0[:, 1] = c_V[:, None] * nvec
    c0[:, 2:2 + nb] = c_h[:, None, None] * Abf
    d0 = np.concatenate([np.zeros((B, 1)), (c_V * v0)[:, None], -c_h[:, None] * b[rows, bf],
                         -input_b], axis=1).astype(float)
    C_mask = np.zeros((K, 2, n), dtype=bool)
    C_mask[:, :, kb] = True
    D_mask = C_mask[None, :, 0, :] | (D != 0)
    own = [lay.index("beta"), lay.index("S_l")] + [lay.index("S_b", j) for j in range(nb)]
    D[:, np.arange(len(own)), own] = -1.0
    D_mask[:, np.arange(len(own)), own] = True
    family = ["progress", "clf"] + ["barrier"] * nb + ["input"] * nI
    index = [[None, None] + list(c.barrier_faces) + list(range(nI)) for c in cells]
    lb, ub = slack_bounds(lay, ("beta", "S_l", "S_b"))
    coef = np.einsum("bvi,bkin->bkvn", V, C) + D[:, :, None, :]
    const = c0 @ V.transpose(0, 2, 1) + d0[:, :, None]
    return Nominal(list(cells), list(frames), lay, lb, ub, cost_vector(lay, weights),
                   [{"K_h": [float(c_h[j])], "K_V": [float(c_V[j])]} for j in range(B)], W, C,
                   c0, D, d0, C_mask, D_mask,
                   family, index, A, b, V, coef, const)


@dataclass
class Robust:
    """The robust rows (FORMULATION 4d, the closed-form norm term) of some cells of a
    :class:`Nominal`, with their dual LPs and tie-break vertex forms, stacked."""

    nominal: Nominal
    which: np.ndarray  # (B',): the cells, indices into nominal
    rho: np.ndarray
    delta: np.ndarray
    scale: np.ndarray  # (B', K): the norm term of every row
    norm_const: np.ndarray  # (B', K)
    dual_A: np.ndarray  # (B', rows, cols)
    dual_uba: np.ndarray  # (B', rows)
    dual_lba: np.ndarray  # (B', rows)
    dual: LinearProgram  # the dual LP's parts shared by every cell (A, uba, lba: cell 0's)
    vertex_A: np.ndarray  # (B', rows, cols)
    vertex_uba: np.ndarray
    vertex: LinearProgram  # the vertex form's shared parts
    norm_cols: np.ndarray  # the gains' columns, the norm term's variables

    def problem(self, j: int) -> CellProblem:
        """The robust problem of the ``j``-th of these cells, as ``with_errors`` builds it."""
        norm = NormTerm(self.norm_cols, self.scale[j], self.norm_const[j])
        return self.nominal.problem(int(self.which[j]), norm, float(self.rho[j]),
                                    float(self.delta[j]))

    def dual_program(self, j: int) -> LinearProgram:
        d = self.dual
        return LinearProgram(self.dual_A[j], self.dual_lba[j], self.dual_uba[j], d.lbx, d.ubx,
                             d.cost, d.n_theta, d.pattern)

    def vertex_program(self, j: int) -> LinearProgram:
        v = self.vertex
        return LinearProgram(self.vertex_A[j], v.lba, self.vertex_uba[j], v.lbx, v.ubx,
                             v.cost, v.n_theta, v.pattern)


def _cols(layout: Layout) -> tuple[int, int]:
    kb = layout.blocks["k"]
    return kb.start, kb.stop


def robust(nom: Nominal, which: np.ndarray, rho: np.ndarray, delta: np.ndarray,
           progress_rho: np.ndarray) -> Robust:
    """``with_errors`` of the cells ``which`` of ``nom`` at their radii (every one with a
    norm term: some radius above 0), and their ``dual_program`` and ``vertex_program``."""
    which = np.asarray(which, dtype=int)
    B = len(which)
    K = nom.W.shape[1]
    lay = nom.layout
    n = lay.size
    k0, k1 = _cols(lay)
    m = k1 - k0
    nv = nom.V.shape[1]
    w1 = np.abs(nom.W[which]).sum(axis=2)  # (B, K)
    row_rho = np.repeat(np.asarray(rho, dtype=float)[:, None], K, axis=1)
    row_rho[:, 0] = progress_rho
    scale = row_rho * w1
    const = np.asarray(delta, dtype=float)[:, None] * w1
    if np.any(scale < 0):
        raise ValueError("a norm term's scales must be non-negative (else it is not convex)")
    C, c0, D, d0 = nom.C[which], nom.c0[which], nom.D[which], nom.d0[which]
    G, h = nom.A[which], nom.b[which]

    # the dual LP (robust.dual_program with one set, Q the cell, a norm term, no factors)
    n_lam, n_eq, n_in = K * nv, K * 2, K
    cols = n + n_lam + m
    A = np.zeros((B, n_eq + n_in, cols))
    P = np.zeros((n_eq + n_in, cols), dtype=bool)
    lba = np.empty((B, n_eq + n_in))
    uba = np.empty((B, n_eq + n_in))
    rk, ck = np.arange(K)[:, None] * 2, np.arange(K)[:, None] * nv + n
    ri, ci = rk + np.arange(2), ck + np.arange(nv)  # (K, 2), (K, nv)
    A[:, ri.ravel(), :n] = -C.reshape(B, K * 2, n)
    P[ri.ravel(), :n] = nom.C_mask.reshape(K * 2, n)
    A[:, ri[:, :, None], ci[:, None, :]] = G.transpose(0, 2, 1)[:, None]
    P[ri[:, :, None], ci[:, None, :]] = True
    lba[:, ri] = uba[:, ri] = c0
    r2 = n_eq + np.arange(K)
    A[:, r2, :n] = D
    P[r2, :n] = nom.D_mask[which[0]]  # the pattern of the first (the LP's cache key adds A != 0)
    A[:, r2[:, None], ci] = h[:, None, :]
    P[r2[:, None], ci] = True
    lba[:, r2] = -np.inf
    uba[:, r2] = -d0
    A[:, r2, n + n_lam:] = scale[:, :, None]
    P[r2, n + n_lam:] = True
    uba[:, r2] -= const
    NA, nu = _norm_rows([np.arange(k0, k1)], cols, n + n_lam)
    dual_A = np.concatenate([A, np.broadcast_to(NA, (B, *NA.shape))], axis=1)
    dual_lba = np.concatenate([lba, np.full((B, len(nu)), -np.inf)], axis=1)
    dual_uba = np.concatenate([uba, np.broadcast_to(nu, (B, len(nu)))], axis=1)
    dual = LinearProgram(dual_A[0], dual_lba[0], dual_uba[0],
                         np.concatenate([nom.lb, np.zeros(n_lam + m)]),
                         np.concatenate([nom.ub, np.full(n_lam + m, np.inf)]),
                         np.concatenate([nom.cost, np.zeros(n_lam + m)]), n,
                         np.vstack([P, NA != 0]))

    # the vertex form (robust.vertex_program with the same set)
    nx = n + m
    coef = nom.coef[which]  # (B, K, nv, n)
    Dm = nom.D_mask[which[0]]
    pat = (nom.C_mask.any(axis=1) | Dm)[:, None, :].repeat(nv, axis=1)
    E = np.broadcast_to(scale[:, :, None, None], (B, K, nv, m))
    Epat = np.ones((K, nv, m), dtype=bool)
    r = nom.const[which] + const[:, :, None]
    block = np.concatenate([coef, E], axis=3).reshape(B, -1, nx)
    pats = np.concatenate([pat, Epat], axis=2).reshape(-1, nx)
    NV, nvu = _norm_rows([np.arange(k0, k1)], nx, n)
    vertex_A = np.concatenate([block, np.broadcast_to(NV, (B, *NV.shape))], axis=1)
    vertex_uba = np.concatenate([-r.reshape(B, -1), np.broadcast_to(nvu, (B, len(nvu)))], axis=1)
    vertex = LinearProgram(vertex_A[0], np.full(vertex_A.shape[1], -np.inf), vertex_uba[0],
                           np.concatenate([nom.lb, np.zeros(m)]),
                           np.concatenate([nom.ub, np.full(m, np.inf)]),
                           np.concatenate([nom.cost, np.zeros(m)]), n,
                           np.vstack([pats, NV != 0]))
    return Robust(nom, which, np.asarray(rho, float), np.asarray(delta, float), scale, const,
                  dual_A, dual_uba, dual_lba, dual, vertex_A, vertex_uba, vertex,
                  np.arange(k0, k1))
