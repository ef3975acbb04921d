"""The stage files and the generic pipeline (issue 8, step 4): a stage sees only its
settings, its input hash covers exactly them, the run order comes from the ``requires``
graph, and a new stage is one file plus one line in the registry."""

import ast
import dataclasses
import itertools
import json
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from polyplan import pipeline
from polyplan.cli import main
from polyplan.config import MapConfig, MapSpec, load_map, map_from_data
from polyplan.errors import PipelineError
from polyplan.pipeline import registry
from polyplan.pipeline.cache import canonical, settings_json
from polyplan.pipeline.stage import Stage

ROOT = Path(__file__).resolve().parents[1]
FIG2 = ROOT / "maps" / "fig2.yaml"
SHIPPED = ["decompose", "plan", "synthesize", "check", "refine", "simulate", "deform", "report"]


# ----------------------------------------------------------------------- run order


def _fake(name, *requires):
    return Stage(name=name, requires=requires, settings=None, compute=None, files=None,
                 load=None, counts=None)


def test_the_run_order_comes_from_the_requires_graph_not_the_list():
    assert list(pipeline.STAGES) == SHIPPED
    rng = random.Random(0)
    for _ in range(20):
        modules = list(registry.STAGE_MODULES)
        rng.shuffle(modules)
        assert list(registry.build(modules)) == SHIPPED, modules
    # independent stages: the first by name, whatever the order given
    stages = [_fake("a"), _fake("c", "a"), _fake("b", "a"), _fake("d", "b", "c")]
    for perm in itertools.permutations(stages):
        assert [s.name for s in registry.topological(perm)] == ["a", "b", "c", "d"]


def test_a_cycle_an_unknown_requirement_or_a_duplicate_is_an_error():
    with pytest.raises(ValueError, match="require each other"):
        registry.topological([_fake("a"), _fake("b", "a", "c"), _fake("c", "b")])
    with pytest.raises(ValueError, match="requires unknown stage x"):
        registry.topological([_fake("a"), _fake("b", "x")])
    with pytest.raises(ValueError, match="two stages are named a"):
        registry.topological([_fake("a"), _fake("a")])
    with pytest.raises(ValueError, match="defines no STAGE"):
        registry.build(["polyplan.vocab"])


def test_stage_order_and_until():
    assert pipeline.stage_order(["check"], None) == ["decompose", "plan", "synthesize", "check"]
    assert pipeline.stage_order(None, "plan") == ["decompose", "plan"]
    assert pipeline.stage_order(["report"], "refine") == SHIPPED[:5]
    with pytest.raises(PipelineError, match="unknown stage 'nope'"):
        pipeline.stage_order(None, "nope")


# -------------------------------------------------------- settings and input hashes


def _data() -> dict:
    return yaml.safe_load(FIG2.read_text())


def _settings(data: dict, path: Path = FIG2) -> dict[str, str]:
    cfg = map_from_data(data, path)
    return {n: settings_json(s.settings(cfg)) for n, s in pipeline.STAGES.items()}


def _set(*keys, value):
    def change(data):
        d = data
        for k in keys[:-1]:
            d = d.setdefault(k, {})
        d[keys[-1]] = value
    return change


#: A change of the map, and the stages whose settings (so whose input hash, before the
#: upstream hashes) it changes: exactly these.
CHANGES = [
    ("simulation.random_starts", _set("simulation", "random_starts", value=3),
     {"simulate", "deform"}),
    # (K_V and the input bound limit the goal region's radius: the decompose stage reads them)
    ("gains.K_V", _set("gains", "K_V", value=[0.025]),
     {"decompose", "synthesize", "refine", "simulate", "deform"}),
    ("synthesis.margin_fraction", _set("synthesis", "margin_fraction", value=0.4),
     {"synthesize", "refine", "deform"}),
    ("dynamics.input_bound", _set("dynamics", "input_bound", value=1.5),
     {"decompose", "synthesize", "refine", "simulate", "deform", "report"}),
    ("figures.dpi", _set("figures", "dpi", value=100),
     {"decompose", "plan", "synthesize", "refine", "simulate", "deform"}),
    ("objective.goal", _set("objective", "goal", value=[80, 40]),
     {"decompose", "plan", "refine", "report"}),
    ("decomposition.min_angle", _set("decomposition", "min_angle", value=4.0), {"decompose"}),
    ("decomposition.max_rounds", _set("decomposition", "max_rounds", value=3), {"refine"}),
    # (synthesize's and check's failure lines read it too, as unhashed wording)
    ("decomposition.refine", _set("decomposition", "refine", value=False), {"refine"}),
    ("deformations", lambda d: d["deformations"].pop(), {"deform"}),
    ("environment", lambda d: d["environment"]["boundary"].__setitem__(
        0, [d["environment"]["boundary"][0][0] - 1, d["environment"]["boundary"][0][1]]),
     {"decompose", "plan", "synthesize", "refine", "simulate", "deform", "report"}),
    ("name", _set("name", value="fig2-renamed"), set(SHIPPED)),
]


