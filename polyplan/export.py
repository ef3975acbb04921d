"""The switched feedback law of a design, in numpy and as a CasADi Function, and its export.

The law is a function of the state only (no memory): locate the cell, apply its gains.
Cell ``i`` holds its H-representation ``A_i x <= b_i`` (outward unit normals), its
landmarks ``l_ij`` and its gains; with ``r_f(x) = a_f . x - b_f``:

* ``x`` is a **member** of cell ``i`` when ``r_f(x) <= tol`` for every barrier face ``f``
  and, for an exit cell, ``r_e(x) < 0`` on its exit face ``e``. The exit face is *open*:
  a point on it belongs to the next cell. This is the simulator's switching rule
  (:func:`polyplan.simulate.simulate` leaves a cell when ``h_e = b_e - a_e . x`` reaches
  0 and continues in ``next_cell``; barrier faces may be grazed within ``tol``).
* **Tie rule**: the lowest-id member wins (a point on a barrier face shared by two cells,
  or on a vertex). If no cell is a member (a point on an exit face that the next cell
  only touches at a sharp corner), the lowest-id cell whose *closed* tolerance box
  ``A_i x <= b_i + tol`` holds it wins.
* **Outside every cell**: cell ``-1`` and ``u = 0``.

``tol`` is ``GEOM_TOL * scale`` (:mod:`polyplan.tolerances`; the map's ``env.tol``), the
tolerance the simulator uses for barrier faces. The input, with the differences to the
landmarks written out in the same order in numpy and in the CasADi expression (so that
generated C code reproduces it bit for bit when compiled without ``-ffast-math``):

* order 1: ``u = sum_j k_j (l_j - x)``;
* order 2: ``u = sum_j K1_j (l_j - x) + K2 v`` (``K1_j``: columns ``2j, 2j+1`` of ``K1``).
* the unicycle (FORMULATION 10): the function takes the pose ``(x, y, th)`` (axle and
  heading), evaluates the first-order law at the look-ahead point ``p = (x + l cos th, y + l
  sin th)`` (cell rule and tie rule at ``p``) and returns ``(v, omega) = (cos th u1 + sin th
  u2, (cos th u2 - sin th u1) / l)``: ``(pose) -> (vw, cell)``.

Both are the robot model's ``law_input`` (:mod:`polyplan.models`), written once, component
by component, and evaluated on numpy columns here and on CasADi symbols below; the
function's arguments are the model's ``parts`` (``x``, or ``x, v``).

:class:`SwitchedLaw` evaluates it in numpy (vectorized over points); :func:`casadi_function`
builds the same expression as a ``casadi.Function`` ``(x[, v]) -> (u, cell)``;
:func:`export` writes it as ``.casadi`` (serialized Function), C (CasADi code generation:
``.c``, ``.h`` and an example ``main``) or JSON (``controllers.json`` and its schema).
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .models import Model, model_for
from .vocab import EXIT

#: Output ``cell`` for a point outside every cell (the input is then 0).
OUTSIDE = -1
FORMATS = ("casadi", "c", "json")
SCHEMA_PATH = Path(__file__).resolve().parent.parent / "schema" / "controllers.schema.json"
_C_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class LawCell:
    """One cell of the law: faces, exit, landmarks and gains (map coordinates)."""

    A: np.ndarray  # (d, 2)
    b: np.ndarray  # (d,)
    exit_face: int | None
    landmarks: np.ndarray  # (m, 2)
    gains: dict[str, np.ndarray]  # the model's gain_keys: k (m,), or K1 (2, 2m) and K2 (2, 2)

    @property
    def barrier(self) -> list[int]:
        return [f for f in range(len(self.b)) if f != self.exit_face]


@dataclass(frozen=True, repr=False)
class SwitchedLaw:
    """The state-feedback law of a whole design (see the module docstring for the rule)."""

    order: int
    cells: tuple[LawCell, ...]
    tol: float
    #: a model that is not an integrator chain (``Controllers.dynamics``: the unicycle)
    dynamics: dict | None = None

    def __repr__(self) -> str:  # one line: the cells' arrays are in .cells
        model = self.dynamics["model"] if self.dynamics else f"order {self.order}"
        return f"SwitchedLaw({model}, {len(self.cells)} cells, tol {self.tol:.3g})"

    @property
    def model(self) -> Model:
        return model_for(self.dynamics["model"] if self.dynamics else self.order)

    @staticmethod
    def of(ctrl, tol: float) -> SwitchedLaw:
        """The law of a :class:`~polyplan.synthesis.design.Controllers` value."""
        cells = []
        for c in ctrl.cells:
            s = c.spec
            gains = {k: np.asarray(v, dtype=float) for k, v in c.gains.items()}
            cells.append(LawCell(np.asarray(s.A, dtype=float), np.asarray(s.b, dtype=float),
                                 s.exit_face if s.mode == EXIT else None,
                                 np.asarray(s.landmarks, dtype=float), gains))
        return SwitchedLaw(ctrl.order, tuple(cells), float(tol), ctrl.dynamics)

    # -------------------------------------------------------------------- numpy

    @staticmethod
    def _residuals(cell: LawCell, X: np.ndarray) -> np.ndarray:
        """``r_f = a_f . x - b_f`` for every face, (N, d), summed in the C order."""
        A, b = cell.A, cell.b
        return X[:, 0:1] * A[:, 0] + X[:, 1:2] * A[:, 1] - b

    def locate(self, X) -> np.ndarray:
        """Cell id of every row of ``X`` (N, 2); ``-1`` outside every cell."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        out = np.full(len(X), OUTSIDE, dtype=int)
        closed = np.full(len(X), OUTSIDE, dtype=int)
        for i in reversed(range(len(self.cells))):
            cell = self.cells[i]
            r = self._residuals(cell, X)
            in_closed = np.all(r <= self.tol, axis=1)
            member = np.all(r[:, cell.barrier] <= self.tol, axis=1)
            if cell.exit_face is not None:
                member &= r[:, cell.exit_face] < 0
            closed[in_closed] = i
            out[member] = i
        return np.where(out == OUTSIDE, closed, out)

    def input(self, X, V=None, cells=None) -> np.ndarray:
        """The input ``u`` (N, 2) at the rows of ``X`` (order 2: with velocities ``V``)."""
        model = self.model
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if model.velocity is not None:
            if V is None:
                raise ValueError("a second-order law needs the velocity v as well as x")
            V = np.atleast_2d(np.asarray(V, dtype=float))
            if V.shape != X.shape:
                raise ValueError(f"x and v must have the same shape, got {X.shape} and {V.shape}")
        cells = self.locate(X) if cells is None else np.asarray(cells)
        U = np.zeros((len(X), 2))
        for i, cell in enumerate(self.cells):
            sel = cells == i
            if not sel.any():
                continue
            v = None if V is None or model.velocity is None else V[sel].T
            u0, u1 = model.law_input(model.gains(cell.gains), cell.landmarks, X[sel].T, v)
            U[sel] = np.stack([u0, u1], axis=1)
        return U


    def wheels(self, P) -> tuple[np.ndarray, np.ndarray]:
        """The unicycle: ``(v, omega)`` (N, 2) and the cell of ``p`` at the poses ``P`` (N,
        3): the law at the look-ahead points, turned into wheel inputs."""
        from .models.unicycle import lookahead_point, wheel_input

        P = np.atleast_2d(np.asarray(P, dtype=float))
        lookahead = float(self.dynamics["lookahead"])
        p0, p1 = lookahead_point(P[:, 0], P[:, 1], P[:, 2], lookahead)
        X = np.stack([p0, p1], axis=1)
        cells = self.locate(X)
        U = self.input(X, cells=cells)
        v, w = wheel_input(U[:, 0], U[:, 1], P[:, 2], lookahead)
        out = np.stack([v, w], axis=1)
        out[cells == OUTSIDE] = 0.0
        return out, cells


