"""Map files (YAML) -> a typed, validated :class:`MapConfig`.

The schema is a set of pydantic models with ``extra`` keys rejected (a typo must not be
ignored). Every error becomes one :class:`ConfigError` line that names the file and the
YAML path, e.g. ``maps/office.yaml: objective.goal: point (120, 4) is outside the free
space``. Geometric checks (valid rings, goal inside the free space, the patrol hole
exists) run here too, so a bad map is rejected before any stage writes anything.
See ``docs/map-format.md`` for every key.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import re
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator

from .errors import ConfigError, GeometryError, PolyplanError
from .geometry.polygon import Environment, RingInput, build_environment, fmt_point

# ----------------------------------------------------------------------- value types


#: Largest magnitude of any number in a map file: beyond it the LPs and the geometry lose
#: every digit of precision (and no physical map needs it).
MAX_MAGNITUDE = 1e9


def _number(x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise ValueError(f"expected a number, got {_clip(x)}")
    try:
        v = float(x)
    except OverflowError:
        raise ValueError(f"the number {_clip(x)} is too large") from None
    if not math.isfinite(v):
        raise ValueError(f"expected a finite number, got {_clip(x)}")
    if abs(v) > MAX_MAGNITUDE:
        raise ValueError(f"{_clip(x)} is too large: numbers must lie within "
                         f"+-{MAX_MAGNITUDE:g}")
    return v


def _point(x: Any) -> tuple[float, float]:
    if not isinstance(x, list | tuple) or len(x) != 2:
        raise ValueError(f"a point is [x, y], got {_clip(x)}")
    return (_number(x[0]), _number(x[1]))


def _positive(x: Any) -> float:
    v = _number(x)
    if v <= 0:
        raise ValueError(f"must be positive, got {_clip(x)}")
    return v


def _numbers(x: Any) -> tuple[float, ...]:
    if not isinstance(x, list | tuple):
        raise ValueError(f"expected a list of numbers, got {_clip(x)}")
    return tuple(_number(v) for v in x)


def _string(x: Any) -> str:
    if not isinstance(x, str):
        raise ValueError(f"expected a string, got {_clip(x)}")
    return x


def _int(x: Any) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        raise ValueError(f"expected an integer, got {_clip(x)}")
    return x


def _count(x: Any) -> int:
    v = _int(x)
    if v < 0:
        raise ValueError(f"must be 0 or more, got {_clip(x)}")
    return v


def _bounded(limit: int):
    """A count of at most ``limit`` (a huge count is a run that never ends)."""

    def check(x: Any) -> int:
        v = _count(x)
        if v > limit:
            raise ValueError(f"must be at most {limit:,}, got {_clip(x)}")
        return v

    return check


def _order(x: Any) -> int:
    v = _int(x)  # true is not 1
    if v not in (1, 2):
        raise ValueError(f"must be 1 or 2, got {_clip(x)}")
    return v


def _bool(x: Any) -> bool:
    if not isinstance(x, bool):
        raise ValueError(f"expected true or false, got {_clip(x)}")
    return x


#: Longest echo of a user's value in a message (a huge value must not become a huge line).
ECHO_LIMIT = 60


def _clip(x: Any) -> str:
    """``repr(x)``, shortened to :data:`ECHO_LIMIT` characters, on one line."""
    try:
        text = repr(x)
    except Exception:  # noqa: BLE001 - e.g. an int too long to print
        text = f"<{type(x).__name__}>"
    return text if len(text) <= ECHO_LIMIT else text[:ECHO_LIMIT - 3] + "..."


def _list(x: Any) -> list:
    if not isinstance(x, list):
        raise ValueError(f"expected a list, got {_clip(x)}")
    return x


Number = Annotated[float, BeforeValidator(_number)]
Positive = Annotated[float, BeforeValidator(_positive)]
Point = Annotated[tuple[float, float], BeforeValidator(_point)]
Numbers = Annotated[tuple[float, ...], BeforeValidator(_numbers)]
Str = Annotated[str, BeforeValidator(_string)]
Int = Annotated[int, BeforeValidator(_int)]
Count = Annotated[int, BeforeValidator(_count)]
Seed = Annotated[int, BeforeValidator(_bounded(2**63 - 1))]
Points = Annotated[list[Point], BeforeValidator(_list)]

#: Names that become file or folder names (map, hole, deformation, experiment): a safe slug.
_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,99}")
NAME_RULE = "1 to 100 letters, digits, '_', '.' or '-', not starting with '.'"


def is_name(x: Any) -> bool:
    return isinstance(x, str) and _NAME.fullmatch(x) is not None


def slugify(text: str) -> str:
    """A safe name from any text (a file stem): other characters become '-', leading dots
    go, at most 100 characters; ``map`` if nothing is left."""
    slug = re.sub(r"[^A-Za-z0-9_.-]+", "-", text).lstrip(".")[:100]
    return slug if is_name(slug) else "map"


class _Strict(BaseModel):
    """Base of every section: frozen, unknown keys rejected with a did-you-mean hint."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            raise ValueError(f"expected a mapping of keys to values, got {_clip(data)}")
        allowed = list(cls.model_fields)
        for key in data:
            if key not in allowed:
                close = difflib.get_close_matches(str(key), allowed, n=1)
                hint = f"; did you mean '{close[0]}'?" if close else ""
                raise ValueError(f"unknown key {_clip(key)} (allowed: {', '.join(allowed)}){hint}")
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
            if not is_name(n):
                raise ValueError(f"hole name {_clip(n)} must be {NAME_RULE}")
        seen: set[str] = set()
        dup = {n for n in names if n in seen or seen.add(n)}  # linear: maps have 10,000s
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
    order: Annotated[int, BeforeValidator(_order)] = 1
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


