"""One cell's LP before dualization (FORMULATION 4): what every robot model's constraint
generator builds, and what ``robust.py``, ``solve.py`` and ``margins.py`` read.

* :class:`BoxSet`: an input or velocity box ``{z : A z <= b}`` as stored in
  ``controllers.json``;
* :class:`Layout`: the named blocks of the decision vector ``theta``;
* :class:`CellProblem`: the decision variables with their bounds and costs, and the robust
  constraints as :class:`~polyplan.synthesis.robust.RobustSet` values;
* :class:`Rows`, :func:`with_slack`, :func:`slack_bounds`, :func:`cost_vector`,
  :func:`error_factors`: the pieces a generator assembles them from (the error factors of
  FORMULATION 4d included).

The generators themselves live with their models (:mod:`polyplan.models`); dualization,
solving and the tie-break are shared (``robust.py``, ``solve.py``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from ..cellspec import CellSpec
from ..frame import Frame, snap_relative
from .robust import ErrorFactor, NormTerm, Polytope, RobustSet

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

    def in_frame(self, frame: Frame, power: int) -> BoxSet:
        """The box in a cell's nondimensional frame (:mod:`polyplan.frame`): its bounds,
        speeds (``power`` 1) or accelerations (2), scaled to the frame and rounded to its
        grid (:func:`~polyplan.frame.snap_relative`: the same floats in any units)."""
        f = frame.factor(power)
        if f == 1.0:
            return self
        return BoxSet(self.A, snap_relative(self.b * f), snap_relative(self.vertices * f))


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

    @functools.cached_property
    def size(self) -> int:
        """The length of theta (the blocks are fixed once laid out; read for every LP)."""
        return max(s.stop for s in self.blocks.values())

    def index(self, name: str, i: int = 0) -> int:
        return self.blocks[name].start + i


@dataclass
class CellProblem:
    cell: CellSpec  # in the cell's nondimensional frame
    frame: Frame  # that frame: its origin (map coordinates) and unit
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
    #: the tie-break's weight of each gain block (FORMULATION 4c minimizes the squared norm
    #: of the gains in map units; in a frame whose time unit scales the blocks unequally,
    #: the second order's ``K1 T^2`` and ``K2 T``, they are weighted back); default 1
    gain_weights: dict[str, float] = field(default_factory=dict)
    rho: float = 0.0  # landmark measurement-error radius the rows are robust to (4d)
    delta: float = 0.0  # velocity-error radius the rows are robust to (4d)
    _slack_rows: list | None = field(default=None, init=False, repr=False, compare=False)

    def slack_rows(self) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
        """Which entries of theta are slacks, and per set the rows that have their own slack
        with that slack's index (each slack enters its row alone, as ``- S``). Computed
        once per problem: every tight-slack evaluation reads it."""
        if self._slack_rows is None:
            slack = np.zeros(self.layout.size, dtype=bool)
            for b in self.slack_blocks:
                slack[self.layout.blocks[b]] = True
            per_set = []
            for s in self.sets:
                own = slack & (s.D == -1.0)  # (K, n): row k's own slack
                has = own.any(axis=1)
                per_set.append((has, own.argmax(axis=1)[has]))
            self._slack_rows = [slack, per_set]
        return self._slack_rows[0], self._slack_rows[1]

    def share_slack_rows(self, rows: tuple) -> None:
        """Take ``rows`` (another problem's :meth:`slack_rows`, whose layout and own-slack
        entries are this one's: a cell of the same structure, ``batch.py``) as this
        problem's."""
        self._slack_rows = list(rows)

    @property
    def model(self):
        """The robot model that built this problem (:mod:`polyplan.models`)."""
        from ..models import model_for  # the models import this module

        return model_for(self.order)

    @property
    def tiebreak_hessian(self) -> np.ndarray:
        """The diagonal of the tie-break's Hessian over theta: ``2 w`` on the gains of a
        block of weight ``w`` (:attr:`gain_weights`), 0 elsewhere."""
        h = np.zeros(self.layout.size)
        for b in self.gain_blocks:
            h[self.layout.blocks[b]] = 2.0 * self.gain_weights.get(b, 1.0)
        return h

    @property
    def gain_mask(self) -> np.ndarray:
        m = np.zeros(self.layout.size, dtype=bool)
        for b in self.gain_blocks:
            m[self.layout.blocks[b]] = True
        return m


def with_slack(D: np.ndarray, lay: Layout, name: str, i: int = 0) -> np.ndarray:
    """``D`` with the constraint's own slack variable entering as ``- S``."""
    D = D.copy()
    D[lay.index(name, i)] = -1.0
    return D


def slack_bounds(layout: Layout, slack_blocks) -> tuple[np.ndarray, np.ndarray]:
    lb = np.full(layout.size, -np.inf)
    ub = np.full(layout.size, np.inf)
    for b in slack_blocks:
        ub[layout.blocks[b]] = 0.0
    return lb, ub


def cost_vector(layout: Layout, weights: dict[str, float]) -> np.ndarray:
    cost = np.zeros(layout.size)
    for name, w in weights.items():
        if name in layout.blocks:
            cost[layout.blocks[name]] = w
    return cost


class Rows:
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

    def build(self, Q: Polytope, errors: tuple[ErrorFactor, ...] = (),
              norm: NormTerm | None = None) -> RobustSet:
        K = len(self.d0)
        return RobustSet(Q, np.array(self.C).reshape(-1, self.ds, self.n), np.array(self.c0),
                         np.array(self.D), np.array(self.d0, dtype=float), self.family, self.index,
                         np.broadcast_to(self.C_struct, (K, self.ds, self.n)).copy(),
                         np.array(self.Dm), errors, norm)

    @property
    def u_dirs(self) -> np.ndarray:
        return np.array(self.w).reshape(-1, 2)


def error_factors(W: np.ndarray, n: int, landmark_cols: list[np.ndarray], rho: np.ndarray,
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


def norm_term(W: np.ndarray, gain_cols: np.ndarray, rho: np.ndarray,
              delta: float) -> NormTerm | None:
    """FORMULATION 4d in closed form, for gains that enter ``u`` as ``sum_j k_j (y_j - x)``
    (``K_j = k_j I``): row ``k``'s worst landmark error is ``rho_k ||w_k||_1 ||k||_1`` and its
    worst velocity error ``delta ||w_k||_1``, one :class:`NormTerm` over the gain columns
    (the same rows as :func:`error_factors` gives, with ``m`` epigraph variables for all rows
    instead of one per row and factor). None without errors."""
    w1 = np.abs(np.asarray(W, dtype=float)).sum(axis=1)
    rho = np.asarray(rho, dtype=float)
    if not (len(rho) and float(np.max(rho)) > 0) and not delta > 0:
        return None
    return NormTerm(np.asarray(gain_cols, dtype=int), rho * w1, float(delta) * w1)
