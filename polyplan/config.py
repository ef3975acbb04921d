"""Map files (YAML) -> a typed, validated :class:`MapConfig`.

The schema is a set of pydantic models with ``extra`` keys rejected (a typo must not be
ignored), built from pydantic's strict types (``true`` is not a number, NaN is refused);
the objective and the deformations are tagged unions, one model per kind. Every error
becomes one :class:`ConfigError` line that names the file and the YAML path, e.g.
``maps/office.yaml: objective.goal: point (120, 4) is outside the free space``; the
wording of pydantic's errors lives in one place, :func:`first_error`. Every YAML file
(map, pipeline, sweep, paper) and every ``--grid`` value goes through one loader,
:func:`load_model`. Geometric checks (valid rings, goal inside the free space, the patrol
hole exists) run here too, so a bad map is rejected before any stage writes anything.
See ``docs/map-format.md`` for every key.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import re
import stat
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, TypeVar, Union

import annotated_types
import numpy as np
import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    Strict,
    StrictBool,
    StrictInt,
    StrictStr,
    Tag,
    ValidationError,
    model_serializer,
    model_validator,
)
from pydantic.fields import FieldInfo
from pydantic_core import PydanticKnownError

from .errors import ConfigError, GeometryError, PolyplanError
from .geometry.polygon import Environment, RingInput, build_environment, fmt_point

# ----------------------------------------------------------------------- value types
#
# pydantic's strict types with constraints. Their messages are worded by first_error from
# the type declared at the error's path (``must be in (0, 1]`` comes from the bounds
# declared here), so a check and its message cannot disagree.


#: Largest magnitude of any number in a map file: beyond it the LPs and the geometry lose
#: every digit of precision (and no physical map needs it).
MAX_MAGNITUDE = 1e9


@dataclass(frozen=True)
class Unit:
    """The unit of a bounded number, for its message (``must be in [0, 60) degrees``)."""

    text: str


def _list_or_tuple(x: Any) -> Any:
    """A point or a list of numbers is a list (YAML) or a tuple (Python). Checked here
    because pydantic's strict tuple refuses lists and its lax one takes any iterable,
    e.g. a set (YAML ``!!set``, unordered); the message is first_error's."""
    if not isinstance(x, list | tuple):
        raise PydanticKnownError("tuple_type")
    return x


def _list(x: Any) -> list:
    """A list, not a tuple or a set (the lists of the pipeline file, pipeline.py)."""
    if not isinstance(x, list):
        raise PydanticKnownError("list_type")
    return x


#: A number (an integer or a float; ``true`` is not one), finite, within +-MAX_MAGNITUDE.
Number = Annotated[float, Strict(), Field(allow_inf_nan=False, ge=-MAX_MAGNITUDE,
                                          le=MAX_MAGNITUDE)]
Positive = Annotated[Number, Field(gt=0)]
NonNegative = Annotated[Number, Field(ge=0.0)]
Fraction = Annotated[Number, Field(gt=0, le=1)]
Angle = Annotated[Number, Field(ge=0, lt=60), Unit("degrees")]
Point = Annotated[tuple[Number, Number], BeforeValidator(_list_or_tuple)]
Numbers = Annotated[tuple[Number, ...], BeforeValidator(_list_or_tuple)]
Matrix = Annotated[tuple[Point, Point], BeforeValidator(_list_or_tuple)]
Str = StrictStr
Bool = StrictBool
#: An integer (``true`` is not 1, ``1.0`` is not an integer).
Int = StrictInt
Count = Annotated[StrictInt, Field(ge=0)]
def _orders(orders) -> str:
    return " or ".join(str(o) for o in sorted(orders))


def _known_order(x: int) -> int:
    """A ``dynamics.order`` with a robot model (``polyplan.models.MODELS``)."""
    from .models import chain_orders

    if x not in chain_orders():
        raise ValueError(f"must be {_orders(chain_orders())}, got {x}")
    return x


