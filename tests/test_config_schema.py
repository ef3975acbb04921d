"""The map schema (issue 8, step 5): the objective and the deformations are tagged unions
of one model per kind, the scalar types are pydantic's strict ones, and every error is one
line that names the YAML path as the author wrote it."""

from __future__ import annotations

import copy
import math

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from polyplan.config import (
    AffineDeformation,
    HoleDeformation,
    JitterDeformation,
    MapSpec,
    MoveDeformation,
    PatrolObjective,
    StabilizeObjective,
    StretchDeformation,
    dump_yaml,
    load_model,
)
from polyplan.errors import ConfigError

BASE = {
    "name": "t",
    "environment": {"boundary": [[0, 0], [100, 0], [100, 60], [0, 60]],
                    "holes": [{"name": "pillar",
                               "vertices": [[40, 20], [60, 20], [60, 40], [40, 40]]}]},
    "objective": {"kind": "stabilize", "goal": [90, 30]},
    "gains": {"K_h": [1.0], "K_V": [0.02]},
}

coord = st.floats(-1e6, 1e6, allow_nan=False) | st.integers(-10**6, 10**6)
point = st.lists(coord, min_size=2, max_size=2)
names = st.from_regex(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,20}", fullmatch=True)
positive = st.floats(1e-6, 1e6) | st.integers(1, 10**6)

objectives = st.one_of(
    st.fixed_dictionaries({"kind": st.just("stabilize"), "goal": point}),
    st.fixed_dictionaries({"kind": st.just("patrol"), "around": names},
                          optional={"direction": st.sampled_from(["ccw", "cw"])}),
    st.fixed_dictionaries({"kind": st.just("patrol"),
                           "waypoints": st.lists(point, min_size=2, max_size=5)}),
)
steps = {"steps": st.integers(1, 1000)}
deformations = st.one_of(
    st.fixed_dictionaries({"name": names, "move": st.lists(st.fixed_dictionaries(
        {"from": point, "to": point}), max_size=3)}, optional=steps),
    st.fixed_dictionaries({"name": names, "hole": names}, optional=steps).flatmap(
        lambda d: st.sampled_from([{"scale": 1.5}, {"rotate_deg": -30}, {"translate": [1, 2]}])
        .map(lambda op: {**d, **op})),
    st.fixed_dictionaries({"name": names, "stretch": point}, optional=steps),
    st.fixed_dictionaries({"name": names, "affine": st.just([[1, 0.25], [0, 2]])},
                          optional={**steps, "offset": point}),
    st.fixed_dictionaries({"name": names, "jitter": positive},
                          optional={"seed": st.integers(0, 2**63 - 1),
                                    "samples": st.integers(0, 10_000)}),
)

KIND_OF = {"move": MoveDeformation, "hole": HoleDeformation, "stretch": StretchDeformation,
           "affine": AffineDeformation, "jitter": JitterDeformation}


def _spec(**sections) -> MapSpec:
    data = copy.deepcopy(BASE)
    data.update(sections)
    return load_model(MapSpec, "m.yaml", data=data)


def _error(**sections) -> str:
    with pytest.raises(ConfigError) as e:
        _spec(**sections)
    text = str(e.value)
    assert "\n" not in text and text.startswith("m.yaml: "), text
    return text.removeprefix("m.yaml: ")


def test_a_name_that_reads_as_a_float_round_trips_through_polyplans_dumper():
    # hypothesis found it: PyYAML's safe_dump writes the string '0E-1' plain (a string in
    # YAML 1.1), and polyplan's loader reads plain 0E-1 as the YAML 1.2 float 0.0
    data = {"name": "0E-1", "values": ["1e5", 1e5, "-2E-5", "x"]}
    assert yaml.safe_dump(data).count("'") == 0  # the trap
    assert load_model(None, "dump", text=dump_yaml(data)) == data