def _nonnegative(x: Any) -> float:
    v = _number(x)
    if v < 0:
        raise ValueError(f"must be >= 0, got {_clip(x)}")
    return v


def _angle(x: Any) -> float:
    v = _number(x)
    if not 0 <= v < 60:
        raise ValueError(f"must be in [0, 60) degrees, got {_clip(x)}")
    return v


class RobotSpec(_Strict):
    #: the robot is a disc of this radius: walls and obstacles grow by it (0: a point)
    radius: Annotated[float, BeforeValidator(_nonnegative)] = 0.0


class DecompositionSpec(_Strict):
    method: Literal["auto", "triangles", "cells"] = "auto"
    cells: Annotated[list[Points], BeforeValidator(_list)] | None = None
    #: a cell with a smaller angle (degrees) makes the decomposition add points on the
    #: walls and triangulate again (sliver repair); 0 turns it off
    min_angle: Annotated[float, BeforeValidator(_angle)] = 5.0
    #: cells with a longer diagonal are halved before synthesis (none by default)
    max_cell_diameter: Positive | None = None
    #: split the cells that are infeasible or not certified, and try again (refine stage)
    refine: Annotated[bool, BeforeValidator(_bool)] = True
    #: at most this many refinement rounds
    max_rounds: Annotated[int, BeforeValidator(_bounded(50))] = 8
    #: cells with a longest diagonal below this are not split (default: 1e-3 x map scale)
    min_cell_size: Positive | None = None
    #: no refinement round starts with this many cells or more
    max_cells: Annotated[int, BeforeValidator(_bounded(10_000_000))] = 100_000

    @model_validator(mode="after")
    def _cells(self) -> DecompositionSpec:
        if self.method == "cells" and not self.cells:
            raise ValueError("method 'cells' needs 'cells: [[[x, y], ...], ...]'")
        if self.method != "cells" and self.cells is not None:
            raise ValueError("'cells' is only used with method 'cells'")
        return self


class SimulationSpec(_Strict):
    starts: Points = []
    random_starts: Annotated[int, BeforeValidator(_bounded(10_000))] = 0
    seed: Seed = 0
    start_velocity: Point = (0.0, 0.0)
    random_velocity: Annotated[bool, BeforeValidator(_bool)] = False
    time_limit: Positive | None = None
    arrival_tol: Positive | None = None
    laps: Annotated[int, BeforeValidator(_bounded(1_000))] = 5
    samples: Annotated[int, BeforeValidator(_bounded(1_000_000))] = 2000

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


