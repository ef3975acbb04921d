"""Map files (YAML) -> a typed, validated :class:`MapConfig`.

The schema is a set of pydantic models with ``extra`` keys rejected (a typo must not be
ignored). Every error becomes one :class:`ConfigError` line that names the file and the
YAML path, e.g. ``maps/office.yaml: objective.goal: point (120, 4) is outside the free
space``. Geometric checks (valid rings, goal inside the free space, the patrol hole
exists) run here too, so a bad map is rejected before any stage writes anything.
See ``docs/map-format.md`` for every key.
"""

from __future__ import annotations

import difflib
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator

from .errors import ConfigError, GeometryError, PolyplanError
from .geometry.polygon import Environment, RingInput, build_environment, fmt_point

# ----------------------------------------------------------------------- value types


def _number(x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise ValueError(f"expected a number, got {x!r}")
    if not math.isfinite(x):
        raise ValueError(f"expected a finite number, got {x!r}")
    return float(x)


def _point(x: Any) -> tuple[float, float]:
    if not isinstance(x, list | tuple) or len(x) != 2:
        raise ValueError(f"a point is [x, y], got {x!r}")
    return (_number(x[0]), _number(x[1]))


def _positive(x: Any) -> float:
    v = _number(x)
    if v <= 0:
        raise ValueError(f"must be positive, got {x!r}")
    return v


def _numbers(x: Any) -> tuple[float, ...]:
    if not isinstance(x, list | tuple):
        raise ValueError(f"expected a list of numbers, got {x!r}")
    return tuple(_number(v) for v in x)


def _string(x: Any) -> str:
    if not isinstance(x, str):
        raise ValueError(f"expected a string, got {x!r}")
    return x


def _int(x: Any) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        raise ValueError(f"expected an integer, got {x!r}")
    return x


def _count(x: Any) -> int:
    v = _int(x)
    if v < 0:
        raise ValueError(f"must be 0 or more, got {x!r}")
    return v


def _bool(x: Any) -> bool:
    if not isinstance(x, bool):
        raise ValueError(f"expected true or false, got {x!r}")
    return x


def _list(x: Any) -> list:
    if not isinstance(x, list):
        raise ValueError(f"expected a list, got {x!r}")
    return x


Number = Annotated[float, BeforeValidator(_number)]
Positive = Annotated[float, BeforeValidator(_positive)]
Point = Annotated[tuple[float, float], BeforeValidator(_point)]
Numbers = Annotated[tuple[float, ...], BeforeValidator(_numbers)]
Str = Annotated[str, BeforeValidator(_string)]
Int = Annotated[int, BeforeValidator(_int)]
Count = Annotated[int, BeforeValidator(_count)]
Points = Annotated[list[Point], BeforeValidator(_list)]

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


class _Strict(BaseModel):
    """Base of every section: frozen, unknown keys rejected with a did-you-mean hint."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            raise ValueError(f"expected a mapping of keys to values, got {data!r}")
        allowed = list(cls.model_fields)
        for key in data:
            if key not in allowed:
                close = difflib.get_close_matches(str(key), allowed, n=1)
                hint = f"; did you mean '{close[0]}'?" if close else ""
                raise ValueError(f"unknown key '{key}' (allowed: {', '.join(allowed)}){hint}")
        return data


# -------------------------------------------------------------------------- sections


class HoleSpec(_Strict):
    name: Str | None = None
    vertices: Points


class EnvironmentSpec(_Strict):
    boundary: Points | None = None
    holes: Annotated[list[HoleSpec], BeforeValidator(_list)] = []
    geometry: Str | None = None

    @model_validator(mode="after")
    def _one_source(self) -> EnvironmentSpec:
        if (self.boundary is None) == (self.geometry is None):
            raise ValueError("give either 'boundary' (with optional 'holes') or 'geometry'")
        if self.geometry is not None and self.holes:
            raise ValueError("'holes' cannot be combined with 'geometry' (the file holds them)")
        names = [h.name for h in self.holes if h.name is not None]
        for n in names:
            if not _NAME.match(n):
                raise ValueError(f"hole name '{n}' must be letters, digits, '_', '.' or '-'")
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"hole names must be unique; repeated: {', '.join(sorted(dup))}")
        return self


class ObjectiveSpec(_Strict):
    kind: Literal["stabilize", "patrol"]
    goal: Point | None = None
    around: Str | None = None
    waypoints: Points | None = None
    direction: Literal["ccw", "cw"] | None = None

    @model_validator(mode="after")
    def _by_kind(self) -> ObjectiveSpec:
        if self.kind == "stabilize":
            if self.goal is None:
                raise ValueError("kind 'stabilize' needs 'goal: [x, y]'")
            extra = [k for k in ("around", "waypoints", "direction") if getattr(self, k) is not None]
            if extra:
                raise ValueError(f"'{extra[0]}' is only used with kind 'patrol'")
        else:
            if self.goal is not None:
                raise ValueError("'goal' is only used with kind 'stabilize'")
            if (self.around is None) == (self.waypoints is None):
                raise ValueError("kind 'patrol' needs exactly one of 'around: <hole name>' "
                                 "or 'waypoints: [[x, y], ...]'")
            if self.waypoints is not None:
                if self.direction is not None:
                    raise ValueError("'direction' is only used with 'around'; the order of "
                                     "'waypoints' gives the direction")
                if len(self.waypoints) < 2:
                    raise ValueError("'waypoints' needs at least 2 points")
        return self

    @property
    def patrol_direction(self) -> str:
        return self.direction or "ccw"


class DynamicsSpec(_Strict):
    order: Literal[1, 2] = 1
    input_bound: Positive | None = 1.0
    velocity_bound: Positive | None = None

    @model_validator(mode="after")
    def _by_order(self) -> DynamicsSpec:
        if self.order == 2 and self.velocity_bound is None:
            raise ValueError("order 2 needs 'velocity_bound'")
        if self.order == 1 and self.velocity_bound is not None:
            raise ValueError("'velocity_bound' is only used with order 2")
        if self.order == 1 and self.input_bound is None:
            raise ValueError("order 1 needs 'input_bound' (without it the LP is unbounded: "
                             "the controller could be scaled up without limit)")
        return self


class GainsSpec(_Strict):
    K_h: Numbers
    K_V: Numbers
    K_vel: Numbers | None = None


class DecompositionSpec(_Strict):
    method: Literal["auto", "triangles", "cells"] = "auto"
    cells: Annotated[list[Points], BeforeValidator(_list)] | None = None

    @model_validator(mode="after")
    def _cells(self) -> DecompositionSpec:
        if self.method == "cells" and not self.cells:
            raise ValueError("method 'cells' needs 'cells: [[[x, y], ...], ...]'")
        if self.method != "cells" and self.cells is not None:
            raise ValueError("'cells' is only used with method 'cells'")
        return self


class SimulationSpec(_Strict):
    starts: Points = []
    random_starts: Count = 0
    seed: Int = 0
    start_velocity: Point = (0.0, 0.0)
    random_velocity: Annotated[bool, BeforeValidator(_bool)] = False
    time_limit: Positive | None = None
    arrival_tol: Positive | None = None
    laps: Count = 5
    samples: Annotated[int, BeforeValidator(_count)] = 2000

    @model_validator(mode="after")
    def _samples(self) -> SimulationSpec:
        if self.samples < 10:
            raise ValueError("'samples' must be at least 10")
        return self


class WeightsSpec(_Strict):
    beta: Number = 1.0
    S_l: Number = 1.0
    S_b: Number = 1.0
    S_w: Number = 1.0


_CONIC = ("highs", "clp", "cbc", "qpoases", "osqp", "proxqp", "qrqp", "gurobi", "cplex",
          "mosek", "superscs", "ooqp", "sqic", "hpipm", "daqp", "clarabel")


class SynthesisSpec(_Strict):
    solver: Str = "highs"
    tiebreak_solver: Str = "qpoases"
    formulation: Literal["dual", "vertex"] = "dual"
    weights: WeightsSpec = WeightsSpec()

    @model_validator(mode="after")
    def _plugins(self) -> SynthesisSpec:
        import casadi

        for key in ("solver", "tiebreak_solver"):
            name = getattr(self, key)
            if not casadi.has_conic(name):
                have = ", ".join(p for p in _CONIC if casadi.has_conic(p))
                raise _PathError(("synthesis", key), f"CasADi has no conic plugin '{name}' "
                                 f"(available here: {have})")
        return self


class MoveSpec(_Strict):
    from_: Point = Field(alias="from")
    to: Point

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            raise ValueError(f"expected {{from: [x, y], to: [x, y]}}, got {data!r}")
        for key in data:
            if key not in ("from", "from_", "to"):
                raise ValueError(f"unknown key '{key}' (allowed: from, to)")
        return data


_DEFORM_KINDS = ("move", "hole", "stretch", "affine", "jitter")


class DeformationSpec(_Strict):
    """One named deformation (FORMULATION 8); exactly one of the kinds below."""

    name: Str
    move: Annotated[list[MoveSpec], BeforeValidator(_list)] | None = None
    hole: Str | None = None
    scale: Positive | None = None
    rotate_deg: Number | None = None
    translate: Point | None = None
    stretch: Point | None = None
    affine: Annotated[tuple[Point, Point], BeforeValidator(_list)] | None = None
    offset: Point | None = None
    jitter: Positive | None = None
    seed: Int = 0
    samples: Count = 100
    steps: Count = 1

    @model_validator(mode="after")
    def _one_kind(self) -> DeformationSpec:
        kinds = [k for k in _DEFORM_KINDS if getattr(self, k) is not None]
        if len(kinds) != 1:
            raise ValueError(f"give exactly one of {', '.join(_DEFORM_KINDS)} "
                             f"(got {', '.join(kinds) or 'none'})")
        kind = kinds[0]
        if not _NAME.match(self.name):
            raise ValueError(f"name '{self.name}' must be letters, digits, '_', '.' or '-'")
        if kind == "hole":
            ops = [k for k in ("scale", "rotate_deg", "translate") if getattr(self, k) is not None]
            if len(ops) != 1:
                raise ValueError("'hole' needs exactly one of scale, rotate_deg, translate")
        else:
            for k in ("scale", "rotate_deg", "translate"):
                if getattr(self, k) is not None:
                    raise ValueError(f"'{k}' is only used with 'hole'")
        if self.offset is not None and kind != "affine":
            raise ValueError("'offset' is only used with 'affine'")
        if kind == "affine" and abs(np.linalg.det(np.array(self.affine))) < 1e-12:
            raise ValueError("the affine matrix is singular")
        if self.steps < 1:
            raise ValueError("'steps' must be at least 1")
        if kind == "jitter" and self.steps != 1:
            raise ValueError("'steps' does not apply to 'jitter' (it already sweeps the radius)")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in _DEFORM_KINDS if getattr(self, k) is not None)


class FiguresSpec(_Strict):
    """``figures``: the file formats of every figure and the resolution of raster ones."""

    format: Annotated[list[Literal["png", "svg", "pdf"]], BeforeValidator(_list)] = ["png"]
    dpi: Int = 130

    @model_validator(mode="after")
    def _check(self) -> FiguresSpec:
        if not self.format:
            raise _PathError(("figures", "format"), "needs at least one of png, svg, pdf")
        dup = sorted({f for f in self.format if self.format.count(f) > 1})
        if dup:
            raise _PathError(("figures", "format"), f"repeated format: {', '.join(dup)}")
        if not 50 <= self.dpi <= 1200:
            raise _PathError(("figures", "dpi"), f"must be an integer from 50 to 1200, got "
                             f"{self.dpi}")
        return self


class MapSpec(_Strict):
    name: Str | None = None
    environment: EnvironmentSpec
    objective: ObjectiveSpec
    dynamics: DynamicsSpec = DynamicsSpec()
    gains: GainsSpec
    decomposition: DecompositionSpec = DecompositionSpec()
    synthesis: SynthesisSpec = SynthesisSpec()
    simulation: SimulationSpec = SimulationSpec()
    deformations: Annotated[list[DeformationSpec], BeforeValidator(_list)] = []
    figures: FiguresSpec = FiguresSpec()

    @model_validator(mode="after")
    def _gain_lengths(self) -> MapSpec:
        order = self.dynamics.order
        want = {"K_h": order, "K_V": order, "K_vel": 1 if order == 2 else None}
        for key, n in want.items():
            value = getattr(self.gains, key)
            if n is None:
                if value is not None:
                    raise _PathError(("gains", key), "is only used with dynamics.order 2")
            elif value is None:
                raise _PathError(("gains", key), f"missing (order {order} needs {n} value(s))")
            elif len(value) != n:
                raise _PathError(("gains", key),
                                 f"order {order} needs {n} value(s), got {len(value)}")
        sim = self.simulation
        if order == 1 and (sim.random_velocity or any(sim.start_velocity)):
            raise _PathError(("simulation",), "'start_velocity' and 'random_velocity' are only "
                             "used with dynamics.order 2")
        if order == 2 and max(abs(v) for v in sim.start_velocity) > self.dynamics.velocity_bound:
            raise _PathError(("simulation", "start_velocity"),
                             f"{list(sim.start_velocity)} is outside the velocity set "
                             f"|v_i| <= {self.dynamics.velocity_bound}")
        names = [d.name for d in self.deformations]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise _PathError(("deformations",), f"deformation names must be unique; repeated: "
                             f"{', '.join(dup)}")
        if self.name is not None and not _NAME.match(self.name):
            raise _PathError(("name",), "must be letters, digits, '_', '.' or '-' "
                             f"(it names the artifact folder), got {self.name!r}")
        return self


class _PathError(ValueError):
    """A ValueError raised in a model validator that knows the exact path it is about."""

    def __init__(self, loc: tuple, message: str):
        self.loc = loc
        super().__init__(message)


# ------------------------------------------------------------------------ the result


@dataclass(frozen=True)
class MapConfig:
    """A validated map: the spec as written, plus the cleaned, valid environment."""

    path: Path
    name: str
    spec: MapSpec
    environment: Environment

    @property
    def objective(self) -> ObjectiveSpec:
        return self.spec.objective

    def with_synthesis(self, **changes) -> MapConfig:
        """A copy with some ``synthesis`` options replaced (CLI overrides); ``None`` values
        are ignored. The result goes through validation again."""
        changes = {k: v for k, v in changes.items() if v is not None}
        if not changes:
            return self
        data = self.spec.model_dump(mode="json")
        data["synthesis"].update(changes)
        try:
            spec = MapSpec.model_validate(data)
        except ValidationError as err:
            raise _first_error(err).located("command line") from None
        return MapConfig(path=self.path, name=self.name, spec=spec, environment=self.environment)

    def section_json(self, *keys: str) -> str:
        """Canonical JSON of some top-level sections (for input hashes)."""
        data = self.spec.model_dump(mode="json")
        return json.dumps({k: data[k] for k in keys}, sort_keys=True)

    def environment_json(self) -> str:
        env = self.environment
        return json.dumps({
            "boundary": env.boundary.tolist(),
            "holes": [[h.name, h.vertices.tolist()] for h in env.holes],
        }, sort_keys=True)


# --------------------------------------------------------------------------- loading


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML silently keeps the last of two equal keys; we reject them."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                mark = key_node.start_mark
                raise ConfigError(f"line {mark.line + 1}: key '{key}' appears twice")
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def read_yaml(path: Path) -> Any:
    if not path.is_file():
        raise ConfigError("file not found", where=str(path))
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"cannot read the file: {err}", where=str(path)) from None
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - SafeLoader subclass
    except ConfigError as err:
        raise err.located(str(path)) from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        at = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ConfigError(f"{at}YAML syntax error: {problem}", where=str(path)) from None


def format_loc(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def _first_error(err: ValidationError) -> ConfigError:
    e = err.errors(include_url=False)[0]
    loc = tuple(e["loc"])
    ctx = e.get("ctx") or {}
    cause = ctx.get("error")
    if isinstance(cause, _PathError):
        return ConfigError(str(cause), where=format_loc(cause.loc))
    msg = str(cause) if cause is not None else e["msg"]
    if e["type"] == "missing":
        msg = "missing required key"
    elif e["type"] == "literal_error":
        msg = f"{e['msg'].replace('Input should be', 'must be')} (got {e['input']!r})"
    elif e["type"] == "extra_forbidden":
        msg = "unknown key"
    return ConfigError(msg, where=format_loc(loc))


def _load_geometry_file(base: Path, rel: str) -> tuple[list, list]:
    from shapely import wkt
    from shapely.geometry import Polygon, shape

    where = "environment.geometry"
    path = (base / rel).resolve()
    if not path.is_file():
        raise ConfigError(f"file '{rel}' not found (looked for {path})", where=where)
    try:
        text = path.read_text(encoding="utf-8")
        if path.suffix.lower() == ".wkt":
            geom = wkt.loads(text)
        else:
            data = json.loads(text)
            if data.get("type") == "FeatureCollection":
                feats = data.get("features") or []
                if len(feats) != 1:
                    raise ConfigError(f"'{rel}': a FeatureCollection must hold exactly one "
                                      f"Polygon feature, found {len(feats)} features",
                                      where=where)
                data = feats[0]
            if data.get("type") == "Feature":
                data = data.get("geometry") or {}
            geom = shape(data)
    except ConfigError:
        raise
    except Exception as err:  # noqa: BLE001 - any parse failure is the user's file
        raise ConfigError(f"cannot read '{rel}': {err}", where=where) from None
    if geom.geom_type == "MultiPolygon" and len(geom.geoms) == 1:
        geom = geom.geoms[0]
    if not isinstance(geom, Polygon):
        raise ConfigError(f"'{rel}' must hold one Polygon, found {geom.geom_type}", where=where)
    return list(geom.exterior.coords), [list(r.coords) for r in geom.interiors]


def _environment(spec: MapSpec, base: Path) -> Environment:
    env_spec = spec.environment
    if env_spec.geometry is not None:
        boundary, hole_rings = _load_geometry_file(base, env_spec.geometry)
        src = f"environment.geometry ({env_spec.geometry})"
        b = RingInput(f"{src} exterior", np.array(boundary, dtype=float))
        holes = [RingInput(f"{src} interior {i}", np.array(r, dtype=float), f"hole{i}")
                 for i, r in enumerate(hole_rings)]
    else:
        b = RingInput("environment.boundary", np.array(env_spec.boundary, dtype=float))
        holes = []
        for i, h in enumerate(env_spec.holes):
            name = h.name or f"hole{i}"
            holes.append(RingInput(f"environment.holes[{i}] ({name})",
                                   np.array(h.vertices, dtype=float).reshape(-1, 2), name))
    return build_environment(b, holes)


def _check_objective(spec: MapSpec, env: Environment) -> None:
    obj = spec.objective
    if obj.kind == "stabilize":
        reason = env.locate(obj.goal)
        if reason:
            raise GeometryError(reason, where="objective.goal")
    elif obj.around is not None:
        if env.hole(obj.around) is None:
            names = ", ".join(h.name for h in env.holes) or "none: the map has no holes"
            raise GeometryError(f"no hole named '{obj.around}' (holes: {names})",
                                where="objective.around")
    else:
        for i, w in enumerate(obj.waypoints):
            reason = env.locate(w)
            if reason:
                raise GeometryError(reason, where=f"objective.waypoints[{i}]")
    known = np.concatenate([env.boundary, *(h.vertices for h in env.holes)])
    if obj.kind == "stabilize":
        known = np.vstack([known, np.asarray(obj.goal, dtype=float)])
    for i, d in enumerate(spec.deformations):
        for j, mv in enumerate(d.move or []):
            dist = np.hypot(*(known - np.asarray(mv.from_)).T)
            if dist.min() > 1e-6 * env.scale:
                near = known[int(np.argmin(dist))]
                raise GeometryError(f"no vertex at {fmt_point(mv.from_)} (nearest: "
                                    f"{fmt_point(near)}, {dist.min():.3g} away)",
                                    where=f"deformations[{i}] ({d.name}).move[{j}].from")
        if d.hole is not None and env.hole(d.hole) is None:
            names = ", ".join(h.name for h in env.holes) or "none: the map has no holes"
            raise GeometryError(f"no hole named '{d.hole}' (holes: {names})",
                                where=f"deformations[{i}] ({d.name}).hole")
    for i, s in enumerate(spec.simulation.starts):
        reason = env.locate(s)
        if reason:
            raise GeometryError(reason, where=f"simulation.starts[{i}]")


def load_map(path: str | Path) -> MapConfig:
    """Read, validate and clean a map file; raise :class:`ConfigError`/:class:`GeometryError`
    (one line, file and YAML path in the message) on any problem."""
    path = Path(path)
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError("the file must be a YAML mapping (keys such as environment, "
                          "objective, gains)", where=str(path))
    try:
        spec = MapSpec.model_validate(data)
    except ValidationError as err:
        raise _first_error(err).located(str(path)) from None
    try:
        env = _environment(spec, path.parent)
        _check_objective(spec, env)
    except PolyplanError as err:
        raise err.located(str(path)) from None
    return MapConfig(path=path, name=spec.name or path.stem, spec=spec, environment=env)


def describe_objective(obj: ObjectiveSpec) -> str:
    if obj.kind == "stabilize":
        return f"stabilize at {fmt_point(obj.goal)}"
    if obj.around is not None:
        return f"patrol {obj.patrol_direction} around '{obj.around}'"
    return f"patrol through {len(obj.waypoints)} waypoints"


def describe(cfg: MapConfig) -> str:
    """One line that says what the map is, for ``polyplan validate``."""
    env = cfg.environment
    what = describe_objective(cfg.objective)
    return (f"{cfg.path}: ok — map '{cfg.name}', boundary of {len(env.boundary)} vertices, "
            f"{len(env.holes)} hole(s), free area {env.area:.6g}, {what}, "
            f"order {cfg.spec.dynamics.order}")