@given(objectives, st.lists(deformations, max_size=4))
def test_every_valid_objective_and_deformation_round_trips(obj, defs):
    """A valid objective and deformations validate to their kind's model, and the model's
    dump (as JSON, and as YAML text) validates to an equal model."""
    defs = [{**d, "name": f"{d['name']}-{i}"} for i, d in enumerate(defs)]  # unique names
    spec = _spec(objective=obj, deformations=defs)
    assert isinstance(spec.objective, StabilizeObjective if obj["kind"] == "stabilize"
                      else PatrolObjective)
    assert [type(d) for d in spec.deformations] == [
        KIND_OF[next(k for k in KIND_OF if k in d)] for d in defs]
    assert [d.kind for d in spec.deformations] == [type(d).kind for d in spec.deformations]
    dumped = spec.model_dump(mode="json", by_alias=True)
    assert load_model(MapSpec, "dump", data=dumped) == spec
    text = dump_yaml(dumped)  # polyplan's dumper: PyYAML's writes '0E-1' plain, a float here
    assert load_model(MapSpec, "dump", text=text) == spec
    # the dump has only the kind's keys (and python-mode dumps, with 'from_', re-validate)
    for d, raw in zip(spec.deformations, dumped["deformations"], strict=True):
        assert set(raw) <= set(type(d).model_fields) | {"from"}
    assert load_model(MapSpec, "dump", data=spec.model_dump(mode="json")) == spec


@given(st.text(max_size=12).filter(lambda k: k not in ("stabilize", "patrol"))
       | st.integers() | st.booleans() | st.none() | st.lists(st.integers(), max_size=2))
def test_the_discriminator_refuses_an_unknown_kind_naming_the_path(kind):
    msg = _error(objective={"kind": kind, "goal": [90, 30]})
    assert msg == (f"objective.kind: must be 'stabilize' or 'patrol' (got {kind!r})"
                   if len(repr(kind)) <= 60 else msg)
    assert msg.startswith("objective.kind: must be 'stabilize' or 'patrol' (got ")


@pytest.mark.parametrize(("objective", "expected"), [
    ({"goal": [90, 30]}, "objective.kind: missing required key"),
    ({"kind": "patrol", "goal": [90, 30], "around": "pillar"},
     "objective: 'goal' is only used with kind 'stabilize'"),
    ({"kind": "stabilize", "goal": [90, 30], "around": "pillar"},
     "objective: 'around' is only used with kind 'patrol'"),
    ({"kind": "stabilize", "goal": [90, 30], "direction": "cw"},
     "objective: 'direction' is only used with kind 'patrol'"),
    ({"kind": "stabilize"}, "objective: kind 'stabilize' needs 'goal: [x, y]'"),
    ({"kind": "stabilize", "goal": [90, 30], "gaol": 1},
     "objective: unknown key 'gaol' (allowed: kind, goal, goal_radius); did you mean 'goal'?"),
    ({"kind": "patrol", "aroud": "pillar"},
     "objective: unknown key 'aroud' (allowed: kind, around, waypoints, direction); "
     "did you mean 'around'?"),
    ({"knd": "patrol"}, "objective: unknown key 'knd' (allowed: kind, goal, goal_radius, "
     "around, waypoints, direction); did you mean 'kind'?"),
    ({"kind": "stabilize", "goal": [90, True]}, "objective.goal: expected a number, got True"),
    ({"kind": "stabilize", "goal": [1, 2, 3]}, "objective.goal: a point is [x, y], got [1, 2, 3]"),
    ({"kind": "stabilize", "goal": ["a"]}, "objective.goal: a point is [x, y], got ['a']"),
    ({"kind": "patrol", "waypoints": [[1, 2], [3]]},
     "objective.waypoints[1]: a point is [x, y], got [3]"),
    ([1, 2], "objective: expected a mapping of keys to values, got [1, 2]"),
])
def test_objective_errors_are_one_line_naming_the_path(objective, expected):
    assert _error(objective=objective) == expected


def test_a_null_key_of_the_other_kind_means_not_given():
    assert _spec(objective={"kind": "stabilize", "goal": [90, 30], "around": None}).objective \
        == StabilizeObjective(goal=(90, 30))
    spec = _spec(deformations=[{"name": "s", "stretch": [1, 2], "move": None, "offset": None}])
    assert spec.deformations == [StretchDeformation(name="s", stretch=(1, 2))]