#: The CasADi conic plugins polyplan supports, per use. A plugin name makes CasADi load a
#: shared library (``libcasadi_conic_<name>.so``, searched for in the current directory,
#: too), so a name is checked against this list before anything touches CasADi, and
#: validation never loads a plugin.
LP_SOLVERS = ("highs", "clp")
TIEBREAK_SOLVERS = ("qpoases", "highs")
_SOLVERS = {"solver": LP_SOLVERS, "tiebreak_solver": TIEBREAK_SOLVERS}


def _radius(x: Any) -> float | str:
    if x == "auto":
        return "auto"
    if isinstance(x, str):
        raise ValueError(f"expected 'auto' or a number >= 0, got {x!r}")
    v = _number(x)
    if v < 0:
        raise ValueError(f"must be 'auto' or >= 0, got {x!r}")
    return v


def _fraction(x: Any) -> float:
    v = _number(x)
    if not 0 < v <= 1:
        raise ValueError(f"must be in (0, 1], got {x!r}")
    return v


Radius = Annotated[float | str, BeforeValidator(_radius)]
Fraction = Annotated[float, BeforeValidator(_fraction)]

DESIGNS = ("margin", "paper", "handoff")


class SynthesisSpec(_Strict):
    solver: Str = "highs"
    tiebreak_solver: Str = "qpoases"
    formulation: Literal["dual", "vertex"] = "dual"
    weights: WeightsSpec = WeightsSpec()
    #: FORMULATION 4d: ``margin`` (robust to landmark and velocity errors; the default for
    #: order 1), ``handoff`` (5b: certified sets that hand off; the default for order 2) or
    #: ``paper`` (4a/4b as in the paper).
    design: Literal["margin", "paper", "handoff"] | None = None
    #: The design radius as a fraction of each cell's largest radius ``rho*`` (margin);
    #: handoff: the ECLF slack kept, as a fraction of each exit cell's best one.
    margin_fraction: Fraction = 0.5
    #: ``auto`` (``margin_fraction * rho*`` per cell) or an absolute radius in map units.
    landmark_error: Radius = "auto"
    #: ``auto`` (``margin_fraction * delta*`` per cell) or an absolute speed; default 0.
    velocity_error: Radius = 0.0

    def design_for(self, order: int) -> str:
        return self.design or ("margin" if order == 1 else "handoff")

    @model_validator(mode="after")
    def _plugins(self) -> SynthesisSpec:
        for key, allowed in _SOLVERS.items():
            name = getattr(self, key)
            if name not in allowed:
                raise _PathError(("synthesis", key), f"unsupported solver {_clip(name)} "
                                 f"(polyplan supports: {', '.join(allowed)})")
        return self