# -------------------------------------------------------------------------- CasADi


def casadi_function(law: SwitchedLaw, name: str = "polyplan_controller"):
    """``casadi.Function`` ``name``: ``x`` (2) [, ``v`` (2)] -> ``u`` (2), ``cell`` (1).

    The same expression as :class:`SwitchedLaw` (member test, tie rule, ``-1`` and
    ``u = 0`` outside); ``cell`` is a double holding the integer cell id."""
    import casadi as ca

    if not _C_NAME.match(name):
        raise ConfigError(f"'{name}' is not a C identifier (letters, digits, '_')",
                          where="function name")
    model = law.model
    if model.has_body:  # the unicycle: the pose in, its law at the look-ahead point
        from .models.unicycle import lookahead_point

        pose = ca.SX.sym("pose", 3)
        args, v = [pose], None
        x = ca.vertcat(*lookahead_point(pose[0], pose[1], pose[2],
                                        float(law.dynamics["lookahead"]), ca.cos, ca.sin))
    else:
        args = [ca.SX.sym(name, 2) for name in model.parts]  # x (, v)
        x, v = args[0], (args[1] if len(args) > 1 else None)
    members, closeds, inputs = [], [], []
    for cell in law.cells:
        r = [cell.A[f, 0] * x[0] + cell.A[f, 1] * x[1] - cell.b[f] for f in range(len(cell.b))]
        closed = _all([rf <= law.tol for rf in r])
        member = _all([r[f] <= law.tol for f in cell.barrier])
        if cell.exit_face is not None:
            member = ca.logic_and(member, r[cell.exit_face] < 0)
        members.append(member)
        closeds.append(closed)
        inputs.append(ca.vertcat(*model.law_input(model.gains(cell.gains), cell.landmarks, x, v)))
    cell_id = ca.SX(float(OUTSIDE))
    for i in reversed(range(len(law.cells))):
        cell_id = ca.if_else(closeds[i], float(i), cell_id)
    for i in reversed(range(len(law.cells))):
        cell_id = ca.if_else(members[i], float(i), cell_id)
    if model.has_body:
        from .models.unicycle import wheel_input

        lookahead = float(law.dynamics["lookahead"])
        inputs = [ca.vertcat(*wheel_input(u[0], u[1], args[0][2], lookahead, ca.cos, ca.sin))
                  for u in inputs]
    u = ca.SX.zeros(2)
    for i in reversed(range(len(law.cells))):
        u = ca.if_else(cell_id == i, inputs[i], u)
    if model.has_body:
        return ca.Function(name, args, [u, cell_id], ["pose"], ["vw", "cell"])
    return ca.Function(name, args, [u, cell_id], list(model.parts), ["u", "cell"])