@pytest.mark.parametrize(("deformation", "expected"), [
    ({"name": "x"}, "deformations[0]: give exactly one of move, hole, stretch, affine, jitter "
     "(got none)"),
    ({"name": "x", "stretch": [1, 2], "jitter": 0.5}, "deformations[0]: give exactly one of "
     "move, hole, stretch, affine, jitter (got stretch, jitter)"),
    ({"name": "x", "stretch": [1, 2], "scale": 2}, "deformations[0]: 'scale' is only used with "
     "'hole'"),
    ({"name": "x", "stretch": [1, 2], "offset": [0, 0]},
     "deformations[0]: 'offset' is only used with 'affine'"),
    ({"name": "x", "move": [], "seed": 1}, "deformations[0]: 'seed' is only used with 'jitter'"),
    ({"name": "x", "jitter": 1, "steps": 1},
     "deformations[0]: 'steps' does not apply to 'jitter' (it already sweeps the radius)"),
    ({"name": "x", "stretch": [1, "y"]}, "deformations[0].stretch: expected a number, got 'y'"),
    ({"name": "x", "stretch": [1, 2], "stpes": 2}, "deformations[0]: unknown key 'stpes' "
     "(allowed: name, stretch, steps); did you mean 'steps'?"),
    ({"name": "x", "kind": "move"}, "deformations[0]: unknown key 'kind' (allowed: name, move, "
     "steps, hole, scale, rotate_deg, translate, stretch, affine, offset, jitter, seed, "
     "samples)"),
    ({"name": "x", "move": [{"from": [0, 0], "to": [1]}]},
     "deformations[0].move[0].to: a point is [x, y], got [1]"),
    ({"name": "x", "move": [{"from": [0, 0], "too": [1, 1]}]},
     "deformations[0].move[0]: unknown key 'too' (allowed: from, to); did you mean 'to'?"),
    ({"name": "x", "move": [[0, 0]]},
     "deformations[0].move[0]: expected {from: [x, y], to: [x, y]}, got [0, 0]"),
    ({"name": "x", "affine": [[1, 0], [0, 1], [1, 1]]},
     "deformations[0].affine: a matrix is [[a, b], [c, d]], got [[1, 0], [0, 1], [1, 1]]"),
    ({"name": "x", "affine": [[1, 0], [0]]}, "deformations[0].affine[1]: a point is [x, y], "
     "got [0]"),
    ({"name": "x", "affine": [[1, 2], [2, 4]]}, "deformations[0]: the affine matrix is singular"),
    ({"name": "x", "hole": "pillar"},
     "deformations[0]: 'hole' needs exactly one of scale, rotate_deg, translate"),
    ({"name": "x", "hole": "pillar", "scale": 0}, "deformations[0].scale: must be positive, "
     "got 0"),
    ({"name": "x", "stretch": [1, 2], "steps": 0}, "deformations[0]: 'steps' must be at least 1"),
    ({"name": "x", "jitter": 1, "samples": 10_001},
     "deformations[0].samples: must be at most 10,000, got 10001"),
    ({"name": "a/b", "jitter": 1}, "deformations[0]: name 'a/b' must be 1 to 100 letters, "
     "digits, '_', '.' or '-', not starting with '.'"),
    (5, "deformations[0]: expected a mapping of keys to values, got 5"),
])
def test_deformation_errors_are_one_line_naming_the_path(deformation, expected):
    assert _error(deformations=[deformation]) == expected


BAD_NUMBERS = [True, False, None, "1", [1], {"a": 1}, math.nan, math.inf, -math.inf, 1e10,
               -2e9, 10**400]


@pytest.mark.parametrize("value", BAD_NUMBERS, ids=repr)
def test_a_number_is_strict_finite_and_bounded(value):
    msg = _error(synthesis={"weights": {"beta": value}})
    assert msg.startswith("synthesis.weights.beta: "), msg
    assert any(w in msg for w in ("expected a number", "expected a finite number",
                                  "is too large")), msg


@given(st.floats(allow_nan=False) | st.integers(-10**12, 10**12))
def test_bounds_are_worded_from_the_declared_interval(x):
    """margin_fraction is (0, 1], min_angle [0, 60) degrees, input_bound > 0 (numbers, also
    within +-1e9), a count >= 0 and at most its limit, the order 1 or 2: a value outside
    gives the interval, a value inside is accepted."""
    number = not math.isinf(x) and abs(x) <= 1e9
    checks = [  # (section, accepted, message)
        ({"synthesis": {"margin_fraction": x}}, 0 < x <= 1,
         "synthesis.margin_fraction: " + ("must be in (0, 1], got " if number else "")),
        ({"decomposition": {"min_angle": x}}, 0 <= x < 60,
         "decomposition.min_angle: " + ("must be in [0, 60) degrees, got " if number else "")),
        ({"dynamics": {"input_bound": x}}, 0 < x <= 1e9,
         "dynamics.input_bound: " + ("must be positive, got " if number else "")),
    ]
    if isinstance(x, int):
        checks += [({"simulation": {"random_starts": x}}, 0 <= x <= 10_000,
                    "simulation.random_starts: must be " + ("0 or more" if x < 0 else
                                                            "at most 10,000") + ", got "),
                   ({"dynamics": {"order": x, "velocity_bound": 1.0}} if x == 2 else
                    {"dynamics": {"order": x}}, x in (1, 2),
                    "dynamics.order: must be 1 or 2, got ")]
    for section, ok, words in checks:
        if ok:
            _spec(**section)
        else:
            msg = _error(**section)
            assert msg.startswith(words), msg
            if not number and "order" not in words and "random" not in words:
                assert "is too large" in msg or "expected a finite number" in msg, msg


