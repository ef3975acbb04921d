"""Every map shipped in maps/ validates, decomposes into a valid partition and plans."""

from pathlib import Path

import pytest
from partition_checks import assert_valid_partition

from polyplan.config import load_map
from polyplan.geometry import decompose
from polyplan.planning import follow, make_plan

MAPS = sorted((Path(__file__).resolve().parents[1] / "maps").glob("*.yaml"))


def test_the_required_maps_exist():
    names = {m.stem for m in MAPS}
    assert {"fig2", "fig7", "office"} <= names


@pytest.mark.parametrize("path", MAPS, ids=[m.stem for m in MAPS])
def test_map_decomposes_and_plans(path):
    cfg = load_map(path)
    env = cfg.environment
    goal = cfg.objective.goal if cfg.objective.kind == "stabilize" else None
    cells = cfg.spec.decomposition.cells
    user = None if cells is None else [(f"decomposition.cells[{i}]", c) for i, c in enumerate(cells)]
    dec = decompose(env, cfg.spec.decomposition.method, goal, user)
    assert_valid_partition(env.polygon, dec.vertices, dec.cells, env.tol)
    plan = make_plan(dec, env, cfg.objective)
    for c in range(len(dec.cells)):
        path_ = follow(plan, c, steps=3 * len(dec.cells))
        if plan.objective == "stabilize":
            assert plan.cells[path_[-1]].mode == "goal"
        else:
            assert path_[-1] in plan.cycle


def test_fig2_is_like_the_paper():
    cfg = load_map(Path(__file__).resolve().parents[1] / "maps" / "fig2.yaml")
    dec = decompose(cfg.environment, "auto", cfg.objective.goal)
    assert 6 <= len(dec.cells) <= 10
    assert not cfg.environment.holes
    assert cfg.spec.simulation.starts[0][0] == pytest.approx(10, abs=3)
    assert cfg.objective.goal[0] == pytest.approx(85, abs=3)


def test_fig7_patrols_from_10_40():
    cfg = load_map(Path(__file__).resolve().parents[1] / "maps" / "fig7.yaml")
    assert len(cfg.environment.holes) == 1 and cfg.objective.kind == "patrol"
    assert tuple(cfg.spec.simulation.starts[0]) == (10, 40)


PIPELINE_FILES = sorted((Path(__file__).resolve().parents[1] / "pipelines").glob("*.yaml"))


@pytest.mark.parametrize("path", PIPELINE_FILES, ids=[p.stem for p in PIPELINE_FILES])
def test_shipped_pipeline_files_load(path):
    # `make pipeline`, `make paper` and the docs' sweep read these: every stage they name
    # exists, and every map (relative to the file) exists and validates, with an
    # experiment's deformations (a map moved to another folder once broke `make paper`)
    import yaml

    from polyplan.paper import _experiment_config, load_paper
    from polyplan.pipeline import load_pipeline
    from polyplan.sweep import plan_sweep

    data = yaml.safe_load(path.read_text())
    if "maps" in data:  # a sweep file: its maps and grid make points
        assert plan_sweep(path, [], []).points
    elif "experiments" in data:
        spec = load_paper(path)
        assert spec.experiments
        for i, exp in enumerate(spec.experiments):
            cfg = _experiment_config(path, i, exp)
            assert len(cfg.spec.deformations) == len(exp.deformations)
    else:
        assert load_pipeline(path)
