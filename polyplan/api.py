"""The public Python API: maps in, certified switched controllers out (``docs/api.md``).

    import polyplan
    m = polyplan.load_map("maps/fig2.yaml")
    d = polyplan.synthesize(m)          # decompose -> plan -> synthesize -> check
    d.certified, d.failures
    d.controller([10.0, 45.0])          # u at a position (order 2: d.controller(x, v))
    d.cell_of([10.0, 45.0])             # cell id, None outside the free space
    d.in_certified_set([10.0, 45.0])    # the cells whose certified set holds it, () if none
    d.simulate([10.0, 45.0])            # the exact trajectory, with the stage's metrics
    d.to_casadi()                       # casadi.Function (x[, v]) -> (u, cell)
    d.export("out/", format="c")        # C source + header (CasADi code generation)

:func:`synthesize` runs the pipeline's own stage functions (:func:`polyplan.pipeline.compute`)
in memory, so a design here is the one ``polyplan run`` writes. A design that fails (an
infeasible cell, a cell whose certificate fails) is returned with ``certified`` false and
its :class:`Failure` list; exporting it, or :meth:`Design.require_certified`, raises
:class:`~polyplan.errors.DesignError` unless explicitly allowed. Input mistakes raise
:class:`~polyplan.errors.ConfigError` / :class:`~polyplan.errors.GeometryError` with one
line naming the place.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from . import artifacts
from .certify import CheckReport
from .config import MapConfig, map_from_data
from .config import load_map as _load_config
from .errors import ConfigError, DesignError, GeometryError, GeometryWarning
from .export import OUTSIDE, SwitchedLaw, casadi_function, export_files
from .geometry.decompose import Decomposition
from .geometry.polygon import fmt_point
from .pipeline import RunContext, compute
from .planning import Plan
from .simulate import cell_loop
from .synthesis.design import Controllers
from .trajectories import Run, sim_settings, simulate_start

__all__ = ["Design", "Failure", "GeometryWarning", "Map", "load_map", "synthesize"]


# ---------------------------------------------------------------------------- maps


@dataclass(frozen=True, repr=False)
class Map:
    """A validated map: environment, objective, dynamics, gains and options.

    Build one with :func:`load_map` (a YAML file), :meth:`from_dict` (the same keys as a
    map file, ``docs/map-format.md``) or :meth:`from_shapely` (a shapely ``Polygon`` with
    holes). ``config`` is the validated :class:`~polyplan.config.MapConfig` the pipeline
    stages take."""

    config: MapConfig

    @classmethod
    def from_file(cls, path: str | Path, *, allow_geometry_outside: bool = False) -> Map:
        """Read and validate a YAML map file (same as :func:`load_map`)."""
        return cls(_load_config(path, allow_geometry_outside=allow_geometry_outside))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, base: str | Path = ".",
                  where: str = "<dict>", allow_geometry_outside: bool = False) -> Map:
        """A map from a dictionary with the keys of a map file. ``environment.geometry``
        is relative to ``base`` and must lie inside it unless ``allow_geometry_outside``;
        errors are located at ``where`` (e.g. ``<dict>: objective.goal: point (120, 4) is
        outside the free space``)."""
        data = _plain(data)
        name = data.get("name") if isinstance(data, dict) else None
        path = Path(where)
        cfg = map_from_data(data, path, base=Path(base),
                            allow_geometry_outside=allow_geometry_outside)
        if name is None:  # the stem of '<dict>' is not a name
            cfg = MapConfig(path=cfg.path, name="map", spec=cfg.spec,
                            environment=cfg.environment)
        return cls(cfg)

    @classmethod
    def from_shapely(cls, polygon, *, objective: Mapping[str, Any],
                     gains: Mapping[str, Any], dynamics: Mapping[str, Any] | None = None,
                     hole_names: Iterable[str] | None = None, name: str = "map",
                     **sections: Any) -> Map:
        """A map whose free space is a shapely ``Polygon`` (its interiors are the holes,
        named ``hole_names`` or ``hole0``, ``hole1``, ...). ``objective``, ``gains``,
        ``dynamics`` and ``sections`` (``decomposition``, ``synthesis``, ``simulation``,
        ``deformations``) take the keys of a map file. A ``MultiPolygon`` of one part is
        accepted; z coordinates are dropped with a :class:`GeometryWarning`."""
        import shapely
        from shapely.geometry import MultiPolygon, Polygon

        if isinstance(polygon, MultiPolygon) and len(polygon.geoms) == 1:
            polygon = polygon.geoms[0]
        if not isinstance(polygon, Polygon):
            raise GeometryError(f"expected a shapely Polygon, got {type(polygon).__name__}",
                                where="from_shapely")
        if polygon.is_empty:
            raise GeometryError("the polygon is empty", where="from_shapely")
        if polygon.has_z:
            warnings.warn("from_shapely: z coordinates dropped (polyplan maps are planar)",
                          GeometryWarning, stacklevel=2)
            polygon = shapely.force_2d(polygon)
        rings = list(polygon.interiors)
        names = list(hole_names) if hole_names is not None else [f"hole{i}" for i in range(len(rings))]
        if len(names) != len(rings):
            raise ConfigError(f"{len(names)} hole name(s) for {len(rings)} hole(s)",
                              where="from_shapely: hole_names")
        data = {
            "name": name,
            "environment": {
                "boundary": [list(p) for p in polygon.exterior.coords],
                "holes": [{"name": n, "vertices": [list(p) for p in r.coords]}
                          for n, r in zip(names, rings, strict=True)],
            },
            "objective": dict(objective), "gains": dict(gains),
            **({"dynamics": dict(dynamics)} if dynamics is not None else {}),
            **sections,
        }
        return cls.from_dict(data, where="from_shapely")

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def order(self) -> int:
        return self.config.spec.dynamics.order

    @property
    def polygon(self):
        """The cleaned free space as a shapely ``Polygon``."""
        return self.config.environment.polygon

    def __repr__(self) -> str:
        env = self.config.environment
        from .planning import describe_objective

        return (f"Map({self.name!r}: {len(env.boundary)} boundary vertices, "
                f"{len(env.holes)} hole(s), order {self.order}, "
                f"{describe_objective(self.config.objective)})")


def _plain(data):
    """Tuples and numpy values -> lists and floats (what a YAML file would give)."""
    if isinstance(data, Mapping):
        return {k: _plain(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [_plain(v) for v in data]
    if isinstance(data, np.ndarray):
        return _plain(data.tolist())
    if isinstance(data, np.integer):
        return int(data)
    if isinstance(data, np.floating):
        return float(data)
    return data


def load_map(path: str | Path, *, allow_geometry_outside: bool = False) -> Map:
    """Read and validate a YAML map file (``docs/map-format.md``). Its
    ``environment.geometry`` file must lie in the map file's folder (after resolving
    symlinks) unless ``allow_geometry_outside``."""
    return Map.from_file(path, allow_geometry_outside=allow_geometry_outside)


# -------------------------------------------------------------------------- designs


@dataclass(frozen=True)
class Failure:
    """One thing that keeps a design from being certified: an infeasible cell (``kind
    "infeasible"``: its LP has no solution) or a failed certificate (``kind
    "certificate"``: the vertex check, independent of the LP, finds a violated
    constraint). ``message`` is the line the pipeline prints."""

    kind: Literal["infeasible", "certificate"]
    cell: int
    message: str

    def __str__(self) -> str:
        return self.message


@dataclass(repr=False)
class Design:
    """A synthesized and checked design: the stage values, and the switched law.

    ``decomposition``, ``plan``, ``controllers`` and ``check`` are the final (refined)
    design: the refine stage's values, equal to the decompose, plan, synthesize and check
    stages' when nothing needed refining. ``refinement`` is the refine stage's value (the
    rounds, the splits and what still fails), or None."""

    map: Map
    decomposition: Decomposition
    plan: Plan
    controllers: Controllers
    check: CheckReport
    refinement: Any = None
    law: SwitchedLaw = field(init=False)

    def __post_init__(self) -> None:
        self.law = SwitchedLaw.of(self.controllers, self.map.config.environment.tol)

    # --------------------------------------------------------------- verdict

    @property
    def order(self) -> int:
        return self.controllers.order

    @property
    def failures(self) -> list[Failure]:
        """Everything that failed, infeasible cells first; empty when certified."""
        out = []
        for c in self.controllers.infeasible:
            msg = c.violations[0]["message"] if c.violations else f"cell {c.spec.id}: infeasible"
            out.append(Failure("infeasible", c.spec.id, msg))
        bad = {f.cell for f in out}
        for cert in self.check.failed:
            if cert.cell not in bad:
                out.append(Failure("certificate", cert.cell, f"cell {cert.cell}: {cert.failures[0]}"))
        return out

    @property
    def certified(self) -> bool:
        """Every cell's LP is solved and every cell's certificate holds."""
        return not self.failures

    def require_certified(self) -> Design:
        """``self`` if certified, else :class:`DesignError` naming the first failure."""
        f = self.failures
        if f:
            ref = self.refinement
            why = "" if ref is None or not ref.stop_reason else (
                f" (after {ref.rounds} refinement round(s): {ref.stop_reason})")
            raise DesignError(f"{len(f)} of {len(self.controllers.cells)} cells fail; first: "
                              f"{f[0].message}{why}", where=self.map.name)
        return self

    def __repr__(self) -> str:
        n = len(self.controllers.cells)
        f = self.failures
        what = "certified" if not f else f"NOT certified: {len(f)} failure(s), see .failures"
        return f"Design({self.map.name!r}: order {self.order}, {n} cells, {what})"

    # ------------------------------------------------------------- evaluation

    def cell_of(self, x) -> int | None | np.ndarray:
        """The cell whose controller acts at position ``x``: an ``int``, or ``None``
        outside the free space. For an (N, 2) array: an int array, ``-1`` outside.
        On a shared face the exit-face rule decides (``docs/api.md``)."""
        X = _positions(x)
        cells = self.law.locate(X.reshape(-1, 2))
        if X.ndim == 1:
            c = int(cells[0])
            return None if c == OUTSIDE else c
        return cells

    def in_certified_set(self, x, v=None) -> tuple[int, ...]:
        """The cells whose certified set holds the state, in increasing order; ``()`` when
        none does (no certificate covers the state). Truthy exactly when some cell's does,
        so ``if d.in_certified_set(x, v):`` is the yes/no question.

        Order 1: ``x`` (the unicycle: the pose ``[x, y, th]``, whose look-ahead point is
        the certified one, or that point ``[x, y]``) lies in the cell, closed (several cells
        on a shared face). Order 2: ``(x, v)`` lies in the cell's certified set ``E``
        (FORMULATION 5b; the handoff design) or, with the paper's design, ``x`` in the cell
        and ``v`` in the velocity set (4b). Both with the map's geometric tolerance. Only
        cells that are certified count: an infeasible cell or one whose certificate fails
        certifies nothing."""
        X = np.asarray(x, dtype=float)
        model = self.map.config.spec.dynamics.robot
        if X.shape == (len(model.start_values),) and X.shape != (2,):  # a unicycle's pose
            X = model.start_point(X, self.map.config.spec.dynamics)[0]
        if X.shape != (2,):
            raise ValueError(f"x must be one position [x, y] (the unicycle: or a pose [x, y, "
                             f"th]), got shape {X.shape}")
        ctrl = self.controllers
        has_velocity = ctrl.model.velocity is not None
        if has_velocity and v is None:
            raise ValueError("this design is second order: call in_certified_set(x, v)")
        if not has_velocity and v is not None:
            raise ValueError("this design is first order: call in_certified_set(x) without v")
        V = None if v is None else np.asarray(v, dtype=float)
        if V is not None and V.shape != (2,):
            raise ValueError(f"v must be one velocity [vx, vy], got shape {V.shape}")
        tol = self.map.config.environment.tol
        failed = {c.cell for c in self.check.failed} | {c.spec.id for c in ctrl.infeasible}
        out = []
        for cell in ctrl.cells:
            i = cell.spec.id
            if i in failed:
                continue
            if np.any(np.asarray(cell.spec.A, float) @ X - np.asarray(cell.spec.b, float)
                      > tol):
                continue
            if V is not None:
                if cell.entry_set is not None:
                    if cell.entry_set.margin(X, V)[0] < -tol:
                        continue
                elif ctrl.velocity_set is not None and np.any(
                        ctrl.velocity_set.A @ V - ctrl.velocity_set.b > tol):
                    continue
            out.append(i)
        return tuple(sorted(out))

    def controller(self, x, v=None) -> np.ndarray:
        """The input ``u`` at position ``x`` (order 2: and velocity ``v``): shape (2,),
        or (N, 2) for (N, 2) arrays. Outside the free space ``u = 0``."""
        X = _positions(x)
        has_velocity = self.controllers.model.velocity is not None
        if has_velocity and v is None:
            raise ValueError("this design is second order: call controller(x, v)")
        if not has_velocity and v is not None:
            raise ValueError("this design is first order: call controller(x) without v")
        V = None if v is None else np.asarray(v, dtype=float).reshape(-1, 2)
        U = self.law.input(X.reshape(-1, 2), V)
        return U[0] if X.ndim == 1 else U

    def wheel_speeds(self, pose) -> np.ndarray:
        """The unicycle: ``(v, omega)`` at the pose ``(x, y, th)`` (axle and heading), shape
        (2,), or (N, 2) for (N, 3) poses: the look-ahead law at ``p = (x, y) + l (cos th,
        sin th)``, turned into wheel inputs (FORMULATION 10); the exported function's."""
        P = np.asarray(pose, dtype=float)
        if P.shape[-1:] != (3,) or P.ndim > 2 or self.law.dynamics is None:
            raise ValueError("wheel_speeds(pose) is for a unicycle design, with poses of "
                             f"shape (3,) or (N, 3); got {P.shape}")
        out = self.law.wheels(P.reshape(-1, 3))[0]
        return out[0] if P.ndim == 1 else out

    def simulate(self, x, v=None) -> Run:
        """The exact closed-loop trajectory from ``x`` (order 2: with velocity ``v``,
        default the map's ``simulation.start_velocity``; the unicycle: ``x`` is the pose
        ``[x, y, th]``, axle and heading), with the simulate stage's metrics and time
        limit. Raises :class:`GeometryError` outside the free space."""
        x = np.asarray(x, dtype=float)
        model = self.map.config.spec.dynamics.robot
        start = None
        if len(model.start_values) != 2:  # the unicycle: its look-ahead point is simulated
            if x.shape != (len(model.start_values),):
                raise ValueError(f"x must be one pose [{', '.join(model.start_values)}], got "
                                 f"shape {x.shape}")
            start, (x, _) = x, model.start_point(x, self.map.config.spec.dynamics)
        if x.shape != (2,):
            raise ValueError(f"x must be one position [x, y], got shape {x.shape}")
        has_velocity = self.controllers.model.velocity is not None
        if not has_velocity and v is not None:
            raise ValueError("this design is first order: call simulate(x) without v")
        c = self.cell_of(x)
        if c is None:
            raise GeometryError(f"point {fmt_point(x)} is outside the free space",
                                where="simulate")
        if has_velocity and v is None:
            v = self.map.config.spec.simulation.start_velocity
        loops = [cell_loop(self.controllers, cell) for cell in self.controllers.cells]
        env = self.map.config.environment
        st = sim_settings(self.decomposition, self.plan, self.map.config.spec, env.scale, env)
        return simulate_start(self.decomposition, self.plan, loops, st, x,
                              None if v is None else np.asarray(v, dtype=float), c, start)

    # ----------------------------------------------------------------- export

    def _guard(self, allow_uncertified: bool) -> None:
        if not allow_uncertified:
            try:
                self.require_certified()
            except DesignError as err:
                raise DesignError(f"{err.detail} (allow_uncertified=True, or --allow-infeasible, "
                                  "exports it anyway)", where=err.where) from None

    def to_casadi(self, name: str = "polyplan_controller", *, allow_uncertified: bool = False):
        """The whole switched law as a ``casadi.Function``: ``x`` -> ``(u, cell)`` (order 2:
        ``(x, v)`` -> ``(u, cell)``; the unicycle: ``pose`` (3) -> ``(vw, cell)``, ``vw =
        (v, omega)``); ``cell`` is -1 and the input 0 outside every cell."""
        self._guard(allow_uncertified)
        return casadi_function(self.law, name)

    def to_json(self) -> dict:
        """``controllers.json`` (FORMULATION 9; ``schema/controllers.schema.json``)."""
        return artifacts.controllers_to_json(self.controllers)

    def export(self, out: str | Path, format: Literal["c", "casadi", "json"] = "c", *,
               name: str = "polyplan_controller", allow_uncertified: bool = False) -> list[Path]:
        """Write the law to folder ``out``: ``casadi`` (``NAME.casadi``, a serialized
        Function), ``c`` (``NAME.c``, ``NAME.h`` and the example ``NAME_main.c``) or
        ``json`` (``controllers.json`` and ``controllers.schema.json``). Returns the files."""
        self._guard(allow_uncertified)
        fn = casadi_function(self.law, name)
        return export_files(fn, self.law, self.to_json() if format == "json" else None,
                            Path(out), format, provenance=self.provenance())

    def provenance(self) -> list[str]:
        """Where the design comes from, one line each (the header comment of the C
        export): the map and the SHA-256 of its file, the design's inputs hash (the refine
        stage's ``input_hash``, as ``refine/manifest.json`` of ``polyplan run`` records it
        for the same map and options), the design and gains, whether it is certified, and
        the versions of polyplan and CasADi."""
        import casadi

        from . import __version__
        from .pipeline.cache import sha256_file
        from .pipeline.runner import input_hashes

        cfg, ctrl = self.map.config, self.controllers
        path = Path(cfg.path)
        where = (f"file {path}, sha256 {sha256_file(path)}" if path.is_file()
                 else "built in memory, no file")
        model = ctrl.dynamics["model"] if ctrl.dynamics else f"order {ctrl.order}"
        gains = ", ".join(f"{k} = {np.asarray(v, dtype=float).tolist()}"
                          for k, v in ctrl.gains.items())
        f = self.failures
        if not f:
            verdict = "yes (every cell's LP is solved and its vertex certificate holds)"
        else:
            verdict = (f"NO: {len(f)} of {len(ctrl.cells)} cells fail, exported anyway "
                       f"(allow_uncertified / --allow-infeasible); first: {f[0].message}")
        return [
            f"map:        {cfg.name} ({where})",
            f"inputs:     sha256 {input_hashes(cfg, 'refine')['refine']} (the refine stage's "
            "input hash: refine/manifest.json)",
            f"design:     {ctrl.design}, {model}, {len(ctrl.cells)} cells, solver "
            f"{ctrl.solver} ({ctrl.formulation})",
            f"gains:      {gains}",
            f"certified:  {verdict}",
            f"polyplan:   {__version__} (casadi {casadi.__version__})",
        ]