@pytest.mark.parametrize("bad", [{1, 2}, (x for x in (1, 2)), "12", b"12", {"x": 1, "y": 2}],
                         ids=["set", "generator", "str", "bytes", "dict"])
def test_a_point_is_a_list_or_a_tuple(bad):
    assert _error(objective={"kind": "stabilize", "goal": bad}).startswith(
        "objective.goal: a point is [x, y], got ")
    assert _spec(objective={"kind": "stabilize", "goal": (90, 30)}).objective.goal == (90, 30)


def test_lists_are_lists():
    assert _error(simulation={"starts": ((5, 5),)}) == \
        "simulation.starts: expected a list, got ((5, 5),)"
    assert _error(gains={"K_h": "fast", "K_V": [0.02]}) == \
        "gains.K_h: expected a list of numbers, got 'fast'"


# ------------------------------------------------------------------------ one loader

_LOADER_CALLS = {"model_validate", "model_validate_json", "model_validate_strings",
                 "validate_python", "validate_json", "validate_strings", "TypeAdapter",
                 "read_yaml", "read_yaml_text", "_load_text", "first_error"}


def _loader_calls(tree, module: str) -> list[tuple[str, str, str]]:
    """(module, enclosing function, call) of every call that validates a model, reads YAML
    or words a ValidationError (``yaml.load``, ``yaml.parse``, ... read YAML)."""
    import ast

    found = []

    def visit(node, func: str) -> None:
        for child in ast.iter_child_nodes(node):
            name = func
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                name = child.name
            elif isinstance(child, ast.Call):
                f = child.func
                call = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
                if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) \
                        and f.value.id == "yaml":
                    call = f"yaml.{f.attr}"
                reads = call.startswith("yaml.") and any(
                    w in call for w in ("load", "parse", "compose", "scan"))
                if call in _LOADER_CALLS or reads:
                    found.append((module, func, call))
            visit(child, name)

    visit(tree, "<module>")
    return found


def test_yaml_becomes_a_model_in_one_place():
    """The sequence read YAML -> hardened load -> validate -> first_error -> ConfigError is
    written once, in config.load_model: no other code in polyplan (or the benchmarks)
    validates a model from data, parses YAML or words a pydantic error. (Tests may build
    models directly.)"""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    pkg = root / "polyplan"
    found = []
    for path in sorted([*pkg.rglob("*.py"), *(root / "benchmarks").rglob("*.py")]):
        rel = path.relative_to(pkg if path.is_relative_to(pkg) else root).as_posix()
        found += _loader_calls(ast.parse(path.read_text()), rel)
    assert sorted(found) == sorted([
        ("config.py", "load_model", "read_yaml"),
        ("config.py", "load_model", "read_yaml_text"),
        ("config.py", "load_model", "model_validate"),
        ("config.py", "load_model", "first_error"),
        ("config.py", "read_yaml", "read_yaml_text"),
        ("config.py", "read_yaml_text", "_load_text"),
        ("config.py", "_load_text", "yaml.load"),
        ("config.py", "_load_text", "yaml.load"),
        ("config.py", "_check_depth", "yaml.parse"),
    ])
    # and the scan sees a copy of the sequence
    copy_of_it = ("def load(p):\n    data = read_yaml(p)\n    try:\n"
                  "        return MapSpec.model_validate(data)\n"
                  "    except ValidationError as err:\n        raise first_error(err)\n")
    assert _loader_calls(ast.parse(copy_of_it), "x.py") == [
        ("x.py", "load", "read_yaml"), ("x.py", "load", "model_validate"),
        ("x.py", "load", "first_error")]