def _known_model(x: str) -> str:
    """A ``dynamics.model``: a registered robot model's name."""
    from .models import MODELS

    if x not in MODELS:
        close = difflib.get_close_matches(x, list(MODELS), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise ValueError(f"must be one of {', '.join(sorted(MODELS))}, got {_clip(x)}{hint}")
    return x


def _users(models) -> str:
    """The models of a key, as messages name them: ``order 1 or 2``, ``model unicycle``."""
    models = list(models)
    orders = [m.order for m in models if m.by_order]
    names = [m.key for m in models if not m.by_order]
    parts = ([f"order {_orders(orders)}"] if orders else []) + \
        ([f"model {' or '.join(names)}"] if names else [])
    return " or ".join(parts)


Order = Annotated[StrictInt, AfterValidator(_known_order)]
ModelName = Annotated[StrictStr, AfterValidator(_known_model)]


def List(item: Any) -> Any:  # noqa: N802 - a type
    """A list of ``item`` (a list: not a tuple, a set or a string)."""
    return Annotated[list[item], Strict()]


def Bounded(limit: int) -> Any:  # noqa: N802 - a type
    """A count of at most ``limit`` (a huge count is a run that never ends)."""
    return Annotated[StrictInt, Field(ge=0, le=limit)]


Seed = Bounded(2**63 - 1)
Points = List(Point)


def _auto_or_radius(x: Any) -> Any:
    """``auto`` or a number >= 0: the one value of two types, so one message names both
    (pydantic's would name each type's failure on its own). The number's own checks are
    the union's below."""
    if isinstance(x, str) and x != "auto":
        raise ValueError(f"expected 'auto' or a number >= 0, got {_clip(x)}")
    if isinstance(x, int | float) and not isinstance(x, bool) and -MAX_MAGNITUDE <= x < 0:
        raise ValueError(f"must be 'auto' or >= 0, got {_clip(x)}")
    return x


Radius = Annotated[
    Union[Annotated[Literal["auto"], Tag("auto")], Annotated[NonNegative, Tag("number")]],  # noqa: UP007
    Discriminator(lambda x: "auto" if isinstance(x, str) else "number"),
    BeforeValidator(_auto_or_radius)]


def _design_or_radius(x: Any) -> Any:
    """``design`` or a number >= 0 (``simulation.landmark_error``, ``velocity_error``): as
    :func:`_auto_or_radius`, with the word ``design``."""
    if isinstance(x, str) and x != "design":
        raise ValueError(f"expected 'design' or a number >= 0, got {_clip(x)}")
    if isinstance(x, int | float) and not isinstance(x, bool) and -MAX_MAGNITUDE <= x < 0:
        raise ValueError(f"must be 'design' or >= 0, got {_clip(x)}")
    return x


#: A simulated error radius: a number >= 0, or ``design`` (each cell's own design radius,
#: ``rho_design`` / ``delta_design`` of ``controllers.json``).
ErrorRadius = Annotated[
    Union[Annotated[Literal["design"], Tag("design")],  # noqa: UP007
          Annotated[NonNegative, Tag("number")]],
    Discriminator(lambda x: "design" if isinstance(x, str) else "number"),
    BeforeValidator(_design_or_radius)]


#: Longest echo of a user's value in a message (a huge value must not become a huge line).
ECHO_LIMIT = 60


def _clip(x: Any) -> str:
    """``repr(x)``, shortened to :data:`ECHO_LIMIT` characters, on one line."""
    try:
        text = repr(x)
    except Exception:  # noqa: BLE001 - e.g. an int too long to print
        text = f"<{type(x).__name__}>"
    return text if len(text) <= ECHO_LIMIT else text[:ECHO_LIMIT - 3] + "..."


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
    """Base of every section: frozen, unknown keys rejected with a did-you-mean hint.

    The keys are checked before the values (as a reader checks them), here rather than by
    pydantic's ``extra="forbid"`` (a safety net) because the message lists the allowed
    keys and, for a member of a tagged union, says which kind a key belongs to."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    #: what the value is, for the error when it is not a mapping
    shape: ClassVar[str] = "a mapping of keys to values"
    #: keys of the union's other members: key -> why it is wrong here
    elsewhere: ClassVar[dict[str, str]] = {}
    #: keys of ``elsewhere`` for which ``key: null`` means "not given" (as it does for an
    #: optional key): they are dropped
    null_elsewhere: ClassVar[frozenset[str]] = frozenset()
    #: required keys whose absence (or null) deserves more than "missing required key"
    needs: ClassVar[dict[str, str]] = {}

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            raise ValueError(f"expected {cls.shape}, got {_clip(data)}")
        fields = cls.model_fields
        allowed = [f.alias or n for n, f in fields.items()]
        by_name = cls.model_config.get("populate_by_name", False)
        dropped = []
        for key in data:
            if key in allowed or (by_name and key in fields):
                continue
            if key in cls.null_elsewhere and data[key] is None:
                dropped.append(key)
                continue
            if key in cls.elsewhere:
                raise ValueError(cls.elsewhere[key])
            raise _unknown_key(key, allowed)
        for key, why in cls.needs.items():
            if data.get(key) is None:
                raise ValueError(why)
        return {k: v for k, v in data.items() if k not in dropped} if dropped else data


def _unknown_key(key: Any, allowed: list[str]) -> ValueError:
    close = difflib.get_close_matches(str(key), allowed, n=1)
    hint = f"; did you mean '{close[0]}'?" if close else ""
    return ValueError(f"unknown key {_clip(key)} (allowed: {', '.join(allowed)}){hint}")


# -------------------------------------------------------------------------- sections


class HoleSpec(_Strict):
    name: Str | None = None
    vertices: Points


_OCCUPANCY_KEYS = ("simplify", "min_obstacle_area")


class EnvironmentSpec(_Strict):
    boundary: Points | None = None
    holes: List(HoleSpec) = []
    geometry: Str | None = None
    #: a ROS map_server YAML (occupancy grid), relative to the map file's folder
    occupancy: Str | None = None
    #: occupancy only: the simplification tolerance (map units; default one pixel)
    simplify: NonNegative | None = None
    #: occupancy only: holes of smaller area are sensor noise (default 4 pixels' area)
    min_obstacle_area: NonNegative | None = None

    @model_validator(mode="after")
    def _one_source(self) -> EnvironmentSpec:
        sources = [k for k in ("boundary", "geometry", "occupancy") if getattr(self, k) is not None]
        if len(sources) != 1:
            raise ValueError("give exactly one of 'boundary' (with optional 'holes'), "
                             "'geometry' or 'occupancy'"
                             + (f" (got {', '.join(sources)})" if sources else ""))
        for key in ("geometry", "occupancy"):
            if getattr(self, key) is not None and self.holes:
                raise ValueError(f"'holes' cannot be combined with '{key}' (the file holds them)")
        if self.occupancy is None:
            for key in _OCCUPANCY_KEYS:
                if getattr(self, key) is not None:
                    raise ValueError(f"'{key}' is only used with 'occupancy'")
        names = [h.name for h in self.holes if h.name is not None]
        for n in names:
            if not is_name(n):
                raise ValueError(f"hole name {_clip(n)} must be {NAME_RULE}")
        seen: set[str] = set()
        dup = {n for n in names if n in seen or seen.add(n)}  # linear: maps have 10,000s
        if dup:
            raise ValueError(f"hole names must be unique; repeated: {', '.join(sorted(dup))}")
        return self


def _negate(x: Any) -> Any:
    """map_server's ``negate``: 0 or 1 (``true`` / ``false`` too, as YAML writes them)."""
    if x not in (0, 1) or isinstance(x, float):
        raise ValueError(f"must be 0 or 1, got {_clip(x)}")
    return int(x)


Threshold = Annotated[Number, Field(ge=0, le=1)]
Pose = Annotated[tuple[Number, Number, Number], BeforeValidator(_list_or_tuple)]


class OccupancyFileSpec(_Strict):
    """A ROS ``map_server`` map YAML (``environment.occupancy``; ``polyplan/occupancy.py``)."""

    #: the image (PGM or PNG), relative to the YAML's folder
    image: Str
    #: map units per pixel
    resolution: Positive
    #: the pose [x, y, yaw] (yaw in radians, counter-clockwise) of the lower-left pixel
    origin: Pose
    negate: Annotated[Any, BeforeValidator(_negate)] = 0
    occupied_thresh: Threshold = 0.65
    free_thresh: Threshold = 0.196
    mode: Literal["trinary", "scale", "raw"] = "trinary"

    @model_validator(mode="after")
    def _thresholds(self) -> OccupancyFileSpec:
        if not self.free_thresh < self.occupied_thresh:
            raise _PathError(("free_thresh",), f"must be below occupied_thresh "
                             f"({self.occupied_thresh:g}), got {self.free_thresh:g}")
        return self


_PATROL_KEYS = ("around", "waypoints", "direction")


class StabilizeObjective(_Strict):
    """``kind: stabilize``: reach ``goal`` and stay there."""

    elsewhere = {k: f"'{k}' is only used with kind 'patrol'" for k in _PATROL_KEYS}
    null_elsewhere = frozenset(_PATROL_KEYS)
    needs = {"goal": "kind 'stabilize' needs 'goal: [x, y]'"}

    kind: Literal["stabilize"] = "stabilize"
    goal: Point
    #: FORMULATION 4e (the margin design): the radius of the goal region about the goal, in
    #: map units, or ``auto`` (half the goal's clearance to the walls)
    goal_radius: Literal["auto"] | Positive = "auto"


class PatrolObjective(_Strict):
    """``kind: patrol``: circle the hole ``around`` or visit ``waypoints`` in order."""

    elsewhere = {"goal": "'goal' is only used with kind 'stabilize'",
                 "goal_radius": "'goal_radius' is only used with kind 'stabilize'"}
    null_elsewhere = frozenset({"goal"})

    kind: Literal["patrol"] = "patrol"
    around: Str | None = None
    waypoints: Points | None = None
    direction: Literal["ccw", "cw"] | None = None

    @model_validator(mode="after")
    def _one_target(self) -> PatrolObjective:
        # one of two keys: a rule across keys, not a type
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


#: ``objective``: one model per ``kind``.
ObjectiveSpec = Annotated[StabilizeObjective | PatrolObjective, Field(discriminator="kind")]


class DynamicsSpec(_Strict):
    #: the robot model by name (``polyplan.models.MODELS``); without it, ``order`` selects
    #: an integrator chain
    model: ModelName | None = None
    order: Order = 1
    input_bound: Positive | None = 1.0
    velocity_bound: Positive | None = None
    #: unicycle: the look-ahead distance ``l`` of the controlled point ahead of the axle
    lookahead: Positive | None = None
    #: unicycle: the largest forward speed ``|v|``
    v_max: Positive | None = None
    #: unicycle: the largest turn rate ``|omega|``
    omega_max: Positive | None = None

    #: the keys a model reads or refuses (``Model.uses_bounds``)
    BOUNDS: ClassVar[tuple[str, ...]] = ("velocity_bound", "input_bound", "lookahead", "v_max",
                                         "omega_max")
    #: the keys written only when given (a map without them dumps as before they existed)
    OPTIONAL: ClassVar[tuple[str, ...]] = ("model", "lookahead", "v_max", "omega_max")

    @model_validator(mode="before")
    @classmethod
    def _named(cls, data: Any) -> Any:
        """A named model fixes the order; the keys it derives are refused when given (and
        filled in by :meth:`_by_model`)."""
        from .models import model_for

        if not isinstance(data, dict) or not isinstance(data.get("model"), str):
            return data
        try:
            model = model_for(data["model"])
        except ValueError:
            return data  # the field's own message
        if "order" in data and data["order"] != model.order:
            raise ValueError(f"'order' is {model.order} for model {model.key} (the order of "
                             f"its controlled point), got {_clip(data['order'])}")
        for key, why in model.derived_bounds.items():
            if key in data:
                raise ValueError(f"'{key}' is derived for model {model.key}, not given{why}")
        return {**data, "order": model.order,
                **{k: None for k in model.derived_bounds}}

    @property
    def robot(self):
        """The robot model (:mod:`polyplan.models`): ``model``, or the chain of ``order``."""
        from .models import model_for

        return model_for(self.model if self.model is not None else self.order)

    @model_validator(mode="after")
    def _by_model(self) -> DynamicsSpec:
        """The bounds the robot model needs, and no bound it does not read."""
        from .models import MODELS

        model = self.robot
        for bound in self.BOUNDS:
            if bound in model.derived_bounds:
                continue
            given = getattr(self, bound) is not None
            if bound in model.needs_bounds and not given:
                raise ValueError(f"{model.selector} needs '{bound}'{model.needs_bounds[bound]}")
            if bound not in model.uses_bounds and given:
                users = [m for m in MODELS.values() if bound in m.uses_bounds]
                raise ValueError(f"'{bound}' is only used with {_users(users)}")
        derived = model.derive_bounds({b: getattr(self, b) for b in self.BOUNDS})
        for key, value in derived.items():
            object.__setattr__(self, key, value)  # frozen: set once, while validating
        return self

    @model_serializer(mode="wrap")
    def _dump(self, handler):
        """The keys a map gave: the unicycle's keys only when set, a derived key never."""
        data = handler(self)
        for key in self.OPTIONAL:
            if data.get(key) is None:
                data.pop(key, None)
        for key in self.robot.derived_bounds:
            data.pop(key, None)
        return data


class GainsSpec(_Strict):
    K_h: Numbers
    K_V: Numbers
    K_vel: Numbers | None = None


class RobotSpec(_Strict):
    #: the robot is a disc of this radius: walls and obstacles grow by it (0: a point)
    radius: NonNegative = 0.0


class DecompositionSpec(_Strict):
    method: Literal["auto", "triangles", "cells"] = "auto"
    cells: List(Points) | None = None
    #: a cell with a smaller angle (degrees) makes the decomposition add points on the
    #: walls and triangulate again (sliver repair); 0 turns it off
    min_angle: Angle = 5.0
    #: cells with a longer diagonal are halved before synthesis (none by default)
    max_cell_diameter: Positive | None = None
    #: split the cells that are infeasible or not certified, and try again (refine stage)
    refine: Bool = True
    #: at most this many refinement rounds
    max_rounds: Bounded(50) = 8
    #: cells with a longest diagonal below this are not split (default: 1e-3 x map scale)
    min_cell_size: Positive | None = None
    #: no refinement round starts with this many cells or more
    max_cells: Bounded(10_000_000) = 100_000

    @model_validator(mode="after")
    def _cells(self) -> DecompositionSpec:
        if self.method == "cells" and not self.cells:
            raise ValueError("method 'cells' needs 'cells: [[[x, y], ...], ...]'")
        if self.method != "cells" and self.cells is not None:
            raise ValueError("'cells' is only used with method 'cells'")
        return self


class SimulationSpec(_Strict):
    #: ``[x, y]`` each (the unicycle: ``[x, y, th]``, the axle and the heading)
    starts: List(Numbers) = []
    random_starts: Bounded(10_000) = 0
    seed: Seed = 0
    start_velocity: Point = (0.0, 0.0)
    random_velocity: Bool = False
    time_limit: Positive | None = None
    arrival_tol: Positive | None = None
    laps: Bounded(1_000) = 5
    samples: Bounded(1_000_000) = 2000
    #: simulated landmark-measurement errors (FORMULATION 4d): ``||delta_j||_inf <= r``, map
    #: units, or ``design`` (each cell's ``rho_design``); 0: none (docs/simulation.md)
    landmark_error: ErrorRadius = 0.0
    #: simulated velocity (order 2: acceleration) errors ``||d||_inf <= d``, or ``design``
    velocity_error: ErrorRadius = 0.0
    #: ``constant`` (one draw per trajectory) or ``piecewise`` (redrawn at the events of a
    #: Poisson process of mean spacing ``error_dwell``)
    error_model: Literal["constant", "piecewise"] = "constant"
    #: piecewise errors: the mean time between redraws (default: time_limit / 50)
    error_dwell: Positive | None = None

    @model_validator(mode="after")
    def _samples(self) -> SimulationSpec:
        if self.samples < 10:
            raise ValueError("'samples' must be at least 10")
        if self.error_dwell is not None and self.error_model != "piecewise":
            raise _PathError(("simulation", "error_dwell"),
                             "is only used with error_model 'piecewise'")
        return self

    @property
    def with_errors(self) -> bool:
        """The map asks for simulated errors (a radius > 0, or ``design``)."""
        return self.landmark_error != 0 or self.velocity_error != 0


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

DESIGNS = ("margin", "paper", "handoff")
#: ``goal_radius: auto`` uses at most this fraction of the speed the input bound gives the
#: goal region's law at ``K_V`` (MapSpec.goal_radius_limit)
GOAL_SPEED_FRACTION = 0.5


class SynthesisSpec(_Strict):
    solver: Str = "highs"
    tiebreak_solver: Str = "qpoases"
    formulation: Literal["dual", "vertex"] = "dual"
    weights: WeightsSpec = WeightsSpec()
    #: FORMULATION 4d: ``margin`` (robust to landmark and velocity errors; the default for
    #: order 1; order 2, 4f: opt-in, on the handoff design's sets), ``handoff`` (5b:
    #: certified sets that hand off; the default for order 2) or ``paper`` (4a/4b as in
    #: the paper).
    design: Literal["margin", "paper", "handoff"] | None = None
    #: The design radius as a fraction of each cell's largest radius ``rho*`` (margin);
    #: handoff: the ECLF slack kept, as a fraction of each exit cell's best one.
    margin_fraction: Fraction = 0.5
    #: ``auto`` (``margin_fraction * rho*`` per cell) or an absolute radius in map units.
    landmark_error: Radius = "auto"
    #: ``auto`` (``margin_fraction * delta*`` per cell) or an absolute speed; default 0.
    velocity_error: Radius = 0.0

    def design_for(self, model: str | int) -> str:
        """The design of the map's cells: the one it names, or its robot model's default
        (``model``: the model's name, or the order of an integrator chain)."""
        from .models import model_for

        return self.design or model_for(model).default_design

    @model_validator(mode="after")
    def _plugins(self) -> SynthesisSpec:
        # an allow-list, not a type: the message lists the supported plugins
        for key, allowed in _SOLVERS.items():
            name = getattr(self, key)
            if name not in allowed:
                raise _PathError(("synthesis", key), f"unsupported solver {_clip(name)} "
                                 f"(polyplan supports: {', '.join(allowed)})")
        return self


class MoveSpec(_Strict):
    shape = "{from: [x, y], to: [x, y]}"
    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)

    from_: Point = Field(alias="from")
    to: Point