class MoveSpec(_Strict):
    from_: Point = Field(alias="from")
    to: Point

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            raise ValueError(f"expected {{from: [x, y], to: [x, y]}}, got {_clip(data)}")
        for key in data:
            if key not in ("from", "from_", "to"):
                raise ValueError(f"unknown key {_clip(key)} (allowed: from, to)")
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
    seed: Seed = 0
    samples: Annotated[int, BeforeValidator(_bounded(10_000))] = 100
    steps: Annotated[int, BeforeValidator(_bounded(1_000))] = 1

    @model_validator(mode="after")
    def _one_kind(self) -> DeformationSpec:
        kinds = [k for k in _DEFORM_KINDS if getattr(self, k) is not None]
        if len(kinds) != 1:
            raise ValueError(f"give exactly one of {', '.join(_DEFORM_KINDS)} "
                             f"(got {', '.join(kinds) or 'none'})")
        kind = kinds[0]
        if not is_name(self.name):
            raise ValueError(f"name {_clip(self.name)} must be {NAME_RULE}")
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
    robot: RobotSpec = RobotSpec()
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
        syn = self.synthesis
        design = syn.design_for(order)
        if design == "handoff" and order == 1:
            raise _PathError(("synthesis", "design"), "the handoff design is for dynamics.order "
                             "2; order 1 uses 'margin' (the default) or 'paper'")
        if design == "margin" and order == 2:
            raise _PathError(("synthesis", "design"), "the margin design is for dynamics.order 1; "
                             "order 2 uses 'handoff' (the default) or 'paper'")
        if design in ("paper", "handoff"):
            keys = ("landmark_error", "velocity_error") + (
                ("margin_fraction",) if design == "paper" else ())
            given = [k for k in keys
                     if getattr(syn, k) != SynthesisSpec.model_fields[k].default]
            if given:
                raise _PathError(("synthesis", given[0]), "is only used with design 'margin'"
                                 + ("" if design == "paper" else " (order 1)"))
        names = [d.name for d in self.deformations]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise _PathError(("deformations",), f"deformation names must be unique; repeated: "
                             f"{', '.join(dup)}")
        if self.name is not None and not is_name(self.name):
            raise _PathError(("name",), f"must be {NAME_RULE} (it names the artifact folder), "
                             f"got {_clip(self.name)}")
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
    #: set when the map has no ``name:`` and its file stem was not a safe name
    name_note: str | None = None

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
            raise first_error(err).located("command line") from None
        return MapConfig(path=self.path, name=self.name, spec=spec, environment=self.environment,
                         name_note=self.name_note)

    def section_json(self, *keys: str) -> str:
        """Canonical JSON of some top-level sections (for input hashes)."""
        data = self.spec.model_dump(mode="json")
        return json.dumps({k: data[k] for k in keys}, sort_keys=True)

    def environment_json(self) -> str:
        env = self.environment
        return json.dumps({
            "boundary": env.boundary.tolist(),
            "holes": [[h.name, h.vertices.tolist()] for h in env.holes],
            "robot_radius": self.spec.robot.radius,
        }, sort_keys=True)


# --------------------------------------------------------------------------- loading


#: Resource limits of a YAML file (map, pipeline, paper): bytes, nesting depth, and the
#: number of values after expanding aliases (a "billion laughs" file is a few hundred
#: bytes). Generous for real maps (a 10,000-vertex map is ~40,000 values).
MAX_FILE_BYTES = 8 * 1024 * 1024
MAX_DEPTH = 40
MAX_VALUES = 1_000_000
#: Longest integer literal (digits) and string value (characters) read.
MAX_INT_DIGITS = 30
MAX_STRING = 10_000

_MERGE_TAG = "tag:yaml.org,2002:merge"
_FLOAT_TAG = "tag:yaml.org,2002:float"


class _Limits:
    """The checks done while constructing (shared by both loaders)."""

    def construct_document(self, node):
        _check_nodes(node)
        return super().construct_document(node)

    def construct_yaml_int(self, node):
        digits = sum(ch.isdigit() for ch in str(node.value))
        if digits > MAX_INT_DIGITS:
            raise ConfigError(f"line {node.start_mark.line + 1}: an integer of {digits} digits "
                              f"is too long (at most {MAX_INT_DIGITS})")
        return super().construct_yaml_int(node)

    def construct_yaml_str(self, node):
        value = super().construct_yaml_str(node)
        if len(value) > MAX_STRING:
            raise ConfigError(f"line {node.start_mark.line + 1}: a string of {len(value)} "
                              f"characters is too long (at most {MAX_STRING})")
        return value


class _UniqueKeyLoader(_Limits, yaml.SafeLoader):
    """A SafeLoader with limits: nesting depth (checked while composing, so a deeply nested
    file cannot exhaust the stack), alias expansion, key types, repeated keys (PyYAML
    silently keeps the last of two equal keys) and merge keys (refused), each reported
    with its YAML path; and ``1e308`` read as a number (YAML 1.2; PyYAML needs a dot)."""

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                mark = self.peek_event().start_mark
                raise ConfigError(f"line {mark.line + 1}: nesting deeper than {MAX_DEPTH} levels")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


_CSafeLoader = getattr(yaml, "CSafeLoader", None)  # libyaml's parser, if PyYAML has it


if _CSafeLoader is not None:
    class _FastLoader(_Limits, _CSafeLoader):
        """The same loader on libyaml's parser (about 4x faster on a 3,000-hole map): the
        constructors and checks are :class:`_Limits`; the nesting depth is checked on the
        event stream first (:func:`_check_depth`), since libyaml composes in C."""
