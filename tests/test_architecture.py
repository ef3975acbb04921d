"""Where concepts live (issue 8): checks that keep the layout honest."""

import copy
import pickle
import re
from pathlib import Path

import numpy as np
import pytest

PKG = Path(__file__).resolve().parents[1] / "polyplan"


def test_every_tolerance_is_defined_in_tolerances_py():
    """A module-level constant named like a tolerance (``*_TOL``, ``*_RTOL``, ``*_ATOL``)
    is defined in ``polyplan/tolerances.py`` only; other modules import it from there."""
    pattern = re.compile(r"^([A-Z][A-Z0-9_]*_(?:TOL|RTOL|ATOL))\s*(?::[^=]*)?=", re.M)
    found = {}
    for path in PKG.rglob("*.py"):
        for name in pattern.findall(path.read_text()):
            found.setdefault(name, []).append(path.relative_to(PKG).as_posix())
    assert found, "the pattern finds the tolerances"
    elsewhere = {n: p for n, p in found.items() if p != ["tolerances.py"]}
    assert elsewhere == {}
    assert {"CERT_TOL", "SLACK_TOL", "HANDOFF_TOL", "FACE_TOL", "GEOM_TOL"} <= set(found)


def _data_files(files: dict) -> dict:
    """The files of a stage that hold its value (figures are drawings of it)."""
    return {k: v for k, v in files.items()
            if not k.endswith((".png", ".svg", ".pdf")) and k != "manifest.json"}


def _npz_arrays(data: bytes) -> dict:
    import io

    import numpy as np
    with np.load(io.BytesIO(data)) as npz:
        return {k: npz[k].tolist() for k in npz.files}


def test_every_stage_value_round_trips_through_its_files(tmp_path):
    """For every stage but deform (its files keep verdicts, not the moved vertices and
    trajectories: it reads back as LoadedDeform), encoding the value read back from the
    files gives the same files: decode(encode(v)) encodes like v. Run on a map that needs a
    refinement round, so that the refine stage's value is not the first design."""
    import json

    from polyplan.config import map_from_data
    from polyplan.pipeline import STAGES, RunContext, compute

    text = (PKG.parent / "maps" / "fig2.yaml").read_text()
    import yaml
    data = yaml.safe_load(text)
    data["gains"]["K_V"] = [0.05]  # two cells too deep: one refinement round
    data["simulation"]["random_starts"] = 2
    cfg = map_from_data(data, tmp_path / "fig2.yaml")
    values = compute(cfg, "report", RunContext())
    assert values["refine"].rounds >= 1
    for name, stage in STAGES.items():
        if name == "deform":
            continue
        up = {r: values[r] for r in stage.requires}
        settings = stage.settings(cfg)
        files = stage.files(settings, values[name], up)
        folder = tmp_path / name
        folder.mkdir()
        for fname, content in files.items():
            (folder / fname).write_bytes(content)
        if name == "report":
            (tmp_path / "report.md").write_bytes(values[name])
        back = stage.load(folder)
        again = stage.files(settings, back, up)
        a, b = _data_files(files), _data_files(again)
        assert sorted(a) == sorted(b), name
        for fname in a:
            if fname.endswith(".json"):
                ja, jb = json.loads(a[fname]), json.loads(b[fname])
                assert ja == jb, (name, fname)
            elif fname.endswith(".npz"):
                assert _npz_arrays(a[fname]) == _npz_arrays(b[fname]), (name, fname)
            else:
                assert a[fname] == b[fname], (name, fname)


# ------------------------------------------------------------- the robot models

#: A comparison of the dynamics order with a number (``order == 1``, ``["order"] != 2``,
#: ``2 == order``): a fork on the model that should be a lookup in ``polyplan.models``.
ORDER_FORK = re.compile(r"""\border\b["'\]]*\s*[!=]=\s*\d|\d\s*[!=]=\s*[\w.\[\]"']*\border\b""")
#: Where a fork on the order may stay: the models themselves (``config.py`` asks the model
#: what the map must give: its gains, bounds, designs).
ORDER_FORKS_ALLOWED = ("models/",)
#: Forks left elsewhere (none).
ORDER_FORKS_LEFT = 0