# ------------------------------------------------------------------- deformations
#
# One model per kind (FORMULATION 8). A deformation has no kind key: its kind is the one
# key of _DEFORM_KINDS it gives, which the discriminator of DeformationSpec finds.

_DEFORM_KINDS = ("move", "hole", "stretch", "affine", "jitter")
_HOLE_OPS = ("scale", "rotate_deg", "translate")


class _Deformation(_Strict):
    """What every kind has: a safe ``name`` (it names figures), and the kind's checks."""

    kind: ClassVar[str]
    elsewhere = {**{k: "give exactly one of " + ", ".join(_DEFORM_KINDS) for k in _DEFORM_KINDS},
                 **{k: f"'{k}' is only used with 'hole'" for k in _HOLE_OPS},
                 "offset": "'offset' is only used with 'affine'",
                 "seed": "'seed' is only used with 'jitter'",
                 "samples": "'samples' is only used with 'jitter'",
                 "steps": "'steps' does not apply to 'jitter' (it already sweeps the radius)"}
    null_elsewhere = frozenset({*_DEFORM_KINDS, *_HOLE_OPS, "offset"})

    name: Str

    @model_validator(mode="after")
    def _checks(self) -> _Deformation:
        if not is_name(self.name):  # a rule with its own message (it names the rule)
            raise ValueError(f"name {_clip(self.name)} must be {NAME_RULE}")
        self._check_kind()
        if getattr(self, "steps", 1) < 1:
            raise ValueError("'steps' must be at least 1")
        return self

    def _check_kind(self) -> None:
        """The kind's rules across its keys (none by default)."""