else:  # pragma: no cover - PyYAML without libyaml
    _FastLoader = None

for _loader in (_UniqueKeyLoader, _FastLoader):
    if _loader is None:
        continue
    _loader.add_constructor("tag:yaml.org,2002:int", _loader.construct_yaml_int)
    _loader.add_constructor("tag:yaml.org,2002:str", _loader.construct_yaml_str)
    # YAML 1.2 floats without a dot (1e308, -2E-5); PyYAML (YAML 1.1) reads them as strings
    _loader.add_implicit_resolver(
        _FLOAT_TAG, re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
        list("-+0123456789"))


def _check_depth(text: str) -> None:
    """:data:`MAX_DEPTH` on libyaml's event stream, counted as ``_UniqueKeyLoader`` counts
    it (every node, the root at depth 1), with the same message."""
    depth = 0
    for ev in yaml.parse(text, Loader=_CSafeLoader):
        if isinstance(ev, yaml.NodeEvent):  # scalar, alias, sequence or mapping start
            if depth + 1 > MAX_DEPTH:
                raise ConfigError(f"line {ev.start_mark.line + 1}: nesting deeper than "
                                  f"{MAX_DEPTH} levels")
            if isinstance(ev, yaml.CollectionStartEvent):
                depth += 1
        elif isinstance(ev, yaml.CollectionEndEvent):
            depth -= 1


def _load_text(text: str):
    """libyaml first; on a syntax error the pure-Python loader reads the text again, so
    that the message is worded as it always was."""
    if _FastLoader is not None and "\t" not in text:  # libyaml accepts tabs PyYAML refuses
        try:
            _check_depth(text)
            return yaml.load(text, Loader=_FastLoader)  # noqa: S506 - CSafeLoader subclass
        except yaml.YAMLError:
            pass
    return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - SafeLoader subclass


def _check_nodes(root) -> None:
    """Walk the composed document once: keys are scalars, no key is repeated, no merge
    keys, no recursive alias, and aliases do not expand beyond :data:`MAX_VALUES`."""
    sizes: dict[int, int] = {}
    active: set[int] = set()
    checked: set[int] = set()

    def size(node, loc: tuple) -> int:
        key = id(node)
        if key in sizes:
            return sizes[key]
        if key in active:
            raise ConfigError("a YAML alias refers to the value that contains it",
                              where=format_loc(loc))
        active.add(key)
        n = 1
        if isinstance(node, yaml.MappingNode):
            if key not in checked:
                checked.add(key)
                _check_keys(node, loc)
            for k, v in node.value:
                n += size(v, (*loc, str(k.value)))
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                n += size(v, (*loc, i))
        active.discard(key)
        if n > MAX_VALUES:
            raise ConfigError(f"the document expands to more than {MAX_VALUES:,} values "
                              "(aliases expand too much)", where=format_loc(loc))
        sizes[key] = n
        return n

    size(root, ())


def _check_keys(node, loc: tuple) -> None:
    seen: set[str] = set()
    for k, _ in node.value:
        if k.tag == _MERGE_TAG:
            raise ConfigError(f"line {k.start_mark.line + 1}: YAML merge keys ('<<') are not "
                              "supported: write the keys out", where=format_loc(loc))
        if not isinstance(k, yaml.ScalarNode):
            raise ConfigError(f"line {k.start_mark.line + 1}: a key must be a plain name, not a "
                              f"{'list' if isinstance(k, yaml.SequenceNode) else 'mapping'}",
                              where=format_loc(loc))
        name = str(k.value)
        if name in seen:
            raise ConfigError(f"line {k.start_mark.line + 1}: key {_clip(name)} appears twice",
                              where=format_loc((*loc, name)))
        seen.add(name)