@pytest.mark.parametrize("what, change, changed", CHANGES, ids=[c[0] for c in CHANGES])
def test_a_stage_hashes_exactly_what_it_reads(what, change, changed):
    """Changing a map key changes the settings of the stages that read it, and of no other
    stage (each stage is outside at least one change and inside at least one:
    ``test_every_stage_is_tested_both_ways``)."""
    before = _settings(_data())
    data = _data()
    change(data)
    after = _settings(data)
    assert {n for n in SHIPPED if before[n] != after[n]} == changed


def test_every_stage_is_tested_both_ways():
    for name in SHIPPED:
        inside = [c for c in CHANGES if name in c[2]]
        outside = [c for c in CHANGES if name not in c[2]]
        assert inside and (outside or name == "check"), name
    assert [c[0] for c in CHANGES if "check" in c[2]] == ["name"]  # reads only upstream


def test_the_report_hashes_the_map_path_it_prints(tmp_path):
    """The report names the map file: it is in the report's settings (the old pipeline
    printed ``cfg.path`` without hashing it)."""
    before = _settings(_data())
    after = _settings(_data(), tmp_path / "fig2.yaml")
    assert {n for n in SHIPPED if before[n] != after[n]} == {"report"}


def test_settings_are_frozen_dataclasses_that_hold_data_only():
    cfg = load_map(FIG2)
    for name, stage in pipeline.STAGES.items():
        s = stage.settings(cfg)
        assert dataclasses.is_dataclass(s) and type(s).__dataclass_params__.frozen, name
        for f in dataclasses.fields(s):
            value = getattr(s, f.name)
            assert not isinstance(value, (MapConfig, MapSpec)), (name, f.name)
        json.loads(settings_json(s))  # hashable: canonical JSON
        with pytest.raises(dataclasses.FrozenInstanceError):
            s.name = "x"


def test_canonical_refuses_what_it_cannot_hash():
    @dataclasses.dataclass(frozen=True)
    class S:
        a: object

    assert canonical(S(np.array([[1.0, 2.0]]))) == {
        "__type__": S.__qualname__, "a": {"dtype": "float64", "shape": [1, 2],
                                         "data": [[1.0, 2.0]]}}
    assert canonical(S((1, Path("m.yaml")))) == {"__type__": S.__qualname__, "a": [1, "m.yaml"]}
    with pytest.raises(TypeError, match=r"settings\.a: cannot hash a function"):
        canonical(S(lambda: 0))
    with pytest.raises(TypeError, match="cannot hash a object"):
        canonical(S(object()))


def test_no_stage_function_sees_the_map(tmp_path, monkeypatch):
    """compute, files, summary, verdict, publish get the stage's settings (and values),
    never the map: a stage cannot read what its input hash does not cover."""
    seen = []

    def guard(name, fn):
        def wrapped(*args):
            for a in args:
                assert not isinstance(a, (MapConfig, MapSpec)), (name, fn.__name__)
            seen.append(name)
            return fn(*args)
        return wrapped

    for name, stage in list(pipeline.STAGES.items()):
        hooks = {k: guard(name, getattr(stage, k)) for k in
                 ("compute", "files", "summary", "verdict", "publish", "takes_verdicts")
                 if getattr(stage, k) is not None}
        monkeypatch.setitem(pipeline.STAGES, name, dataclasses.replace(stage, **hooks))
    cfg = load_map(FIG2)
    pipeline.run(cfg, out=tmp_path, ctx=pipeline.RunContext(verbose=True),
                 echo=lambda _: None)
    assert set(seen) == set(SHIPPED)


def test_changing_one_stages_settings_reruns_it_and_what_follows_only(tmp_path):
    from map_texts import SMALL

    m = tmp_path / "sq.yaml"
    m.write_text(SMALL)
    out = tmp_path / "out"
    assert {r.status for r in pipeline.run(load_map(m), out=out)} == {"ran"}
    m.write_text(SMALL + "decomposition: {max_rounds: 3}\n")
    reports = pipeline.run(load_map(m), out=out)
    assert {r.stage: r.status for r in reports} == {
        "decompose": "skipped", "plan": "skipped", "synthesize": "skipped", "check": "skipped",
        "refine": "ran", "simulate": "ran", "deform": "ran", "report": "ran"}
    # the same outputs: refine's value did not change, only its inputs' hash
    assert all(r.status == "skipped" for r in pipeline.run(load_map(m), out=out))