#: ``steps: N`` turns a deformation (not jitter) into a sweep of N (at most 1,000)
Steps = Bounded(1_000)


class MoveDeformation(_Deformation):
    kind = "move"
    move: List(MoveSpec)
    steps: Steps = 1


class HoleDeformation(_Deformation):
    kind = "hole"
    hole: Str
    scale: Positive | None = None
    rotate_deg: Number | None = None
    translate: Point | None = None
    steps: Steps = 1

    def _check_kind(self) -> None:
        if sum(getattr(self, k) is not None for k in _HOLE_OPS) != 1:
            raise ValueError("'hole' needs exactly one of scale, rotate_deg, translate")


class StretchDeformation(_Deformation):
    kind = "stretch"
    stretch: Point
    steps: Steps = 1


class AffineDeformation(_Deformation):
    kind = "affine"
    affine: Matrix
    offset: Point | None = None
    steps: Steps = 1

    def _check_kind(self) -> None:
        if abs(np.linalg.det(np.array(self.affine))) < 1e-12:
            raise ValueError("the affine matrix is singular")


class JitterDeformation(_Deformation):
    kind = "jitter"
    jitter: Positive
    seed: Seed = 0
    samples: Bounded(10_000) = 100


_DEFORMATIONS = (MoveDeformation, HoleDeformation, StretchDeformation, AffineDeformation,
                 JitterDeformation)


def _deformation_kind(data: Any) -> str | None:
    """The kind of a deformation: the one kind key it gives (None: not exactly one)."""
    if isinstance(data, _Deformation):
        return data.kind
    if not isinstance(data, dict):
        return None
    kinds = [k for k in _DEFORM_KINDS if data.get(k) is not None]
    return kinds[0] if len(kinds) == 1 else None


#: One entry of ``deformations``: one model per kind (worded by first_error when the
#: kind is not exactly one).
DeformationSpec = Annotated[
    Union[tuple(Annotated[m, Tag(m.kind)] for m in _DEFORMATIONS)],  # noqa: UP007
    Discriminator(_deformation_kind, custom_error_type="deformation_kind",
                  custom_error_message="give exactly one of " + ", ".join(_DEFORM_KINDS))]


class FiguresSpec(_Strict):
    """``figures``: the file formats of every figure and the resolution of raster ones."""

    format: List(Literal["png", "svg", "pdf"]) = ["png"]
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
    deformations: List(DeformationSpec) = []
    figures: FiguresSpec = FiguresSpec()

    @property
    def goal_region(self) -> float | str | None:
        """The goal region's radius (``auto`` or a length) when the map has one (FORMULATION
        4e: a stabilization objective with the margin design), else None (the goal is a
        vertex of the cells around it)."""
        if self.objective.kind != "stabilize":
            return None
        if self.synthesis.design_for(self.dynamics.robot.key) != "margin":
            return None
        if self.dynamics.robot.hands_off:  # order 2 (4f): no goal region yet
            return None
        return self.objective.goal_radius

    @property
    def goal_radius_limit(self) -> float | None:
        """The largest goal region the gains can drive (FORMULATION 4e): its law
        ``u = (1^T k) (g - x)`` with ``1^T k >= K_V`` needs speed ``K_V r`` at its corners, so
        ``r`` must stay below ``input_bound / K_V``; ``auto`` takes at most half of that
        (the other half is room for errors). None without a goal region."""
        if self.goal_region is None or self.dynamics.input_bound is None:
            return None
        return GOAL_SPEED_FRACTION * float(self.dynamics.input_bound) / float(self.gains.K_V[0])

    @model_validator(mode="after")
    def _gain_lengths(self) -> MapSpec:
        """What the order's robot model needs from the map (``polyplan.models``): each gain
        with its number of values and no other, start velocities only for a model with a
        velocity (inside its velocity set), and one of its designs."""
        from .models import MODELS

        model = self.dynamics.robot
        who = model.selector
        for key in GainsSpec.model_fields:
            value, n = getattr(self.gains, key), model.gain_lengths.get(key)
            if n is None:
                if value is not None:
                    users = [m for m in MODELS.values() if key in m.gain_lengths]
                    raise _PathError(("gains", key), f"is only used with dynamics.{_users(users)}")
            elif value is None:
                raise _PathError(("gains", key), f"missing ({who} needs {n} value(s))")
            elif len(value) != n:
                raise _PathError(("gains", key),
                                 f"{who} needs {n} value(s), got {len(value)}")
        sim = self.simulation
        if model.velocity is None and (sim.random_velocity or any(sim.start_velocity)):
            users = [m for m in MODELS.values() if m.velocity is not None]
            raise _PathError(("simulation",), "'start_velocity' and 'random_velocity' are only "
                             f"used with dynamics.{_users(users)}")
        if model.velocity is not None and \
                max(abs(v) for v in sim.start_velocity) > self.dynamics.velocity_bound:
            raise _PathError(("simulation", "start_velocity"),
                             f"{list(sim.start_velocity)} is outside the velocity set "
                             f"|v_i| <= {self.dynamics.velocity_bound}")
        values = model.start_values
        if model.has_body and self.deformations:
            raise _PathError(("deformations",), f"deformations are not supported with "
                             f"{who} (its starts carry a heading, its body a radius)")
        for i, start in enumerate(sim.starts):
            if len(start) != len(values):
                raise _PathError(("simulation", "starts", i),
                                 f"a start of the {model.name} is [{', '.join(values)}], got "
                                 f"{len(start)} value(s)")
        syn = self.synthesis
        design = syn.design_for(model.key)
        if design not in model.designs:
            users = [m for m in MODELS.values() if design in m.designs]
            others = "".join(f" or '{d}'" for d in model.designs if d != model.default_design)
            raise _PathError(("synthesis", "design"), f"the {design} design is for dynamics."
                             f"{_users(users)}; {who} uses '{model.default_design}' "
                             f"(the default){others}")
        if design != "margin" and self.objective.kind == "stabilize" \
                and self.objective.goal_radius != "auto":
            raise _PathError(("objective", "goal_radius"), "is only used with design 'margin' "
                             "(a goal region, FORMULATION 4e); the " + design + " design keeps "
                             "the goal as a vertex of the cells around it: remove goal_radius "
                             "or use design 'margin'")
        if design == "margin" and model.hands_off and self.objective.kind == "stabilize" \
                and self.objective.goal_radius != "auto":
            raise _PathError(("objective", "goal_radius"), f"is not used with {who}: its "
                             "margin design keeps the goal as a vertex of the cells around it "
                             "(FORMULATION 4f; no goal region for order 2): remove goal_radius")
        limit = self.goal_radius_limit
        if limit is not None and self.objective.goal_radius != "auto" \
                and not self.objective.goal_radius < limit / GOAL_SPEED_FRACTION:
            r, c, u = self.objective.goal_radius, self.gains.K_V[0], self.dynamics.input_bound
            raise _PathError(("objective", "goal_radius"),
                             f"{r:g} is too large for the gains: the goal region's law needs "
                             f"speed K_V x goal_radius = {c * r:g} at its corners, and the input "
                             f"bound is {u:g}; use at most {limit:g} (half of input bound / "
                             "K_V, room for errors), or 'auto'")
        if design in ("paper", "handoff"):
            keys = ("landmark_error", "velocity_error") + (
                ("margin_fraction",) if design == "paper" else ())
            given = [k for k in keys
                     if getattr(syn, k) != SynthesisSpec.model_fields[k].default]
            if given:
                raise _PathError(("synthesis", given[0]), "is only used with design 'margin'")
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
    def objective(self) -> StabilizeObjective | PatrolObjective:
        return self.spec.objective

    def with_synthesis(self, **changes) -> MapConfig:
        """A copy with some ``synthesis`` options replaced (CLI overrides); ``None`` values
        are ignored. The result goes through validation again."""
        changes = {k: v for k, v in changes.items() if v is not None}
        if not changes:
            return self
        data = self.spec.model_dump(mode="json")
        data["synthesis"].update(changes)
        spec = load_model(MapSpec, "command line", data=data)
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