def _file_kind(mode: int) -> str | None:
    """What a non-regular file is, for a message (None: a regular file)."""
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a pipe (FIFO)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def read_yaml(path: Path) -> Any:
    """Parse a YAML file within the limits above; every problem is one ConfigError line."""
    where = str(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise ConfigError("file not found", where=where) from None
    except OSError as err:
        raise ConfigError(f"cannot read the file: {err.strerror or err}", where=where) from None
    kind = _file_kind(st.st_mode)
    if kind is not None:
        raise ConfigError(f"is {kind}, not a map file (give a .yaml file)"
                          if kind != "not a regular file" else "is not a regular file",
                          where=where)
    if st.st_size > MAX_FILE_BYTES:
        raise ConfigError(f"the file has {st.st_size:,} bytes; at most {MAX_FILE_BYTES:,} are "
                          "read", where=where)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(f"cannot read the file: not UTF-8 text (byte {err.start})",
                          where=where) from None
    except OSError as err:
        raise ConfigError(f"cannot read the file: {err.strerror or err}", where=where) from None
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(f"the file has more than {MAX_FILE_BYTES:,} bytes", where=where)
    return read_yaml_text(text, where)


def read_model(path: Path, model: type[BaseModel], contents: str) -> Any:
    """A YAML mapping file validated as ``model``; ``contents`` says what the mapping holds
    (for the error when it is not one)."""
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"the file must be a YAML mapping with {contents}", where=str(path))
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise first_error(err).located(str(path)) from None


def read_yaml_text(text: str, where: str) -> Any:
    """YAML text (a file's, or a command-line value) within the limits above."""
    if len(text) > MAX_FILE_BYTES:
        raise ConfigError(f"the text has more than {MAX_FILE_BYTES:,} characters", where=where)
    try:
        return _load_text(text)
    except ConfigError as err:
        raise err.located(where) from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        at = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ConfigError(f"{at}YAML syntax error: {_shorten(problem)}", where=where) from None
    except (ValueError, OverflowError, RecursionError, MemoryError) as err:
        raise ConfigError(f"cannot read the YAML: {_shorten(str(err))}", where=where) from None