def _positions(x) -> np.ndarray:
    X = np.asarray(x, dtype=float)
    if X.shape[-1:] != (2,) or X.ndim > 2:
        raise ValueError(f"x must have shape (2,) or (N, 2), got {X.shape}")
    return X


def synthesize(m: Map | MapConfig | str | Path, *, solver: str | None = None,
               formulation: Literal["dual", "vertex"] | None = None,
               progress: Callable[[Any, int, str], Any] | None = None,
               jobs: int = 1, scheduler: str | None = None) -> Design:
    """Decompose, plan, synthesize, check and refine ``m`` in memory (the pipeline's stage
    functions, no files); the design is the refined one (``Design.refinement`` says how).
    ``solver``/``formulation`` override the map's ``synthesis`` options; ``jobs`` processes
    solve the cells, or the workers of the Dask scheduler at ``scheduler`` (e.g.
    ``tcp://host:8786``) do (the same gains either way, and for any number). Returns the
    :class:`Design`, certified or not (see ``Design.failures``)."""
    if isinstance(m, str | Path):
        m = load_map(m)
    if isinstance(m, MapConfig):
        m = Map(m)
    cfg = m.config.with_synthesis(solver=solver, formulation=formulation)
    ctx = RunContext(allow_infeasible=True, jobs=jobs, scheduler=scheduler)
    if progress is not None:
        ctx.progress = progress
    values = compute(cfg, "refine", ctx)
    ref = values["refine"]
    return Design(Map(cfg), ref.decomposition, ref.plan, ref.controllers, ref.check,
                  refinement=ref)