#: A plain decimal number, the most common value of a map (``-12.5``): the YAML 1.1 float
#: resolver, tried first for a leading digit or ``-``, takes it, and PyYAML's float
#: constructor returns ``float(value)`` for it (``-1 * float('12.5')`` is
#: ``float('-12.5')``). Tested against PyYAML's own loader in ``tests/test_yaml_loader.py``.
_is_decimal = re.compile(r"-?[0-9]+\.[0-9]+").fullmatch
_ScalarNode = yaml.ScalarNode


class _Limits:
    """The checks done while constructing (shared by both loaders); and a short way for
    plain decimal numbers through the resolver and the float constructor (tens of
    thousands in a large map)."""

    def resolve(self, kind, value, implicit):
        if kind is _ScalarNode and implicit[0] and _is_decimal(value):
            return _FLOAT_TAG
        return super().resolve(kind, value, implicit)

    def construct_yaml_float(self, node):
        if isinstance(node, _ScalarNode) and _is_decimal(node.value):
            return float(node.value)
        return super().construct_yaml_float(node)

    def construct_yaml_seq(self, node):
        # a list of plain decimals (a point: tens of thousands in a large map) at once: the
        # floats construct_yaml_float gives them, without a construct_object call each
        items = node.value
        if items and all(type(v) is _ScalarNode and v.tag == _FLOAT_TAG and _is_decimal(v.value)
                         for v in items):
            return [float(v.value) for v in items]
        return super().construct_yaml_seq(node)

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


class _TooDeep(Exception):
    """The libyaml composer reached a node deeper than :data:`MAX_DEPTH` (and stopped)."""


if _CSafeLoader is not None:
    class _FastLoader(_Limits, _CSafeLoader):
        """The same loader on libyaml's parser (about 4x faster on a 3,000-hole map): the
        constructors and checks are :class:`_Limits`. libyaml composes in C, recursively:
        it calls ``descend_resolver`` before every node but an alias, which counts the
        depth and stops the composition past :data:`MAX_DEPTH` (:class:`_TooDeep`), so a
        deep file cannot exhaust the stack; :func:`_load_text` then words the error."""

        def __init__(self, stream):
            super().__init__(stream)
            self._depth = 0
            self.deepest = 0  # the deepest node composed (aliases not counted)

        def descend_resolver(self, parent, index):
            depth = self._depth = self._depth + 1
            if depth > self.deepest:
                self.deepest = depth
                if depth > MAX_DEPTH:
                    raise _TooDeep
            if self.yaml_path_resolvers:  # (none are added: PyYAML's would do nothing)
                super().descend_resolver(parent, index)

        def ascend_resolver(self):
            self._depth -= 1
            if self.yaml_path_resolvers:
                super().ascend_resolver()
else:  # pragma: no cover - PyYAML without libyaml
    _FastLoader = None

#: YAML 1.2 floats without a dot (1e308, -2E-5); PyYAML (YAML 1.1) reads them as strings
_FLOAT_12 = re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$")

for _loader in (_UniqueKeyLoader, _FastLoader):
    if _loader is None:
        continue
    _loader.add_constructor("tag:yaml.org,2002:int", _loader.construct_yaml_int)
    _loader.add_constructor(_FLOAT_TAG, _loader.construct_yaml_float)
    _loader.add_constructor("tag:yaml.org,2002:str", _loader.construct_yaml_str)
    _loader.add_constructor("tag:yaml.org,2002:seq", _loader.construct_yaml_seq)
    _loader.add_implicit_resolver(_FLOAT_TAG, _FLOAT_12, list("-+0123456789"))


class YamlDumper(yaml.SafeDumper):
    """PyYAML's safe dumper, told that polyplan reads ``1e-3`` as a float: it quotes a string
    such as ``"0E-1"`` (PyYAML's own dumper writes it plain, and polyplan would read the
    number 0.0), so that what it writes, :func:`load_model` reads back the same."""


YamlDumper.add_implicit_resolver(_FLOAT_TAG, _FLOAT_12, list("-+0123456789"))