# ----------------------------------------------------- a new stage: one file, one line


@pytest.fixture
def with_example_stage(monkeypatch):
    """The registry with ``tests/example_stage.py`` added: its one line."""
    stages = registry.build(registry.STAGE_MODULES + ("example_stage",))
    monkeypatch.setattr(registry, "STAGES", stages)
    monkeypatch.setattr(pipeline, "STAGES", stages)
    return stages


def test_a_new_stage_is_one_file_plus_one_line(tmp_path, with_example_stage):
    assert list(with_example_stage)[:3] == ["decompose", "plan", "modes"]
    cfg = load_map(FIG2)
    # pipeline.run, with its cache (its verdict fails: reported, the run goes on)
    ctx = pipeline.RunContext(keep_going=True)
    reports = pipeline.run(cfg, out=tmp_path, stages=["modes"], ctx=ctx)
    assert [(r.stage, r.status) for r in reports] == [
        ("decompose", "ran"), ("plan", "ran"), ("modes", "ran")]
    folder = tmp_path / "fig2" / "modes"
    assert json.loads((folder / "modes.json").read_text()) == {"exit": 17, "goal": 1}
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["files"] == ["modes.json"] and manifest["counts"] == {"modes": 2}
    again = pipeline.run(cfg, out=tmp_path, stages=["modes"], ctx=ctx)
    assert [r.status for r in again] == ["skipped"] * 3
    # in memory
    assert pipeline.compute(cfg, "modes")["modes"] == {"exit": 17, "goal": 1}
    # the CLI: a pipeline file naming it (its verdict: simulation.laps is 5 by default,
    # more than the 1 goal cell), and `polyplan stages`
    pipe = tmp_path / "p.yaml"
    pipe.write_text("stages: [plan, modes]\n")
    r = CliRunner().invoke(main, ["run", str(FIG2), "--pipeline", str(pipe), "--out",
                                  str(tmp_path / "cli")])
    assert r.exit_code == 1 and "[modes] ran" in r.stdout, r.output
    assert "error: fig2: only 1 goal cells" in r.stderr
    r = CliRunner().invoke(main, ["stages"])
    assert "modes      count the plan's cells per mode (after plan)" in r.stdout


def test_the_example_stage_runs_in_order(with_example_stage):
    names = list(with_example_stage)
    assert names.index("plan") < names.index("modes")
    assert [n for n in names if n != "modes"] == SHIPPED


def test_the_pipeline_package_names_no_stage():
    """Nothing in ``polyplan/pipeline/`` but the registry's list names a stage: the runner,
    the cache and the files are generic (what a stage needs is in its file)."""
    names = set(SHIPPED)
    for path in sorted((ROOT / "polyplan" / "pipeline").glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                if path.name == "registry.py" and node.value.startswith(".stages."):
                    continue
                assert node.value not in names, (path.name, node.value, node.lineno)
    listed = [m.rsplit(".", 1)[1] for m in registry.STAGE_MODULES]
    assert sorted(listed) == sorted(SHIPPED)
    stage_files = sorted(p.stem for p in (ROOT / "polyplan" / "stages").glob("*.py"))
    assert stage_files == sorted(["__init__", *SHIPPED])


def test_the_package_exports_what_it_names():
    for name in pipeline.__all__:
        assert getattr(pipeline, name) is not None


# ------------------------------------------------------------------ import hygiene

#: The maths: they import neither click, YAML nor matplotlib (nor the map schema).
MATH = ["geometry.decompose", "geometry.split", "geometry.deform", "geometry.polygon",
        "planning", "cellspec", "poles", "polytope", "entry_set", "handoff", "models",
        "synthesis.design", "synthesis.parallel", "synthesis.entry", "certify", "refine",
        "simulate", "trajectories", "deformation", "artifacts", "summaries", "report"]


def test_math_modules_import_neither_click_yaml_nor_matplotlib():
    code = ("import sys\n"
            + "".join(f"import polyplan.{m}\n" for m in MATH)
            + "print(' '.join(sorted(m for m in ('click', 'yaml', 'matplotlib', "
              "'polyplan.config', 'polyplan.pipeline') if m in sys.modules)))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=ROOT, timeout=120, check=True)
    assert p.stdout.split() == []


def test_the_registry_and_the_stage_files_are_light():
    """The CLI builds its stage subcommands from the registry on every start: the stage
    files import their maths, the map schema and numpy on first use only."""
    code = ("import sys; from polyplan.pipeline.registry import STAGES; "
            "print(' '.join(sorted(m for m in ('numpy', 'yaml', 'pydantic', 'shapely', "
            "'matplotlib', 'casadi') if m in sys.modules)))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=ROOT, timeout=120, check=True)
    assert p.stdout.split() == []
