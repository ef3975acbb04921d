"""Where concepts live (issue 8): checks that keep the layout honest."""

import re
from pathlib import Path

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
        files = stage.files(cfg, values[name], up)
        folder = tmp_path / name
        folder.mkdir()
        for fname, content in files.items():
            (folder / fname).write_bytes(content)
        if name == "report":
            (tmp_path / "report.md").write_bytes(values[name])
        back = stage.load(folder)
        again = stage.files(cfg, back, up)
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