def _all(conds):
    import casadi as ca

    out = conds[0]
    for c in conds[1:]:
        out = ca.logic_and(out, c)
    return out


# -------------------------------------------------------------------------- files


_MAIN_C = """\
/* Example: evaluate the polyplan controller at one state.
 * Build:  cc -O2 -o {name}_main {name}_main.c {name}.c -lm
 * Run:    ./{name}_main X Y{vargs}
 * Prints the cell id (-1: outside every cell, then u = 0) and u.
 */
#include <stdio.h>
#include <stdlib.h>
#include "{name}.h"

int main(int argc, char** argv) {{
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  if (argc != {argc}) {{
    fprintf(stderr, "usage: %s X Y{vargs}\\n", argv[0]);
    return 2;
  }}
  casadi_real x[2], u[2], cell;
  x[0] = atof(argv[1]);
  x[1] = atof(argv[2]);
{vset}  {name}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const casadi_real* arg[{n_in}];
  casadi_real* res[2];
  casadi_int* iw = (casadi_int*)malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  casadi_real* w = (casadi_real*)malloc(sizeof(casadi_real) * (sz_w > 0 ? sz_w : 1));
  arg[0] = x;
{varg}  res[0] = u;
  res[1] = &cell;
  int mem = {name}_checkout();
  int flag = {name}(arg, res, iw, w, mem);
  {name}_release(mem);
  free(iw);
  free(w);
  if (flag) return 1;
  printf("cell %d u %.17g %.17g\\n", (int)cell, u[0], u[1]);
  return 0;
}}
"""