def test_no_module_outside_the_models_forks_on_the_dynamics_order():
    """Issue 8: outside ``polyplan/models/`` no module branches on ``order == 1 / 2`` (the
    map validation included); it asks the model (``model_for(order)``)."""
    found = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG).as_posix()
        if rel.startswith(ORDER_FORKS_ALLOWED):
            continue
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if ORDER_FORK.search(line):
                found.append(f"{rel}:{i}: {line.strip()}")
    assert ORDER_FORK.search('if ctrl.order == 1:') and ORDER_FORK.search('d["order"] != 2')
    assert len(found) <= ORDER_FORKS_LEFT, "\n".join(found)


def _accepted_orders() -> list[int]:
    from pydantic import ValidationError

    from polyplan.config import DynamicsSpec

    out = []
    for order in range(-1, 8):
        for extra in ({}, {"velocity_bound": 1.0}):
            try:
                DynamicsSpec.model_validate({"order": order, **extra})
            except ValidationError:
                continue
            out.append(order)
            break
    return out


def test_every_order_config_accepts_has_a_model_and_a_certificate():
    from polyplan.certify import CERTIFICATES
    from polyplan.config import DynamicsSpec
    from polyplan.models import MODELS, Model, chain_orders, model_for

    orders = _accepted_orders()
    assert orders == [1, 2]
    assert chain_orders() == orders
    for order in orders:
        model = model_for(order)
        assert isinstance(model, Model) and model.order == order and model.by_order
    # every named model (dynamics.model) is registered by its key and has a certificate
    assert sorted(MODELS) == ["double_integrator", "single_integrator", "unicycle"]
    for key, model in MODELS.items():
        assert model.key == key and model_for(key) is model
        assert DynamicsSpec.model_validate(
            {"model": key, "velocity_bound": 1.0} if model.velocity is not None else
            {"model": key, "lookahead": 0.1, "v_max": 1.0, "omega_max": 1.0}
            if key == "unicycle" else {"model": key}).robot is model
        assert model in CERTIFICATES, f"no certificate evaluator for {model}"
        # the layout: the position first, then the velocity (if any), parts of 2
        assert model.position == slice(0, 2)
        assert model.state_dim == 2 * len(model.parts) == len(model.state_labels)
        assert (model.velocity is None) == (model.parts == ("x",))
        assert model.hands_off <= (model.velocity is not None)
        assert pickle.loads(pickle.dumps(model)) is model and copy.deepcopy(model) is model
    with pytest.raises(ValueError, match="no robot model of order 3"):
        model_for(3)


@pytest.mark.parametrize("order", [1, 2])
def test_the_models_designs_are_the_ones_config_accepts(order):
    """``Model.designs`` (which the paper stage and the summaries read) agree with what the
    map validation accepts for that order, and the default design is one of them."""
    import yaml

    from polyplan.config import SynthesisSpec, map_from_data
    from polyplan.errors import ConfigError
    from polyplan.models import model_for

    model = model_for(order)
    name = "fig2.yaml" if order == 1 else "fig2-order2.yaml"
    base = yaml.safe_load((PKG.parent / "maps" / name).read_text())
    assert base["dynamics"].get("order", 1) == order
    assert SynthesisSpec().design_for(order) in model.designs
    for design in ("paper", "margin", "handoff"):
        data = {**base, "synthesis": {**base.get("synthesis", {}), "design": design}}
        for key in ("landmark_error", "velocity_error", "margin_fraction"):
            if design != "margin":
                data["synthesis"].pop(key, None)
        try:
            map_from_data(data, PKG.parent / "maps" / name)
            accepted = True
        except ConfigError:
            accepted = False
        assert accepted == (design in model.designs), design


def _small_cell():
    from polyplan.cellspec import cell_spec

    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.5], [0.0, 1.5]])
    return cell_spec(0, square, "exit", 1, None, 1)