def dump_yaml(data: Any, **options) -> str:
    """YAML text of ``data`` that polyplan reads back as ``data`` (:class:`YamlDumper`;
    ``options`` as for ``yaml.dump``)."""
    return yaml.dump(data, Dumper=YamlDumper, **options)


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
    that the message is worded as it always was.

    One pass when no node is nested as deep as :data:`MAX_DEPTH` (then no alias is deeper
    either: its collection would be): composed with the depth counted, then constructed.
    Otherwise (rare) the depth is checked on the event stream first (:func:`_check_depth`,
    which words the error) and the text read again, as before."""
    if _FastLoader is not None and "\t" not in text:  # libyaml accepts tabs PyYAML refuses
        try:
            loader = _FastLoader(text)
            try:
                node = loader.get_single_node()  # stops past MAX_DEPTH (_TooDeep)
                if loader.deepest < MAX_DEPTH:
                    return None if node is None else loader.construct_document(node)
            except _TooDeep:
                pass
            finally:
                loader.dispose()
            _check_depth(text)  # deep: word the error, or read the text again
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
                # a scalar counts 1 and contains nothing (no alias can loop through it):
                # the points' coordinates are not walked one call each
                n += 1 if type(v) is yaml.ScalarNode else size(v, (*loc, i))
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


_M = TypeVar("_M", bound=BaseModel)
_NO_DATA: Any = object()


def load_model(model: type[_M] | None, where: str | None = None, *, path: Path | None = None,
               text: str | None = None, data: Any = _NO_DATA,
               not_mapping: str | None = None) -> _M | Any:
    """The one way from YAML to a validated model: for map, pipeline, sweep and paper files,
    ``--grid`` values, and maps given as data (the API) or rewritten (a command line, a
    sweep point, a paper experiment).

    The document is a file (``path``), YAML ``text`` (a command-line value) or ``data``
    already parsed; files and text are read within the limits above. It is validated as
    ``model`` (``None``: the YAML value is returned as it is). Every problem is one
    :class:`ConfigError` line located at ``where`` (default: the file), ``not_mapping``
    the message when the document is not a mapping."""
    if (path is not None) + (text is not None) + (data is not _NO_DATA) != 1:
        raise TypeError("load_model takes exactly one of path, text and data")
    if path is not None:
        where = where or str(path)
        data = read_yaml(path)
    elif text is not None:
        data = read_yaml_text(text, where or "<text>")
    where = where or "<data>"
    if model is None:
        return data
    if not isinstance(data, dict):
        raise ConfigError(not_mapping or ("the file must be a YAML mapping" if path is not None
                                          else "expected a mapping of keys to values"),
                          where=where)
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise first_error(err, model).located(where) from None


def read_model(path: Path, model: type[_M], contents: str) -> _M:
    """A YAML mapping file validated as ``model``; ``contents`` says what the mapping holds
    (for the error when it is not one)."""
    return load_model(model, path=path, not_mapping=f"the file must be a YAML mapping with "
                      f"{contents}")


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
        raise ConfigError(f"{at}YAML syntax error: {_shorten(problem)}"
                          f"{_tab_hint(text, mark, problem)}", where=where) from None
    except (ValueError, OverflowError, RecursionError, MemoryError) as err:
        raise ConfigError(f"cannot read the YAML: {_shorten(str(err))}", where=where) from None


def _tab_hint(text: str, mark, problem: str) -> str:
    """The hint for a YAML error that a tab in the indentation causes (YAML indents with
    spaces only; the parser's own message does not say so), naming the tab's line."""
    upto = mark.line + 1 if mark is not None else None
    for i, line in enumerate(text.splitlines()[:upto], start=1):
        indent = line[:len(line) - len(line.lstrip(" \t"))]
        if "\t" in indent:
            return f" (line {i} is indented with a tab: indent with spaces, YAML allows no tabs)"
    if "\\t" in problem or "tab" in problem:
        return " (a tab: use spaces, YAML allows no tabs there)"
    return ""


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


# ------------------------------------------------------------------- the messages
#
# pydantic's errors, worded for a map's author. The wording comes from the type declared at
# the error's path (found by _resolve), so that a point says "a point is [x, y]" and a
# bounded number names its bounds, and the path is the one the author wrote: without the
# tags of tagged unions, and a point (a tuple of numbers) is one value.


def _strip(tp: Any, meta: list) -> Any:
    """``tp`` without ``Annotated`` (its metadata goes to ``meta``) and ``| None``."""
    while True:
        if typing.get_origin(tp) is Annotated:
            base, *extra = typing.get_args(tp)
            for m in extra:
                meta.extend(m.metadata if isinstance(m, FieldInfo) else [m])
            tp = base
        elif typing.get_origin(tp) in (Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(args) != 1:
                return tp
            tp = args[0]
        else:
            return tp


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _members(union: Any) -> dict[str, Any]:
    """A tagged union's members by tag (a ``Tag``, or the member's ``kind`` literal)."""
    out = {}
    for member in typing.get_args(union):
        meta: list = []
        tp = _strip(member, meta)
        tags = [m.tag for m in meta if isinstance(m, Tag)]
        if not tags and _is_model(tp) and "kind" in tp.model_fields:
            tags = list(typing.get_args(tp.model_fields["kind"].annotation))
        out.update(dict.fromkeys(tags, member))
    return out


def _is_numbers(tp: Any) -> bool:
    """A tuple of numbers: a point or a list of numbers (one value in a message)."""
    return typing.get_origin(tp) is tuple and all(
        a is Ellipsis or _strip(a, []) is float for a in typing.get_args(tp))


def _resolve(model: type[BaseModel], loc: tuple) -> tuple[tuple, Any, list, Any]:
    """(the path shown for ``loc``, the type declared there, its metadata, the tuple of
    numbers that holds it or None); the type is None when ``loc`` leaves the schema."""
    shown: list = []
    tp: Any = model
    meta: list = []
    within = None
    for i, part in enumerate(loc):
        meta = []
        tp = _strip(tp, meta)
        origin = typing.get_origin(tp)
        if origin in (Union, types.UnionType):  # a tagged union: the part is a tag
            tp = _members(tp).get(part)
        elif _is_model(tp):
            field = tp.model_fields.get(part) or next(
                (f for f in tp.model_fields.values() if f.alias == part), None)
            tp = None if field is None else field.rebuild_annotation()
            shown.append(part)
        elif origin is tuple and isinstance(part, int):
            args = typing.get_args(tp)
            if _is_numbers(tp):
                within = within or tp
            elif within is None:
                shown.append(part)
            tp = args[0] if args[-1] is Ellipsis else (args[part] if part < len(args) else None)
        elif origin in (list, dict):
            shown.append(part)
            tp = typing.get_args(tp)[-1]
        else:
            tp = None
        if tp is None:
            return (*shown, *loc[i + 1:]), None, [], within
    meta = []
    return tuple(shown), _strip(tp, meta), meta, within


def _or(words: list[str]) -> str:
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " or " + words[-1]


def _tuple_words(tp: Any) -> str:
    args = typing.get_args(tp)
    if args and args[-1] is Ellipsis:
        return "expected a list of numbers"
    if _is_numbers(tp):
        return "a pose is [x, y, yaw]" if len(args) == 3 else "a point is [x, y]"
    return "a matrix is [[a, b], [c, d]]"


_MAGNITUDE_BOUNDS = (-MAX_MAGNITUDE, MAX_MAGNITUDE)


def _bounds_words(tp: Any, meta: list, x: Any) -> str:
    """``must be ...`` from the bounds declared for a number or a count."""
    if tp is float and isinstance(x, int | float) and abs(x) > MAX_MAGNITUDE:
        return f"{_clip(x)} is too large: numbers must lie within +-{MAX_MAGNITUDE:g}"
    lo = next((m for m in meta if isinstance(m, annotated_types.Gt | annotated_types.Ge)
               and getattr(m, "ge", None) not in _MAGNITUDE_BOUNDS), None)
    hi = next((m for m in meta if isinstance(m, annotated_types.Lt | annotated_types.Le)
               and getattr(m, "le", None) not in _MAGNITUDE_BOUNDS), None)
    low = None if lo is None else getattr(lo, "gt", getattr(lo, "ge", None))
    high = None if hi is None else getattr(hi, "lt", getattr(hi, "le", None))
    unit = next((f" {m.text}" for m in meta if isinstance(m, Unit)), "")
    if tp is int:  # integers: [low, high] (Ge and Le)
        if low is not None and high is not None and low > 0:
            words = f"{low} or {high}" if high == low + 1 else f"an integer from {low:,} to {high:,}"
        elif low is not None and x < low:
            words = "0 or more" if low == 0 else f"at least {low:,}"
        else:
            words = f"at most {high:,}"
    elif lo is not None and hi is not None:
        words = (f"in {'(' if isinstance(lo, annotated_types.Gt) else '['}{low:g}, {high:g}"
                 f"{']' if isinstance(hi, annotated_types.Le) else ')'}")
    elif lo is not None:
        strict = isinstance(lo, annotated_types.Gt)
        words = "positive" if strict and low == 0 else f"{'>' if strict else '>='} {low:g}"
    else:
        words = f"{'<' if isinstance(hi, annotated_types.Lt) else '<='} {high:g}"
    return f"must be {words}{unit}, got {_clip(x)}"


_TYPE_WORDS = {
    "float_type": "expected a number",
    "finite_number": "expected a finite number",
    "int_type": "expected an integer",
    "bool_type": "expected true or false",
    "string_type": "expected a string",
    "list_type": "expected a list",
    "model_type": "expected a mapping of keys to values",
    "model_attributes_type": "expected a mapping of keys to values",
    "dict_type": "expected a mapping of keys to values",
}
_BOUND_ERRORS = ("greater_than", "greater_than_equal", "less_than", "less_than_equal")
_TUPLE_ERRORS = ("tuple_type", "too_long", "too_short")


def first_error(err: ValidationError, model: type[BaseModel] | None = None) -> ConfigError:
    """The first of pydantic's errors as one line that names the YAML path and what is
    wrong (``model``: the model validated, whose declared types word the message)."""
    errors = err.errors(include_url=False)
    e = errors[0]
    ctx = e.get("ctx") or {}
    cause = ctx.get("error")
    if isinstance(cause, _PathError):
        return ConfigError(str(cause), where=format_loc(cause.loc))
    resolve = (lambda loc: _resolve(model, tuple(loc))) if model is not None else (
        lambda loc: (tuple(loc), None, [], None))
    shown, tp, meta, within = resolve(e["loc"])
    if within is not None:  # a point's length before its numbers (as a reader checks)
        for other in errors[1:]:
            if other["type"] in ("missing", "too_long", "too_short") and \
                    resolve(other["loc"])[0] == shown:
                e = other
                shown, tp, meta, within = resolve(e["loc"])
                break
    kind, x = e["type"], e["input"]
    if cause is not None:  # a ValueError of a validator: its message is the line
        msg = str(cause)
    elif kind in ("union_tag_invalid", "union_tag_not_found", "deformation_kind"):
        return _union_error(e, shown, tp)
    elif kind == "missing" and within is None:
        msg = "missing required key"
    elif kind in (*_TUPLE_ERRORS, "missing") and (within or tp) is not None:
        msg = f"{_tuple_words(within or tp)}, got {_clip(x)}"
    elif kind == "float_type" and isinstance(x, int) and not isinstance(x, bool):
        msg = f"the number {_clip(x)} is too large"  # beyond a float
    elif kind in _BOUND_ERRORS and tp is not None:
        msg = _bounds_words(tp, meta, x)
    elif kind in _TYPE_WORDS:
        msg = f"{_TYPE_WORDS[kind]}, got {_clip(x)}"
    elif kind == "literal_error":
        msg = f"{e['msg'].replace('Input should be', 'must be')} (got {_clip(x)})"
    elif kind == "extra_forbidden":
        msg = "unknown key"
    else:
        msg = e["msg"]
    return ConfigError(msg, where=format_loc(shown))


def _union_error(e: dict, shown: tuple, union: Any) -> ConfigError:
    """A tagged union's value whose kind is missing or unknown."""
    x = e["input"]
    where = format_loc(shown)
    if not isinstance(x, dict):
        return ConfigError(f"expected a mapping of keys to values, got {_clip(x)}", where=where)
    allowed: dict[str, None] = {}  # every member's keys, in order
    for member in (_members(union).values() if union is not None else ()):
        tp = _strip(member, [])
        if _is_model(tp):
            allowed.update(dict.fromkeys(f.alias or n for n, f in tp.model_fields.items()))
    unknown = [k for k in x if k not in allowed]
    if allowed and unknown:  # keys first, as in a section (_Strict._known_keys)
        return ConfigError(str(_unknown_key(unknown[0], list(allowed))), where=where)
    if e["type"] == "deformation_kind":
        kinds = [k for k in _DEFORM_KINDS if x.get(k) is not None]
        return ConfigError(f"{e['msg']} (got {', '.join(kinds) or 'none'})", where=where)
    key = str((e.get("ctx") or {}).get("discriminator", "'kind'")).strip("'")
    where = format_loc((*shown, key))
    if key not in x:
        return ConfigError("missing required key", where=where)
    tags = [repr(t) for t in _members(union)] if union is not None else []
    return ConfigError(f"must be {_or(tags) if tags else 'a known kind'} (got "
                       f"{_clip(x[key])})", where=where)


