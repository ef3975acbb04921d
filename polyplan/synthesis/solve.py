"""Solve one cell: CasADi conic (HiGHS by default), tie-break, tight slacks, diagnostics.

FORMULATION 4 and 4c. The LP (dual or vertex formulation) is solved through CasADi's
``conic`` interface; a solver object is built once per sparsity pattern and reused with
new numbers for every cell of that structure. The tie-break then minimizes the squared
norm of the gains subject to the same constraints and ``objective <= J* + tol`` (a
strictly convex QP in the gains), so the gains are unique. The reported slacks are the
tight values implied by those gains. An infeasible cell is solved again with its slacks
allowed above zero (elastic), and the constraints that still fail are reported with the
vertex where they fail worst and a hint.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import os
import sys
import threading
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..errors import ConfigError, DesignError
from ..geometry.polygon import fmt_point
from ..tolerances import (
    INPUT_ROUNDOFF,
    RELAX_TOL,
    ROUNDOFF_TOL,
    SLACK_TOL,
    TIEBREAK_RETRY_TOL,
    TIEBREAK_TOL,
    WORKING_SET_TOL,
)
from ..vocab import EXIT, INFEASIBLE, OPTIMAL
from .problem import CellProblem
from .robust import LinearProgram, dual_program, vertex_program, worst_values

#: Iterations of HiGHS's QP solver at most (a tie-break QP needs tens).
QP_ITERATION_LIMIT = 10_000

#: A tie-break QP of more rows than this is solved on a working set of them
#: (:func:`_tiebreak_qp`): second order's vertex form enumerates every vertex of the
#: certified set or of cell x velocity box, some 500 rows for 31 variables.
WORKING_SET_ROWS = 128

# plugins that print to stdout whatever their options say: when solving, when built
_CHATTY_CALLS = {"clp", "cbc", "qpoases"}  # qpOASES: its error chains ignore printLevel
_CHATTY_BUILD = _CHATTY_CALLS | {"qpoases"}
# plugins whose CasADi interface hot-starts every call after the first from the previous
# one's working set: their result depends (in the last digits) on the calls before it.
# ConicCache.cold_start() makes their next call start cold (a fresh solver object, about
# 0.3 ms for qpOASES); the synthesize stage does so at fixed cell indices, so that a cell's
# gains do not depend on how a parallel run splits the cells (HiGHS keeps no state).
_HOTSTARTING = {"qpoases"}


def _libc_flush() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # pragma: no cover - not a glibc-like platform
        pass


_QUIET_LOCK = threading.Lock()
_QUIET_USERS = 0  # threads inside _quiet(True): fd 1 is redirected while this is above 0
_QUIET_SAVED: tuple | None = None


@contextlib.contextmanager
def _quiet(enabled: bool):
    """Silence C-level stdout (file descriptor 1) for solvers that cannot be told to. The
    redirection is process-wide, so it is shared: the first thread in redirects, the last
    one out restores (threads of an API user, or of a Dask worker, each running a design;
    what other threads print meanwhile is lost too)."""
    global _QUIET_USERS, _QUIET_SAVED
    if not enabled:
        yield
        return
    with _QUIET_LOCK:
        if _QUIET_USERS == 0:
            sys.stdout.flush()
            _libc_flush()
            saved, devnull = os.dup(1), os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            redirect = contextlib.redirect_stdout(io.StringIO())  # CasADi may print via Python
            redirect.__enter__()
            _QUIET_SAVED = (saved, devnull, redirect)
        _QUIET_USERS += 1
    try:
        yield
    finally:
        with _QUIET_LOCK:
            _QUIET_USERS -= 1
            if _QUIET_USERS == 0:
                saved, devnull, redirect = _QUIET_SAVED
                _QUIET_SAVED = None
                _libc_flush()  # C/C++ buffers must empty into /dev/null, not after the restore
                redirect.__exit__(None, None, None)
                os.dup2(saved, 1)
                os.close(saved)
                os.close(devnull)


#: Appended to a plugin's name: the solver with its own defaults (HiGHS: feasibility
#: tolerances 1e-7 instead of polyplan's 1e-10, and small_matrix_value 1e-9 instead of
#: 1e-12), the second try for an LP that must be feasible but that the strict one fails on:
#: one it calls infeasible although its relaxation needs no excess (:func:`solve_cell`), a
#: radius LP (``margins.Radii``; HiGHS returned "Unknown" on a 4,500-unit triangle).
LOOSE = "/loose"


def _options(plugin: str) -> dict:
    # a failed solve raises: success is then known without the call's stats (a dict of
    # some 30 entries built for every call, 60 us: a fifth of a small LP's solve)
    opts = {"error_on_fail": True}
    loose = plugin.endswith(LOOSE)
    plugin = plugin.removesuffix(LOOSE)
    if plugin == "highs":
        # presolve costs more than it saves on these small LPs; HiGHS's QP solver can cycle
        # on a near-degenerate tie-break QP (a cell with an almost straight corner ran for
        # ever): its iterations are capped, and a capped tie-break falls back to the LP's
        # gains (solve_cell). HiGHS drops matrix entries below small_matrix_value (1e-9 by
        # default): in these cell-local, unit-scaled LPs such entries are real (a vertex
        # 1e-9 from another), and dropping them made HiGHS call a feasible LP infeasible
        # or fail ("Not Set"); 1e-12 is the smallest value it accepts
        opts["highs"] = {"output_flag": False, "presolve": "off",
                         "primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10,
                         "qp_iteration_limit": QP_ITERATION_LIMIT, "small_matrix_value": 1e-12}
        if loose:
            for key in ("primal_feasibility_tolerance", "dual_feasibility_tolerance",
                        "small_matrix_value"):
                del opts["highs"][key]
    elif plugin == "qrqp":
        opts["print_iter"] = False
        opts["print_header"] = False
        opts["print_info"] = False
    elif plugin == "osqp":
        opts["osqp"] = {"verbose": False}
    elif plugin == "qpoases":
        opts["printLevel"] = "none"
    return opts


@dataclass
class SolveOutcome:
    x: np.ndarray
    ok: bool
    status: str
    cost: float
    solver_time: float  # seconds inside the solver call (CasADi's call included)


class ConicCache:
    """CasADi conic solvers keyed by (plugin, sparsity pattern), built once and reused."""

    def __init__(self):
        self._solvers: dict[tuple, tuple] = {}
        self.builds = 0
        self.calls = 0
        self.seconds = 0.0  # total time inside the solver calls (CasADi's included)
        self._cold: set[tuple] = set()
        self.silenced = False  # inside quiet(): file descriptor 1 is redirected already
        self._retired = 0.0  # in-solver seconds of the solver objects replaced by cold starts

    def cold_start(self) -> None:
        """The next call of every hot-starting solver starts cold, as a new cache would."""
        self._cold = {k for k in self._solvers if k[0].removesuffix(LOOSE) in _HOTSTARTING}

    def inside_seconds(self) -> float:
        """The time inside the solvers themselves, as they measure it (CasADi's
        ``t_wall_solver``, which a solver object adds up over its calls; read once here,
        not per call: see ``_options``)."""
        return self._retired + sum(e.inside() for e in self._solvers.values())

    def solve(self, plugin: str, lp: LinearProgram, hess_diag: np.ndarray | None = None,
              extra_row: tuple[np.ndarray, float] | None = None) -> SolveOutcome:
        A, lba, uba = lp.A, lp.lba, lp.uba
        P = A != 0 if lp.pattern is None else lp.pattern | (A != 0)
        if extra_row is not None:
            A = np.vstack([A, extra_row[0]])
            P = np.vstack([P, extra_row[0] != 0])
            lba = np.append(lba, -np.inf)
            uba = np.append(uba, extra_row[1])
        nr, nc = A.shape
        hess = None if hess_diag is None else hess_diag != 0
        # the pattern's bytes are the key (hashing them costs less than listing them)
        key = (plugin, nr, nc, P.tobytes(), None if hess is None else hess.tobytes())
        entry = self._solvers.get(key)
        if entry is None:
            cols, rows = np.nonzero(P.T)  # column-major order = CasADi's storage order
            h_idx = np.array([], dtype=int) if hess is None else np.flatnonzero(hess)
            sp_a = ca.Sparsity.triplet(nr, nc, rows.tolist(), cols.tolist())
            sp_h = ca.Sparsity.triplet(nc, nc, h_idx.tolist(), h_idx.tolist())
            entry = _Entry(plugin, _build(plugin, sp_a, sp_h), sp_a, sp_h, rows, cols, h_idx)
            self._solvers[key] = entry
            self.builds += 1
        elif key in self._cold:  # forget the hot-start state: a fresh solver object
            self._retired += entry.inside()
            entry = entry.fresh(_build(plugin, entry.sp_a, entry.sp_h), plugin)
            self._solvers[key] = entry
            self._cold.discard(key)
        # The solver's buffer takes the numpy arrays as they are (no casadi.DM per input
        # and per call): the nonzeros of A in CasADi's (column-major) order, the vectors.
        args = {"a": A.ravel().take(entry.flat), "g": lp.cost, "lba": lba, "uba": uba,
                "lbx": lp.lbx, "ubx": lp.ubx}
        if hess_diag is not None:
            args["h"] = hess_diag[entry.h_idx]
        x, cost = np.empty(nc), np.empty(1)
        last = entry.last
        for k, (n, i) in enumerate(zip(entry.names, entry.slots, strict=True)):
            arr = np.ascontiguousarray(args[n], dtype=float)
            if arr is not last[k]:  # the same array as last call's: its memory is set already
                entry.buffer.set_arg(i, memoryview(arr))
                last[k] = arr  # kept alive while the buffer points at it
        entry.buffer.set_res(0, memoryview(x))
        entry.buffer.set_res(1, memoryview(cost))
        self.calls += 1
        entry.called = True
        ok, status = True, "SUCCESS"
        chatty = plugin.removesuffix(LOOSE) in _CHATTY_CALLS and not self.silenced
        with _quiet(True) if chatty else contextlib.nullcontext():
            t0 = time.perf_counter()
            try:
                entry.trigger()
            except RuntimeError as err:
                ok, status = False, str(err).splitlines()[0]
            seconds = time.perf_counter() - t0
        self.seconds += seconds
        if not ok:
            if plugin.removesuffix(LOOSE) in _HOTSTARTING:
                # qpOASES hot-starts from the failed call's state and fails again ("Unable
                # to perform homotopy as previous QP is not solved"): its next call starts
                # cold (decided by this call alone: the same in a serial and a parallel run)
                self._cold.add(key)
            if "process failed" not in status:  # not the solver's verdict: an error
                return SolveOutcome(np.full(nc, np.nan), False, status, np.nan, seconds)
            status = str(entry.buffer.stats().get("return_status"))
        return SolveOutcome(x, ok, status, float(cost[0]), seconds)

    @contextlib.contextmanager
    def quiet(self):
        """Silence the chatty solvers once for a whole loop of calls (their output is
        redirected per call otherwise, about 40 us each)."""
        if self.silenced:
            yield
            return
        with _quiet(True):
            self.silenced = True
            try:
                yield
            finally:
                self.silenced = False


class _Entry:
    """A cached solver with its sparsity patterns and its call buffer (``Function.buffer``:
    inputs and outputs are numpy memory, set for every call; the inputs not set, the initial
    guesses, are zero as in a call without them)."""

    INPUTS = ("h", "g", "a", "lba", "uba", "lbx", "ubx")

    def __init__(self, plugin: str, solver, sp_a, sp_h, rows: np.ndarray, cols: np.ndarray,
                 h_idx: np.ndarray):
        self.solver, self.sp_a, self.sp_h = solver, sp_a, sp_h
        self.rows, self.cols, self.h_idx = rows, cols, h_idx  # the patterns' nonzeros
        # ... as indices into A.ravel() (a 1-D take is 4x faster than A[rows, cols])
        self.flat = rows * sp_a.size2() + cols
        with _quiet(plugin.removesuffix(LOOSE) in _CHATTY_BUILD):  # the buffer: a new instance
            self.buffer, self.trigger = solver.buffer()
        names = solver.name_in()
        self.called = False
        # "h" is set only for a QP: an LP's Hessian has no nonzeros
        self.names = [n for n in self.INPUTS if n != "h" or sp_h.nnz() > 0]
        self.slots = [names.index(n) for n in self.names]
        self.last: list = [None] * len(self.names)  # the arrays the buffer points at

    def fresh(self, solver, plugin: str) -> _Entry:
        """The same patterns with a new solver object (a cold start)."""
        return _Entry(plugin, solver, self.sp_a, self.sp_h, self.rows, self.cols, self.h_idx)

    def inside(self) -> float:
        """Seconds inside the solver over all calls of this object."""
        if not self.called:
            return 0.0
        return float(self.buffer.stats().get("t_wall_solver", 0.0))


def _build(plugin: str, sp_a, sp_h):
    try:
        with _quiet(plugin.removesuffix(LOOSE) in _CHATTY_BUILD):
            return ca.conic("cell", plugin.removesuffix(LOOSE), {"a": sp_a, "h": sp_h},
                            _options(plugin))
    except RuntimeError as err:
        first = str(err).strip().splitlines()[-1][:200]
        raise ConfigError(f"CasADi cannot create a '{plugin}' solver for this problem "
                          f"({first})", where="synthesis.solver") from None


@dataclass
class Violation:
    """A constraint that the (elastic) solution cannot meet."""

    family: str
    index: int | None  # face (barrier), row (input/velocity), None (clf/progress)
    amount: float  # how much it is violated (its tight slack)
    vertex: list[float]  # where, in map coordinates (second order: x then v)
    hint: str

    def line(self, cell: int) -> str:
        what = {"barrier": f"barrier of face {self.index}", "input": f"input limit row {self.index}",
                "velocity": f"velocity barrier row {self.index}", "clf": "CLF decrease",
                "progress": "progress towards the exit",
                "handoff": f"speed limit of carried wall {self.index}"}[self.family]
        at = fmt_point(self.vertex[:2])
        if len(self.vertex) == 4:
            at += f" with velocity {fmt_point(self.vertex[2:])}"
        return f"cell {cell}: {what} fails by {self.amount:.3g} at {at}: {self.hint}"


@dataclass
class CellResult:
    problem: CellProblem
    status: str  # "optimal" | "infeasible"
    theta: np.ndarray  # gains with tight slacks
    lp_objective: float
    objective: float  # cost . theta with tight slacks
    solve_time: float  # wall time for this cell
    solver_time: float  # time inside the LP solver (both phases if infeasible)
    tiebreak_time: float  # time inside the tie-break QP solver
    violations: list[Violation] = field(default_factory=list)

    def block(self, name: str) -> np.ndarray:
        return self.theta[self.problem.layout.blocks[name]]


def _tight(prob: CellProblem, theta: np.ndarray):
    """Replace the slack variables by the worst value of their constraint at ``theta`` (each
    slack is its own row's: it enters that row alone, as ``- S``)."""
    t = theta.copy()
    slack_idx, own = prob.slack_rows()
    t[slack_idx] = 0.0
    worst = worst_values(prob.sets, t)
    for (has, col), (vals, _) in zip(own, worst, strict=True):
        t[col] = vals[has]
    return t, worst


def _hint(prob: CellProblem, family: str, index, x_local: np.ndarray) -> str:
    """What to change, for a constraint that fails at the point ``x_local`` (in the cell's
    frame; the speeds it names are in map units)."""
    cell = prob.cell
    if family == "clf":
        if prob.model.input_is_velocity:  # the input bound caps the speed
            (c_V,) = prob.gains["K_V"]
            cap = _speed_cap(prob, cell.n)
            if cap is not None:
                cap = prob.frame.size_to_map(cap, 1)
                need = prob.frame.size_to_map(c_V * float(cell.n @ x_local + cell.v0), 1)
                if need > cap:
                    target = "exit" if cell.mode == EXIT else "goal"
                    return (f"the CLF needs speed {need:.3g} towards the {target} there but the "
                            f"input bound allows {cap:.3g}: lower K_V or split the cell")
            return "the decrease rate K_V conflicts with the barriers: lower K_V or raise K_h"
        return "lower K_V (c0, c1) or raise K_vel; large cells need slower convergence rates"
    if family == "progress":
        return ("no landmark controller moves towards the exit face everywhere in the cell: "
                "raise K_h or split the cell")
    if family == "barrier":
        return f"face {index} cannot be kept safe together with the CLF: raise K_h or lower K_V"
    if family == "velocity":
        return "the velocity limit cannot be kept: raise K_vel or lower K_V"
    if family == "handoff":
        return (f"the speed limit near a corner of the exit face (carried wall {index}) cannot "
                "be kept together with the CLF: lower K_V or dynamics.velocity_bound, or split "
                "the cell")
    return "the input limit is too tight for this cell: raise the input bound or split the cell"


def _speed_cap(prob: CellProblem, w: np.ndarray) -> float | None:
    """Largest w . u over the input set (box), or None without input limits."""
    for s in prob.sets:
        for fam, idx, d0 in zip(s.family, s.index, s.d0, strict=True):
            if fam == "input" and idx == 0:
                bound = -d0
                return float(bound * np.abs(w).sum())
    return None


def _elastic(lp: LinearProgram, prob: CellProblem) -> LinearProgram:
    """Phase one: the slacks may exceed zero, and the total excess ``sum_j e_j`` (with
    ``e_j >= 0``, ``S_j <= e_j``) is minimized. Bounded, unlike dropping the slack
    bounds: that would let one slack run to minus infinity while another pays."""
    J = np.flatnonzero(np.isfinite(lp.ubx[:lp.n_theta]) & (lp.ubx[:lp.n_theta] == 0.0))
    nx, ne = lp.A.shape[1], len(J)
    rows = np.zeros((ne, nx + ne))
    rows[np.arange(ne), J] = 1.0
    rows[np.arange(ne), nx + np.arange(ne)] = -1.0
    A = np.vstack([np.hstack([lp.A, np.zeros((lp.A.shape[0], ne))]), rows])
    ubx = lp.ubx.copy()
    ubx[J] = np.inf
    P = None
    if lp.pattern is not None:
        P = np.vstack([np.hstack([lp.pattern, np.zeros((lp.A.shape[0], ne), dtype=bool)]),
                       rows != 0])
    return LinearProgram(A, np.concatenate([lp.lba, np.full(ne, -np.inf)]),
                         np.concatenate([lp.uba, np.zeros(ne)]),
                         np.concatenate([lp.lbx, np.zeros(ne)]), np.concatenate([ubx, np.full(ne, np.inf)]),
                         np.concatenate([np.zeros(nx), np.ones(ne)]), lp.n_theta, P)


def solve_cell(prob: CellProblem, cache: ConicCache, solver: str = "highs",
               tiebreak_solver: str = "qpoases", formulation: str = "dual",
               tiebreak: bool = True) -> CellResult:
    """Solve the cell's LP, break ties, and report tight slacks (FORMULATION 4, 4c).
    ``tiebreak=False``: the LP's own solution (for an LP whose optimum alone is wanted, not
    its gains: the handoff design's best ECLF slack)."""
    t0 = time.perf_counter()
    built: dict[str, LinearProgram] = {}

    def vertex_form() -> LinearProgram:  # built once, and only when needed
        if "vertex" not in built:
            built["vertex"] = vertex_program(prob.sets, prob.lb, prob.ub, prob.cost)
        return built["vertex"]

    lp = vertex_form() if formulation == "vertex" else dual_program(prob.sets, prob.lb, prob.ub,
                                                                    prob.cost)
    out = cache.solve(solver, lp)
    solver_time = out.solver_time
    status = "optimal"
    if not out.ok:
        status = "infeasible"
        base, lp = lp, _elastic(lp, prob)
        out = cache.solve(solver, lp)
        solver_time += out.solver_time
        if not out.ok and formulation != "vertex":
            # the dual relaxation can defeat a solver (CasADi's HiGHS has called one
            # "unbounded", which a sum of non-negative excesses cannot be): the vertex form
            # of the same relaxation has the same theta and optimum
            lp = _elastic(vertex_form(), prob)
            out = cache.solve(solver, lp)
            solver_time += out.solver_time
        if not out.ok:
            raise DesignError(f"cell {prob.cell.id}: the solver '{solver}' failed on the LP and on "
                              f"its relaxation ({out.status}); the problem is too badly scaled "
                              "for it: bring the gains, the input bound and the map size "
                              "closer to 1", where="synthesis")
        if not _violations(prob, _tight(prob, out.x[:prob.layout.size])[1]):
            # the relaxation needs no excess: the LP is feasible, and the verdict came from
            # the solver's tight feasibility tolerance (HiGHS at 1e-10 on a cell with a vertex
            # 1e-10 from another). Solved again with the solver's own tolerances; its gains
            # count only if their tight slacks hold (the tie-break then makes them exact)
            again = cache.solve(solver + LOOSE, base)
            solver_time += again.solver_time
            if again.ok and not _violations(prob, _tight(prob, again.x[:prob.layout.size])[1]):
                lp, out, status = base, again, OPTIMAL
    j_star = float(lp.cost @ out.x)
    if not tiebreak:
        theta, worst = _tight(prob, out.x[:prob.layout.size])
        return CellResult(prob, status, theta, j_star, float(prob.cost @ theta),
                          time.perf_counter() - t0, solver_time, 0.0,
                          _violations(prob, worst) if status == INFEASIBLE else [])
    tlp = vertex_form() if status == OPTIMAL else _elastic(vertex_form(), prob)
    return tiebroken(prob, cache, tiebreak_solver, status, out, j_star, tlp, t0, solver_time)


def tiebroken(prob: CellProblem, cache: ConicCache, tiebreak_solver: str, status: str,
              out: SolveOutcome, j_star: float, tlp: LinearProgram, t0: float,
              solver_time: float) -> CellResult:
    """The cell's result after the tie-break (FORMULATION 4c) of the LP's solution ``out``
    (optimum ``j_star``; ``tlp``: the vertex form of the LP, or of its relaxation for an
    infeasible cell), with its tight slacks; ``t0``: when the cell's solve started,
    ``solver_time``: its LP solver time so far."""
    # Tie-break: min |gains|^2  s.t.  the same constraints, cost . x <= J* + tol. The
    # constraints on theta are the same in both formulations; the vertex form has no
    # lambdas, so its QP is several times smaller and faster (an infeasible cell's: of the
    # relaxation). The level is one that the LP's gains reach with their tight slacks: a
    # solver whose J* sits a little below the exact optimum (within its feasibility
    # tolerance) must not make the QP infeasible, or the gains would depend on the solver.
    level = j_star
    if status == OPTIMAL:
        level = max(j_star, float(prob.cost @ _tight(prob, out.x[:prob.layout.size])[0]))
    hess = np.zeros(len(tlp.cost))
    hess[:tlp.n_theta] = prob.tiebreak_hessian
    tol = TIEBREAK_TOL * max(1.0, abs(j_star))
    qp = LinearProgram(tlp.A, tlp.lba, tlp.uba, tlp.lbx, tlp.ubx, np.zeros(len(tlp.cost)),
                       tlp.n_theta, tlp.pattern)
    start = out.x[:prob.layout.size]
    retry = level + TIEBREAK_RETRY_TOL * max(1.0, abs(j_star))
    spent = 0.0

    def attempt(plugin: str, q: LinearProgram, lvl: float, check: bool) -> SolveOutcome:
        nonlocal spent
        res = _tiebreak_qp(cache, plugin, q, hess, (tlp.cost, lvl), start)
        spent += res.solver_time
        if res.ok and check and not _satisfies(qp, (tlp.cost, lvl), res.x, SLACK_TOL):
            res.ok = False  # a fallback's answer counts only if it keeps every row
        return res

    # The attempts; the first that succeeds is kept. Each is decided by the cell's own
    # numbers, so the gains do not depend on the other cells.
    # 1. the QP itself, at the LP's level; then at a looser level (the LP solver's J* is
    #    below the exact optimum by more than its tolerance).
    tb = attempt(tiebreak_solver, qp, level + tol, False)
    if not tb.ok:
        tb = attempt(tiebreak_solver, qp, retry, False)
    # 2. the QP without its round-off entries (qpOASES's initialisation fails on some, 1e-17
    #    to 1e-11 of their row: a landmark minus the certified set's vertex at that landmark,
    #    where HiGHS drops them), at ever larger cut-offs: ROUNDOFF_TOL, a hundred times more,
    #    and so on up to the round-off the map's own coordinates carry in the cell's frame (a
    #    map far from the origin). A cleaned QP's answer counts only if it keeps every row of
    #    the QP itself.
    fr = prob.frame
    noise = INPUT_ROUNDOFF * float(np.abs(fr.origin).max(initial=0.0)) / fr.unit
    for clean in () if tb.ok else _without_roundoff(qp, max(ROUNDOFF_TOL, 100.0 * noise)):
        tb = attempt(tiebreak_solver, clean, level + tol, True)
        if tb.ok:
            break
    # 3. qpOASES fails now and then on second order's semidefinite QPs (its initialisation,
    #    its Cholesky or TQ factorisation): HiGHS's QP solver is the second opinion.
    if not tb.ok and tiebreak_solver != "highs":
        tb = attempt("highs", qp, level + tol, True)
        if not tb.ok:
            tb = attempt("highs", qp, retry, True)
    # 4. rows that no gains keep exactly: the cell's data make an equality that its
    #    structure demands (a goal cell's certified set through the goal at rest) miss by
    #    round-off (some 1e-10 of a row, on a map far from the origin), and every QP solver
    #    calls the QP infeasible. The QP on rows relaxed by the LP answer's own violation,
    #    when that is round-off (so its answer misses no row by more than the LP's does);
    #    the certificate judges the gains, as always. Else the gains fall back to the LP's
    #    own (not tie-broken).
    if not tb.ok and not np.isfinite(tlp.lba).any():
        relaxed = _relaxed(qp, (tlp.cost, level + tol), start)
        if relaxed is not None:
            tb = attempt(tiebreak_solver, *relaxed, False)
    tb.solver_time = spent
    x = tb.x if tb.ok else out.x
    theta, worst = _tight(prob, x[:prob.layout.size])
    objective = float(prob.cost @ theta)
    violations = []
    if status == INFEASIBLE:
        violations = _violations(prob, worst)
    return CellResult(prob, status, theta, j_star, objective, time.perf_counter() - t0,
                      solver_time, tb.solver_time, violations)


def _without_roundoff(qp: LinearProgram, cap: float = ROUNDOFF_TOL) -> list[LinearProgram]:
    """``qp`` with the entries of ``A`` below a cut-off of their row's largest set to zero
    (the pattern kept), one QP per cut-off ``ROUNDOFF_TOL * 100**k`` below ``cap``, then
    ``cap``, each that zeroes more entries than the one before (none if no entry is that
    small)."""
    A = qp.A
    rel = np.abs(A) / np.maximum(np.abs(A).max(axis=1, keepdims=True), 1e-300)
    cuts = [ROUNDOFF_TOL]
    while cuts[-1] * 100.0 < cap:
        cuts.append(cuts[-1] * 100.0)
    if cap > cuts[-1]:
        cuts.append(cap)
    out, zeroed = [], 0
    for cut in cuts:
        tiny = (rel <= cut) & (A != 0)
        if tiny.sum() > zeroed:
            zeroed = int(tiny.sum())
            out.append(LinearProgram(np.where(tiny, 0.0, A), qp.lba, qp.uba, qp.lbx, qp.ubx,
                                     qp.cost, qp.n_theta,
                                     A != 0 if qp.pattern is None else qp.pattern | (A != 0)))
    return out


def _relaxed(qp: LinearProgram, extra_row: tuple[np.ndarray, float],
             x0: np.ndarray) -> tuple[LinearProgram, float] | None:
    """``qp`` with every row ``a x <= b`` relaxed to ``a x <= b + v (1 + |b|)``, and the
    objective's level ``extra_row`` alike, where ``v`` is the largest relative violation of
    the LP's answer ``x0`` (kept within the bounds); None when ``v`` is zero or more than
    :data:`RELAX_TOL` (not round-off: it would not explain the QP's failure). ``x0`` keeps
    the relaxed QP, so it is feasible."""
    A, uba = qp.A, qp.uba
    if A.shape[1] != len(x0):
        return None
    x0 = np.clip(x0, qp.lbx, qp.ubx)
    cost, lvl = extra_row
    scale = 1.0 + np.abs(uba)
    v = max(float(np.max((A @ x0 - uba) / scale, initial=0.0)),
            (float(cost @ x0) - lvl) / (1.0 + abs(lvl)))
    if not 0.0 < v <= RELAX_TOL:
        return None
    return (LinearProgram(A, qp.lba, uba + v * scale, qp.lbx, qp.ubx, qp.cost,
                          qp.n_theta, qp.pattern), lvl + v * (1.0 + abs(lvl)))


def _tiebreak_qp(cache: ConicCache, plugin: str, qp: LinearProgram, hess: np.ndarray,
                 extra_row: tuple[np.ndarray, float], start: np.ndarray) -> SolveOutcome:
    """The tie-break QP ``qp`` (with ``extra_row``, the objective's level). One of more than
    :data:`WORKING_SET_ROWS` rows, whose variables are theta alone, is solved on a working
    set of its rows: first the ``2 n`` rows tightest at the LP's solution ``start`` and,
    for every slack, its tightest row (so that no slack is free to run off); then every row
    that the answer violates joins, until it violates none. A relaxation's optimum that
    satisfies every row is the optimum of the whole QP (convex; unique in the gains,
    strictly convex there), so the gains are the same to the solver's accuracy at a
    fraction of the cost (second order: some 500 rows, 8 ms in qpOASES; a working set of
    some 60, about 1 ms). An answer that misses a row of its own working set (the solver's
    fault) falls back to the whole QP. The working sets are chosen from the cell's own
    numbers, so the gains do not depend on the other cells or on how a parallel run splits
    them."""
    A, uba = qp.A, qp.uba
    rows, nx = A.shape
    if rows <= WORKING_SET_ROWS or nx != len(start) or np.isfinite(qp.lba).any():
        return cache.solve(plugin, qp, hess_diag=hess, extra_row=extra_row)
    scale = 1.0 + np.abs(uba)
    tight = (uba - A @ start) / scale
    keep = np.zeros(rows, dtype=bool)
    keep[np.argsort(tight, kind="stable")[:2 * nx]] = True
    for j in np.flatnonzero(np.isfinite(qp.ubx) & ~np.isfinite(qp.lbx)):  # the slacks
        mine = np.flatnonzero(A[:, j] != 0)
        if len(mine):
            keep[mine[np.argmin(tight[mine])]] = True
    seconds = 0.0
    while True:
        k = int(keep.sum())
        # dense: a working set of k rows shares one solver with every other of k rows
        sub = LinearProgram(A[keep], qp.lba[keep], uba[keep], qp.lbx, qp.ubx, qp.cost,
                            qp.n_theta, np.ones((k, nx), dtype=bool))
        res = cache.solve(plugin, sub, hess_diag=hess, extra_row=extra_row)
        seconds += res.solver_time
        if not res.ok:
            break
        bad = ~((A @ res.x - uba) / scale <= WORKING_SET_TOL)  # NaN counts as violated
        own = float(extra_row[0] @ res.x) - extra_row[1]
        if (bad & keep).any() or not own <= WORKING_SET_TOL * (1.0 + abs(extra_row[1])):
            break  # the solver missed a row it was given
        if not bad.any():
            res.solver_time = seconds
            return res
        keep |= bad
    full = cache.solve(plugin, qp, hess_diag=hess, extra_row=extra_row)
    full.solver_time += seconds
    return full


def _satisfies(qp: LinearProgram, extra_row: tuple[np.ndarray, float], x: np.ndarray,
               tol: float) -> bool:
    """Whether ``x`` keeps every row and bound of ``qp`` and ``extra_row`` within ``tol``
    (relative to ``1 +`` the bound's size; NaN keeps nothing)."""
    rows = np.vstack([qp.A, extra_row[0]]) @ x
    hi, lo = np.append(qp.uba, extra_row[1]), np.append(qp.lba, -np.inf)
    return bool(np.all(rows - hi <= tol * (1.0 + np.abs(hi)))
                and np.all(lo - rows <= tol * (1.0 + np.abs(lo)))
                and np.all(x - qp.ubx <= tol * (1.0 + np.abs(qp.ubx)))
                and np.all(qp.lbx - x <= tol * (1.0 + np.abs(qp.lbx))))


def _violations(prob: CellProblem, worst) -> list[Violation]:
    out = []
    for s, (vals, arg) in zip(prob.sets, worst, strict=True):
        scale = 1.0 + np.abs(s.d0).max()
        for k in range(s.K):
            if vals[k] > SLACK_TOL * scale:
                local = s.Q.vertices[arg[k]]
                where = prob.frame.point_to_map(local)
                out.append(Violation(s.family[k], s.index[k],  # a row: length / time^order
                                     float(prob.frame.size_to_map(vals[k], prob.order)),
                                     where.tolist(),
                                     _hint(prob, s.family[k], s.index[k], local[:2])))
    out.sort(key=lambda v: -v.amount)
    return out