@pytest.mark.parametrize("order", [1, 2])
def test_each_models_closed_loop_matches_a_direct_computation(order):
    """On a small cell with random gains: the model's closed loop ``(M, c)`` (FORMULATION 6)
    gives the field of the dynamics written out here (``xdot = u``, or ``xdot = v``,
    ``vdot = u``, with ``u = sum_j k_j (y_j - x)`` or ``sum_j K1_j (y_j - x) + K2 v``), and
    the model's feedback law (the export's) is that ``u``."""
    from polyplan.models import model_for

    model = model_for(order)
    spec = _small_cell()
    Y = spec.landmarks
    m = len(Y)
    rng = np.random.default_rng(order)
    if order == 1:
        stored = {"k": rng.uniform(0.1, 1.0, m)}
    else:
        stored = {"K1": rng.normal(size=(2, 2 * m)), "K2": rng.normal(size=(2, 2))}
    gains = model.gains(stored)
    M, c = model.closed_loop(spec, gains)
    assert M.shape == (model.state_dim, model.state_dim) and c.shape == (model.state_dim,)
    for _ in range(5):
        x = rng.uniform([0, 0], [2, 1.5])
        v = rng.normal(size=2)
        if order == 1:
            u = sum(stored["k"][j] * (Y[j] - x) for j in range(m))
            z, zdot = x, u
        else:
            K1, K2 = stored["K1"], stored["K2"]
            u = sum(K1[:, 2 * j:2 * j + 2] @ (Y[j] - x) for j in range(m)) + K2 @ v
            z, zdot = np.concatenate([x, v]), np.concatenate([v, u])
        np.testing.assert_allclose(M @ z + c, zdot, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose((M @ z + c)[model.input_rows], u, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(model.velocity_of(z, zdot), z[2:] if order == 2 else u)
        np.testing.assert_array_equal(model.start_state(x, v if order == 2 else None), z)
        law = model.law_input(gains, Y, x, v if order == 2 else None)
        np.testing.assert_allclose(law, u, rtol=1e-12, atol=1e-12)
    # the stored keys are the model's, and the LP's blocks unpack to them
    assert tuple(stored) == model.gain_keys
    blocks = {"k": stored.get("k"), "K1": stored.get("K1", np.zeros(1)).ravel(),
              "K2": stored.get("K2", np.zeros(1)).ravel()}
    back = model.stored_gains(blocks.__getitem__)
    assert list(back) == list(model.gain_keys)
    for key in model.gain_keys:
        np.testing.assert_array_equal(back[key], stored[key])


def test_the_models_import_neither_casadi_nor_matplotlib():
    import subprocess
    import sys

    code = ("import sys, polyplan.models, polyplan.synthesis.problem; "
            "print('casadi' in sys.modules, 'matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=PKG.parent)
    assert out.stdout.split() == ["False", "False"]


def test_a_new_model_needs_no_change_to_the_map_validation(monkeypatch):
    """Issue 8: the map's rules for a model (its gains and their lengths, its bounds, its
    designs and default design) are the model's attributes: registering a model of a new
    order is all the validation needs (here a copy of the single integrator as order 3)."""
    from pydantic import ValidationError

    from polyplan import models
    from polyplan.config import MapSpec
    from polyplan.models.single_integrator import SingleIntegrator

    class Third(SingleIntegrator):
        order = 3
        name = "test model"
        gain_lengths = {"K_h": 1, "K_V": 1, "K_vel": 2}
        uses_bounds = ("input_bound", "velocity_bound")
        needs_bounds = {"velocity_bound": " (test)"}

    base = {"environment": {"boundary": [[0, 0], [1, 0], [1, 1]]},
            "objective": {"kind": "stabilize", "goal": [0.5, 0.2]},
            "gains": {"K_h": [1.0], "K_V": [0.02], "K_vel": [1.0, 2.0]}}

    def check(data):
        try:
            MapSpec.model_validate(data)
            return None
        except ValidationError as err:
            from polyplan.config import first_error

            return str(first_error(err, MapSpec))

    assert "dynamics.order: must be 1 or 2, got 3" in check({**base, "dynamics": {"order": 3}})
    monkeypatch.setitem(models.MODELS, 3, Third())
    assert "order 3 needs 'velocity_bound' (test)" in check({**base, "dynamics": {"order": 3}})
    ok = {**base, "dynamics": {"order": 3, "velocity_bound": 1.0}}
    assert check(ok) is None
    assert MapSpec.model_validate(ok).synthesis.design_for(3) == "margin"
    assert "gains.K_vel: order 3 needs 2 value(s), got 1" in check(
        {**ok, "gains": {**base["gains"], "K_vel": [1.0]}})
    assert "gains.K_vel: is only used with dynamics.order 2 or 3" in check(
        {**base, "gains": {**base["gains"], "K_vel": [1.0]}})
    assert "the handoff design is for dynamics.order 2; order 3 uses 'margin'" in check(
        {**ok, "synthesis": {"design": "handoff"}})
    assert "dynamics.order: must be 1 or 2 or 3, got 4" in check({**base, "dynamics": {"order": 4}})