def _load_geometry_file(base: Path, rel: str, allow_outside: bool = False):
    """``environment.geometry`` (see :mod:`polyplan.geofile`)."""
    from .geofile import load_geometry

    return load_geometry(base, rel, allow_outside=allow_outside)


def _keep_point(spec: MapSpec):
    """The point whose free component an occupancy map keeps: the goal, or the first
    patrol waypoint (``None``: the largest component)."""
    obj = spec.objective
    if obj.kind == "stabilize":
        return obj.goal
    return obj.waypoints[0] if obj.waypoints else None


def _occupancy(spec: MapSpec, base: Path, allow_outside: bool):
    """``environment.occupancy``: the map_server YAML and its image -> the kept free
    component as rings, its notes and the grid's backdrop (see :mod:`polyplan.occupancy`)."""
    from . import occupancy
    from .geofile import resolve

    env_spec = spec.environment
    rel = env_spec.occupancy
    where = "environment.occupancy"
    try:
        import rasterio.features  # noqa: F401
    except ImportError:
        raise ConfigError("reading occupancy grids needs the rasterio package (pip install "
                          "'polyplan[occupancy]')", where=where) from None
    yaml_path = resolve(base, rel, allow_outside=allow_outside, where=where,
                        suffixes=(".yaml", ".yml"), what="an occupancy map")
    meta_where = f"{where} ({rel})"
    meta = load_model(OccupancyFileSpec, meta_where, path=yaml_path,
                      not_mapping="a map_server YAML is a mapping with keys image, resolution, "
                                  "origin, ...")
    image = resolve(yaml_path.parent, meta.image, allow_outside=allow_outside,
                    where=f"{meta_where}: image", suffixes=occupancy.IMAGE_SUFFIXES,
                    what="an occupancy image", max_bytes=occupancy.MAX_IMAGE_BYTES)
    try:
        grid = occupancy.read_grid(meta, image)
    except ConfigError as err:
        raise err.located(meta_where) from None
    obj = spec.objective
    if obj.kind == "stabilize":
        occupancy.check_point(grid, obj.goal, "objective.goal")
    for i, w in enumerate(obj.waypoints or [] if obj.kind == "patrol" else []):
        occupancy.check_point(grid, w, f"objective.waypoints[{i}]")
    for i, s in enumerate(spec.simulation.starts):
        occupancy.check_point(grid, s, f"simulation.starts[{i}]")
    res = meta.resolution
    tol = res if env_spec.simplify is None else env_spec.simplify
    min_hole = 4 * res * res if env_spec.min_obstacle_area is None else env_spec.min_obstacle_area
    free = occupancy.free_space(grid, simplify=tol, min_obstacle_area=min_hole,
                                keep=_keep_point(spec), min_area=25 * res * res)
    poly = free.polygon
    b = RingInput(f"{where} ({rel}) free space", np.asarray(poly.exterior.coords))
    holes = [RingInput(f"{where} ({rel}) obstacle {i}", np.asarray(r.coords), f"hole{i}")
             for i, r in enumerate(poly.interiors)]
    return b, holes, free.notes, grid.backdrop()