def _shorten(text: str, limit: int = 200) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def format_loc(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def first_error(err: ValidationError) -> ConfigError:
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
        msg = f"{e['msg'].replace('Input should be', 'must be')} (got {_clip(e['input'])})"
    elif e["type"] == "extra_forbidden":
        msg = "unknown key"
    return ConfigError(msg, where=format_loc(loc))


def _load_geometry_file(base: Path, rel: str, allow_outside: bool = False):
    """``environment.geometry`` (see :mod:`polyplan.geofile`)."""
    from .geofile import load_geometry

    return load_geometry(base, rel, allow_outside=allow_outside)


def _environment(spec: MapSpec, base: Path, allow_geometry_outside: bool = False) -> Environment:
    env_spec = spec.environment
    if env_spec.geometry is not None:
        geo = _load_geometry_file(base, env_spec.geometry, allow_geometry_outside)
        src = f"environment.geometry ({env_spec.geometry})"
        b = RingInput(f"{src} {geo.boundary.where}", geo.boundary.vertices)
        holes = [RingInput(f"{src} {h.where} ({h.name})", h.vertices, h.name) for h in geo.holes]
    else:
        b = RingInput("environment.boundary", np.array(env_spec.boundary, dtype=float))
        holes = []
        for i, h in enumerate(env_spec.holes):
            name = h.name or f"hole{i}"
            holes.append(RingInput(f"environment.holes[{i}] ({name})",
                                   np.array(h.vertices, dtype=float).reshape(-1, 2), name))
    env = build_environment(b, holes)
    r = spec.robot.radius
    if r > 0:
        from .geometry.robot import inflate

        goal = spec.objective.goal if spec.objective.kind == "stabilize" else None
        shrunk, original = inflate(env, r, keep=goal)
        env = dataclasses.replace(shrunk, original=original, radius=r)
    return env


def check_objective(spec: MapSpec, env: Environment) -> None:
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
                note = ("; with robot.radius, moves name vertices of the shrunk map "
                        "(decompose/cells.json)" if env.original is not None else "")
                raise GeometryError(f"no vertex at {fmt_point(mv.from_)} (nearest: "
                                    f"{fmt_point(near)}, {dist.min():.3g} away){note}",
                                    where=f"deformations[{i}] ({d.name}).move[{j}].from")
        if d.hole is not None and env.hole(d.hole) is None:
            names = ", ".join(h.name for h in env.holes) or "none: the map has no holes"
            if env.original is not None:
                names += "; with robot.radius, holes that grew into each other are named "\
                         "'a-b' and holes that grew into a wall are gone"
            raise GeometryError(f"no hole named '{d.hole}' (holes: {names})",
                                where=f"deformations[{i}] ({d.name}).hole")
    for i, s in enumerate(spec.simulation.starts):
        reason = env.locate(s)
        if reason:
            raise GeometryError(reason, where=f"simulation.starts[{i}]")


#: Largest distance of the map from the origin, relative to its size: beyond it the
#: coordinates keep too few digits for the cell-local tolerances.
MAX_OFFSET_RATIO = 1e5


def _check_extent(env: Environment) -> None:
    far = float(np.abs(env.boundary).max())
    if far > MAX_OFFSET_RATIO * env.scale:
        raise GeometryError(f"the map lies {far:.3g} from the origin but is only "
                            f"{env.scale:.3g} across; move it nearer the origin (at most "
                            f"{MAX_OFFSET_RATIO:g} times its size)", where="environment.boundary")


def check_design(spec: MapSpec, env: Environment) -> None:
    """What ``run`` would otherwise find only after writing files: the gains stabilize
    their transversal dynamics (FORMULATION 6), the user's cells are a valid partition,
    and a plan exists for the objective (a patrol cycle, a path to the goal from every
    cell). It runs the decompose and plan computations themselves (milliseconds), so it
    checks exactly what those stages check; it says nothing about LP feasibility."""
    from .geometry.decompose import decompose
    from .memo import once
    from .planning import make_plan
    from .poles import check_gains

    g = spec.gains
    gains = {"K_h": list(g.K_h), "K_V": list(g.K_V)}
    if spec.dynamics.order == 2:
        gains["K_vel"] = list(g.K_vel)
    check_gains(gains)
    cells = spec.decomposition.cells
    user = None if cells is None else [(f"decomposition.cells[{i}]", c) for i, c in enumerate(cells)]
    goal = spec.objective.goal if spec.objective.kind == "stabilize" else None
    dec = once(decompose, env, spec.decomposition.method, goal, user,  # the stages reuse them
               spec.decomposition.min_angle, spec.decomposition.max_cell_diameter)
    once(make_plan, dec, env, spec.objective)


def load_map(path: str | Path, *, allow_geometry_outside: bool = False) -> MapConfig:
    """Read, validate and clean a map file; raise :class:`ConfigError`/:class:`GeometryError`
    (one line, file and YAML path in the message) on any problem. ``environment.geometry``
    must lie in the map file's folder unless ``allow_geometry_outside``."""
    path = Path(path)
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError("the file must be a YAML mapping (keys such as environment, "
                          "objective, gains)", where=str(path))
    return map_from_data(data, path, allow_geometry_outside=allow_geometry_outside)


def map_from_data(data: Any, path: Path, *, base: Path | None = None,
                  allow_geometry_outside: bool = False) -> MapConfig:
    """Validate an already parsed map document; errors are located at ``path``, and
    ``environment.geometry`` is relative to ``base`` (default: ``path``'s folder)."""
    if not isinstance(data, dict):
        raise ConfigError("a map is a mapping (keys such as environment, objective, gains)",
                          where=str(path))
    try:
        spec = MapSpec.model_validate(data)
    except ValidationError as err:
        raise first_error(err).located(str(path)) from None
    try:
        env = _environment(spec, path.parent if base is None else base, allow_geometry_outside)
        _check_extent(env)
        check_objective(spec, env)
        check_design(spec, env)
    except PolyplanError as err:
        raise err.located(str(path)) from None
    name, note = spec.name, None
    if name is None:
        name = slugify(path.stem)
        if name != path.stem:
            note = (f"the map has no 'name:'; its artifact folder is '{name}' (the file name "
                    f"{_clip(path.stem)} made safe)")
    return MapConfig(path=path, name=name, spec=spec, environment=env, name_note=note)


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
            f"order {cfg.spec.dynamics.order}"
            + (f" (note: {cfg.name_note})" if cfg.name_note else ""))