_MAIN_UNICYCLE_C = """\
/* Example: the polyplan unicycle controller at one pose, and a control loop.
 * Build:  cc -O2 -o {name}_main {name}_main.c {name}.c -lm
 * Run:    ./{name}_main X Y TH
 * Prints the cell id of the look-ahead point (-1: outside every cell, then v = omega = 0)
 * and the wheel inputs v (forward speed) and omega (turn rate).
 */
#include <stdio.h>
#include <stdlib.h>
#include "{name}.h"

/* (v, omega) at the pose (x, y, th): axle position and heading. Returns the cell id. */
static int controller(const casadi_real pose[3], casadi_real vw[2]) {{
  static casadi_int iw[{sz_iw}];
  static casadi_real w[{sz_w}];
  casadi_real cell;
  const casadi_real* arg[1] = {{pose}};
  casadi_real* res[2] = {{vw, &cell}};
  if ({name}(arg, res, iw, w, 0)) return -2;
  return (int)cell;
}}

int main(int argc, char** argv) {{
  if (argc != 4) {{
    fprintf(stderr, "usage: %s X Y TH\\n", argv[0]);
    return 2;
  }}
  casadi_real pose[3] = {{atof(argv[1]), atof(argv[2]), atof(argv[3])}}, vw[2];
  int cell = controller(pose, vw);
  if (cell < -1) return 1;
  printf("cell %d v %.17g omega %.17g\\n", cell, vw[0], vw[1]);
  return 0;
}}
"""


def main_c(name: str, order: int | str, work: tuple[int, int] = (1, 1)) -> str:
    """Source of the example program that calls the generated function: the model's
    ``parts`` (``x``, or ``x, v``), two numbers each, from the command line (the unicycle:
    the pose ``X Y TH``; ``work``: the function's integer and real work sizes)."""
    model = model_for(order)
    if model.has_body:
        return _MAIN_UNICYCLE_C.format(name=name, sz_iw=max(work[0], 1), sz_w=max(work[1], 1))
    rest = model.parts[1:]  # after x, which the template reads
    vargs = vset = varg = ""
    for i, part in enumerate(rest, start=1):
        P = part.upper()
        vargs += f" {P}X {P}Y"
        vset += (f"  casadi_real {part}[2];\n  {part}[0] = atof(argv[{2 * i + 1}]);\n"
                 f"  {part}[1] = atof(argv[{2 * i + 2}]);\n")
        varg += f"  arg[{i}] = {part};\n"
    return _MAIN_C.format(name=name, vargs=vargs, argc=3 + 2 * len(rest), vset=vset,
                          n_in=1 + len(rest), varg=varg)


def provenance_comment(name: str, lines: list[str]) -> str:
    """A C block comment, ``lines`` one per line, that cannot end early (no ``*/``) and
    holds printable ASCII only (a map file's path may hold anything)."""
    def clean(text: str) -> str:
        text = "".join(ch if " " <= ch <= "~" else "?" for ch in text)
        return text.replace("*/", "* /")

    body = "".join(f" * {clean(ln)}".rstrip() + "\n" for ln in lines)
    return (f"/* {clean(name)}: the switched feedback law of a polyplan design "
            f"(generated; do not edit).\n *\n{body} */\n")


def export_files(fn, law: SwitchedLaw, controllers_json: dict | None, out: Path,
                 fmt: str, provenance: list[str] | None = None) -> list[Path]:
    """Write the export of format ``fmt`` into ``out``; return the files written. The C
    files start with ``provenance`` as a comment (:func:`provenance_comment`)."""
    out = Path(out)
    if fmt not in FORMATS:
        raise ConfigError(f"unknown format '{fmt}' (known: {', '.join(FORMATS)})",
                          where="format")
    out.mkdir(parents=True, exist_ok=True)
    name = fn.name()
    if fmt == "casadi":
        path = out / f"{name}.casadi"
        fn.save(str(path))
        return [path]
    if fmt == "c":
        import casadi as ca

        gen = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_real": "double",
                                             "casadi_int": "long long int"})
        gen.add(fn)
        gen.generate(str(out) + "/")
        main = out / f"{name}_main.c"
        key = law.dynamics["model"] if law.dynamics else law.order
        main.write_text(main_c(name, key, (fn.sz_iw(), fn.sz_w())), encoding="utf-8")
        files = [out / f"{name}.c", out / f"{name}.h", main]
        if provenance:
            head = provenance_comment(name, provenance)
            for f in files:
                f.write_text(head + f.read_text(encoding="utf-8"), encoding="utf-8")
        return files
    if controllers_json is None:
        raise ConfigError("the json format needs the design's controllers", where="format")
    path = out / "controllers.json"
    from .artifacts import json_bytes

    path.write_bytes(json_bytes(controllers_json))
    schema = out / "controllers.schema.json"
    shutil.copyfile(SCHEMA_PATH, schema)
    return [path, schema]


def load_schema() -> dict:
    """The JSON Schema of ``controllers.json`` (``schema/controllers.schema.json``)."""
    return json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))