def _environment(spec: MapSpec, base: Path, allow_geometry_outside: bool = False) -> Environment:
    env_spec = spec.environment
    notes: list[str] = []
    backdrop = None
    if env_spec.occupancy is not None:
        b, holes, occ_notes, backdrop = _occupancy(spec, base, allow_geometry_outside)
        notes.extend(occ_notes)
    elif env_spec.geometry is not None:
        geo = _load_geometry_file(base, env_spec.geometry, allow_geometry_outside)
        src = f"environment.geometry ({env_spec.geometry})"
        b = RingInput(f"{src}: {geo.boundary.where}", geo.boundary.vertices)
        holes = [RingInput(f"{src}: {h.where}", h.vertices, h.name) for h in geo.holes]
    else:
        b = RingInput("environment.boundary", np.array(env_spec.boundary, dtype=float))
        holes = []
        for i, h in enumerate(env_spec.holes):
            name = h.name or f"hole{i}"
            holes.append(RingInput(f"environment.holes[{i}] ({name})",
                                   np.array(h.vertices, dtype=float).reshape(-1, 2), name))
    env = build_environment(b, holes)
    # the controlled point's free space: the unicycle's look-ahead point p is
    # dynamics.lookahead ahead of the axle, so its walls are robot.radius + lookahead away
    extra = spec.dynamics.robot.erosion(spec.dynamics)
    r = spec.robot.radius + extra
    if r > 0:
        from .geometry.robot import inflate

        what = "robot.radius" if extra == 0 else "robot.radius + dynamics.lookahead"
        goal = spec.objective.goal if spec.objective.kind == "stabilize" else None
        if goal is None and env_spec.occupancy is not None:
            goal = _keep_point(spec)
        # the part that holds the goal is taken after the erosion (a gap narrower than
        # the robot does not connect it to anything)
        shrunk, original = inflate(env, r, keep=goal, notes=notes, what=what)
        env = dataclasses.replace(shrunk, original=original, radius=r, eroded_by=what)
    if notes or backdrop is not None:
        env = dataclasses.replace(env, notes=tuple(notes), backdrop=backdrop)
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
        for j, mv in enumerate(d.move if isinstance(d, MoveDeformation) else []):
            dist = np.hypot(*(known - np.asarray(mv.from_)).T)
            if dist.min() > 1e-6 * env.scale:
                near = known[int(np.argmin(dist))]
                note = ("; with robot.radius, moves name vertices of the shrunk map "
                        "(decompose/cells.json)" if env.original is not None else "")
                raise GeometryError(f"no vertex at {fmt_point(mv.from_)} (nearest: "
                                    f"{fmt_point(near)}, {dist.min():.3g} away){note}",
                                    where=f"deformations[{i}] ({d.name}).move[{j}].from")
        if isinstance(d, HoleDeformation) and env.hole(d.hole) is None:
            names = ", ".join(h.name for h in env.holes) or "none: the map has no holes"
            if env.original is not None:
                names += "; with robot.radius, holes that grew into each other are named "\
                         "'a-b' and holes that grew into a wall are gone"
            raise GeometryError(f"no hole named '{d.hole}' (holes: {names})",
                                where=f"deformations[{i}] ({d.name}).hole")
    model = spec.dynamics.robot
    for i, s in enumerate(spec.simulation.starts):
        point, what = model.start_point(s, spec.dynamics)  # the unicycle: its look-ahead point
        reason = env.locate(point)
        if reason:
            raise GeometryError(what + reason, where=f"simulation.starts[{i}]")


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
    from .models import model_for
    from .planning import make_plan
    from .poles import check_gains

    check_gains(model_for(spec.dynamics.order).design_gains(spec.gains))
    cells = spec.decomposition.cells
    user = None if cells is None else [(f"decomposition.cells[{i}]", c) for i, c in enumerate(cells)]
    goal = spec.objective.goal if spec.objective.kind == "stabilize" else None
    dec = once(decompose, env, spec.decomposition.method, goal, user,  # the stages reuse them
               spec.decomposition.min_angle, spec.decomposition.max_cell_diameter,
               spec.goal_region, spec.goal_radius_limit)
    once(make_plan, dec, env, spec.objective)


def load_map(path: str | Path, *, allow_geometry_outside: bool = False) -> MapConfig:
    """Read, validate and clean a map file; raise :class:`ConfigError`/:class:`GeometryError`
    (one line, file and YAML path in the message) on any problem. ``environment.geometry``
    must lie in the map file's folder unless ``allow_geometry_outside``."""
    from .gcpause import paused

    path = Path(path)
    with paused():  # ~0.3 s of collections on a 6,000-cell map that free nothing
        spec = load_model(MapSpec, path=path, not_mapping=f"the file must be a YAML mapping "
                          f"{_MAP_KEYS}")
        return _map_config(spec, path, path.parent, allow_geometry_outside)


def map_from_data(data: Any, path: Path, *, base: Path | None = None,
                  allow_geometry_outside: bool = False) -> MapConfig:
    """Validate an already parsed map document; errors are located at ``path``, and
    ``environment.geometry`` is relative to ``base`` (default: ``path``'s folder)."""
    from .gcpause import paused

    with paused():
        spec = load_model(MapSpec, str(path), data=data, not_mapping=f"a map is a mapping "
                          f"{_MAP_KEYS}")
        return _map_config(spec, path, path.parent if base is None else base,
                           allow_geometry_outside)


_MAP_KEYS = "(keys such as environment, objective, gains)"


def _map_config(spec: MapSpec, path: Path, base: Path, allow_geometry_outside: bool) -> MapConfig:
    """The geometric checks of a valid spec (errors located at ``path``), and its name."""
    try:
        env = _environment(spec, base, allow_geometry_outside)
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


def describe(cfg: MapConfig) -> str:
    """One line that says what the map is, for ``polyplan validate``."""
    from .planning import describe_objective

    env = cfg.environment
    what = describe_objective(cfg.objective)
    return (f"{cfg.path}: ok — map '{cfg.name}', boundary of {len(env.boundary)} vertices, "
            f"{len(env.holes)} hole(s), free area {env.area:.6g}, {what}, "
            f"{cfg.spec.dynamics.robot.selector}"
            + (f" (note: {cfg.name_note})" if cfg.name_note else ""))
