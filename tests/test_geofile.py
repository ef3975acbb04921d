"""Geometry files: GeoJSON FeatureCollections (room + named obstacles), 3-D coordinates,
WKT, DXF; the file must stay in the map's folder; every problem is one line, exit 2."""

from __future__ import annotations

import itertools
import json
import os
import textwrap

import numpy as np
import pytest
from click.testing import CliRunner

import polyplan
from polyplan import geofile
from polyplan.cli import main

ROOM = [[0, 0], [20, 0], [20, 10], [0, 10], [0, 0]]
PILLAR = [[4, 4], [6, 4], [6, 6], [4, 6], [4, 4]]
DESK = [[12, 3], [16, 3], [16, 5], [12, 5], [12, 3]]
SECRET = "SECRET-TOKEN-4711"


def _feature(coords, **props):
    return {"type": "Feature", "properties": props or None,
            "geometry": {"type": "Polygon", "coordinates": [coords]}}


def _collection(*features):
    return {"type": "FeatureCollection", "features": list(features)}


def _map(folder, geometry: str, objective="{kind: patrol, around: pillar}", name="m.yaml"):
    p = folder / name
    p.write_text(textwrap.dedent(f"""
        environment: {{geometry: '{geometry}'}}
        objective: {objective}
        gains: {{K_h: [1.0], K_V: [0.02]}}
        """))
    return p


def _validate(path, *flags):
    return CliRunner().invoke(main, [*flags, "validate", str(path)])


def _one_line_error(r, path, *parts):
    """Exit 2, exactly one stderr line naming the map file and the YAML path."""
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith(f"error: {path}: environment.geometry"), r.stderr
    for p in parts:
        assert p in r.stderr, r.stderr
    assert SECRET not in r.stderr


def test_feature_collection_room_and_named_obstacles(tmp_path):
    feats = [_feature(PILLAR, name="pillar"), _feature(ROOM), _feature(DESK, name="desk")]
    envs = []
    for perm in itertools.permutations(feats):  # the room is the largest, in any order
        (tmp_path / "plan.geojson").write_text(json.dumps(_collection(*perm)))
        m = polyplan.load_map(_map(tmp_path, "plan.geojson"))
        env = m.config.environment
        envs.append(env)
        assert sorted(h.name for h in env.holes) == ["desk", "pillar"]
        assert env.area == pytest.approx(200 - 4 - 8)
    assert all(np.array_equal(e.boundary, envs[0].boundary) for e in envs)
    d = polyplan.synthesize(m)
    assert d.certified and d.plan.around == "pillar"


def test_role_room_and_unnamed_obstacles(tmp_path):
    # role: room picks the room even when an obstacle is listed first; unnamed holes are
    # hole<i> by position (skipping names in use); MultiPolygon obstacles: one hole a part
    parts = {"type": "Feature", "properties": {"name": "bins"},
             "geometry": {"type": "MultiPolygon",
                          "coordinates": [[[[8, 1], [9, 1], [9, 2], [8, 2], [8, 1]]],
                                          [[[8, 7], [9, 7], [9, 8], [8, 8], [8, 7]]]]}}
    data = _collection(_feature(PILLAR), _feature(DESK, role="obstacle"), parts,
                       _feature(ROOM, role="room"))
    (tmp_path / "a.geojson").write_text(json.dumps(data))
    m = polyplan.load_map(_map(tmp_path, "a.geojson", "{kind: stabilize, goal: [19, 9]}"))
    assert [h.name for h in m.config.environment.holes] == ["hole0", "hole1", "bins-1", "bins-2"]
    two = _collection(_feature(ROOM, role="room"), _feature(ROOM, role="room"))
    (tmp_path / "b.geojson").write_text(json.dumps(two))
    p = _map(tmp_path, "b.geojson")
    _one_line_error(_validate(p), p,
                    "environment.geometry (b.geojson): features[1].properties.role: a second room")


@pytest.mark.parametrize("doc,expected", [
    (_collection(_feature(ROOM), {"type": "Feature", "properties": {"name": "x"}, "geometry": None}),
     "environment.geometry (g.geojson): features[1] (x).geometry: the feature has no geometry "
     "(null)"),
    ({"type": "Feature", "properties": {}, "geometry": None},
     "environment.geometry (g.geojson): geometry: the feature has no geometry (null)"),
    (_collection(_feature(ROOM), _feature(PILLAR, name="p"), _feature(DESK, name="p")),
     "features[2] (p).properties.name: the same name as features[1] (p); hole names must be "
     "unique"),
    (_collection(_feature(ROOM), _feature(PILLAR, name=SECRET + " !")),
     "features[1].properties.name: a hole name must be letters"),
    (_collection(_feature(ROOM), _feature(PILLAR, role=SECRET)),
     "features[1].properties.role: must be 'room' or 'obstacle'"),
    (_collection(_feature(ROOM), {"type": "Feature", "properties": {},
                                  "geometry": {"type": "LineString", "coordinates": [[0, 0], [1, 1]]}}),
     "features[1].geometry: a LineString; only Polygon and MultiPolygon"),
    (_collection(_feature(ROOM), {"type": "Feature", "properties": {},
                                  "geometry": {"type": SECRET, "coordinates": []}}),
     "features[1].geometry: not a GeoJSON geometry type"),
    (_collection(_feature([[0, 0], [1, 0], [SECRET, 1], [0, 0]])),
     "features[0].geometry.coordinates[0][2]: coordinates must be finite numbers"),
    (_collection(_feature([[0, 0], [1, 0]])),
     "features[0].geometry.coordinates[0]: a ring needs at least 3 positions, got 2"),
    (_collection(), "environment.geometry (g.geojson): features: a FeatureCollection needs a "
                    "non-empty 'features' list"),
    ({"type": "MultiPolygon", "coordinates": [[ROOM], [PILLAR]]},
     "environment.geometry (g.geojson): a MultiPolygon of 2 parts; the room is one polygon"),
    ([SECRET], "not a GeoJSON object"),
])
def test_geojson_errors_are_one_line(tmp_path, doc, expected):
    (tmp_path / "g.geojson").write_text(json.dumps(doc))
    p = _map(tmp_path, "g.geojson")
    _one_line_error(_validate(p), p, expected)


def test_parse_errors_never_echo_the_file(tmp_path):
    for fname, content, expected in [
        ("bad.geojson", '{"type": "Feature", ' + SECRET, "not valid JSON (line 1, column 21"),
        ("bad.wkt", f"POLYGON (({SECRET}))", "environment.geometry (bad.wkt): not valid WKT"),
        ("bin.geojson", b"\xff\xfe\x00" + SECRET.encode(),
         "environment.geometry (bin.geojson): not UTF-8 text"),
        ("bad.dxf", f"0\nSECTION\n{SECRET}\n", "environment.geometry (bad.dxf): not a readable DXF file"),
        ("pts.wkt", "POINT (1 2)", "environment.geometry (pts.wkt): must hold one POLYGON, found Point"),
        ("x.txt", SECRET, "'x.txt': unknown format '.txt' (known: .geojson, .json, .wkt, .dxf)"),
    ]:
        f = tmp_path / fname
        f.write_bytes(content if isinstance(content, bytes) else content.encode())
        p = _map(tmp_path, fname)
        _one_line_error(_validate(p), p, expected)


def test_three_d_coordinates_are_dropped_with_one_warning(tmp_path):
    room3 = [[x, y, 1.5] for x, y in ROOM]
    (tmp_path / "z.geojson").write_text(json.dumps(_collection(_feature(room3),
                                                               _feature(PILLAR, name="pillar"))))
    p = _map(tmp_path, "z.geojson")
    r = _validate(p)
    assert r.exit_code == 0, r.output
    assert r.stderr == (f"warning: {tmp_path / 'z.geojson'}: z coordinates dropped from 5 "
                        "point(s) (polyplan maps are planar)\n")
    with pytest.warns(polyplan.GeometryWarning, match="z coordinates dropped from 5 point"):
        m = polyplan.load_map(p)
    assert m.config.environment.boundary.shape == (4, 2)
    (tmp_path / "z.wkt").write_text("POLYGON Z ((0 0 1, 20 0 1, 20 10 1, 0 10 1, 0 0 1), "
                                    "(4 4 0, 6 4 0, 6 6 0, 4 6 0, 4 4 0))")
    with pytest.warns(polyplan.GeometryWarning, match="z coordinates dropped from 10 point"):
        m = polyplan.load_map(_map(tmp_path, "z.wkt", "{kind: patrol, around: hole0}"))
    assert [h.name for h in m.config.environment.holes] == ["hole0"]


def test_geometry_must_stay_in_the_map_folder(tmp_path):
    maps = tmp_path / "maps"
    maps.mkdir()
    (tmp_path / "outside.geojson").write_text(json.dumps(_collection(
        _feature(ROOM), _feature(PILLAR, name="pillar"))))
    cases = [
        ("../outside.geojson", "'../outside.geojson': resolves to"),
        (str(tmp_path / "outside.geojson"), "an absolute path; a geometry file is named relative"),
    ]
    os.symlink(tmp_path / "outside.geojson", maps / "link.geojson")
    cases.append(("link.geojson", "'link.geojson': resolves to"))
    for geometry, expected in cases:
        p = _map(maps, geometry)
        _one_line_error(_validate(p), p, expected, "--allow-geometry-outside")
        r = _validate(p, "--allow-geometry-outside")
        assert r.exit_code == 0, r.output
        with pytest.raises(polyplan.ConfigError, match="allow_geometry_outside"):
            polyplan.load_map(p)
        assert polyplan.load_map(p, allow_geometry_outside=True).config.environment.holes
    # inside the folder, through a subfolder and a '..' that stays inside: fine
    (maps / "sub").mkdir()
    (maps / "in.geojson").write_text((tmp_path / "outside.geojson").read_text())
    assert _validate(_map(maps, "sub/../in.geojson")).exit_code == 0
    os.symlink("in.geojson", maps / "inner-link.geojson")
    assert _validate(_map(maps, "inner-link.geojson")).exit_code == 0
    # a symlink loop, a folder, a missing file
    os.symlink(maps / "loop2.geojson", maps / "loop1.geojson")
    os.symlink(maps / "loop1.geojson", maps / "loop2.geojson")
    for geometry, expected in [("loop1.geojson", "'loop1.geojson': a symlink loop"),
                               ("sub", "'sub': not a regular file"),
                               ("nope.geojson", "file 'nope.geojson' not found")]:
        p = _map(maps, geometry)
        _one_line_error(_validate(p), p, expected)


def test_file_size_limit(tmp_path, monkeypatch):
    (tmp_path / "big.geojson").write_text(json.dumps(_collection(_feature(ROOM))) + " " * 2000)
    monkeypatch.setattr(geofile, "MAX_BYTES", 1000)
    p = _map(tmp_path, "big.geojson")
    _one_line_error(_validate(p), p, "'big.geojson': 2", "bytes; the limit for a geometry file is 1000 bytes")


def test_dxf_closed_polylines(tmp_path):
    ezdxf = pytest.importorskip("ezdxf")
    doc = ezdxf.new()
    msp = doc.modelspace()
    msp.add_lwpolyline([tuple(p) for p in PILLAR[:-1]], close=True, dxfattribs={"layer": "pillar"})
    msp.add_lwpolyline([tuple(p) for p in ROOM[:-1]], close=True)
    msp.add_lwpolyline([tuple(p) for p in DESK[:-1]], close=True)
    msp.add_lwpolyline([(1, 1), (2, 2)])  # an open polyline: ignored
    msp.add_text("Room 1")
    doc.saveas(tmp_path / "plan.dxf")
    p = _map(tmp_path, "plan.dxf")
    r = _validate(p)
    assert r.exit_code == 0, r.output
    assert r.stderr.strip() == (f"warning: {tmp_path / 'plan.dxf'}: 2 entit(ies) ignored "
                                "(only closed polylines are read)")
    with pytest.warns(polyplan.GeometryWarning):
        m = polyplan.load_map(p)
    assert [h.name for h in m.config.environment.holes] == ["pillar", "hole1"]
    assert m.config.environment.area == pytest.approx(200 - 4 - 8)
    doc = ezdxf.new()
    doc.modelspace().add_lwpolyline([(0, 0, 0, 0, 0.5), (10, 0), (10, 10)], format="xyseb", close=True)
    doc.saveas(tmp_path / "arc.dxf")
    p = _map(tmp_path, "arc.dxf")
    _one_line_error(_validate(p), p, "environment.geometry (arc.dxf): entity 0 (LWPOLYLINE): has "
                    "arc segments (bulges)")


def _lab(tmp_path, desk_b, **props_b):
    room = _feature([[0, 0], [30, 0], [30, 20], [15, 20], [15, 30], [0, 30], [0, 0]],
                    role="room")
    doc = _collection(room, _feature(DESK, name="desk-a"), _feature(desk_b, **props_b))
    (tmp_path / "lab.geojson").write_text(json.dumps(doc))
    return _map(tmp_path, "lab.geojson", "{kind: stabilize, goal: [2, 2]}")


@pytest.mark.parametrize("desk_b, props, place, what", [
    # a reading error and the geometry checks' errors: one format, the feature's name
    # after its index, then the JSON path into the file
    ([[20, 3], [24, 3], [24, 5], [20, 5], [20, 3]], {"name": "desk-b", "role": "desk"},
     "features[2] (desk-b).properties.role", "must be 'room' or 'obstacle'"),
    ([[20, 3], [24, 5], [24, 3], [20, 5], [20, 3]], {"name": "desk-b"},
     "features[2] (desk-b).geometry.coordinates[0]", "intersects itself"),
    ([[13, 4], [17, 4], [17, 8], [13, 8], [13, 4]], {"name": "desk-b"},
     "features[2] (desk-b).geometry.coordinates[0]", "overlap"),
    ([[13, 4], [17, 4], [17, 8], [13, 8], [13, 4]], {},
     "features[2] (hole1).geometry.coordinates[0]", "overlap"),
])
def test_geojson_errors_have_one_format(tmp_path, desk_b, props, place, what):
    p = _lab(tmp_path, desk_b, **props)
    r = _validate(p)
    _one_line_error(r, p, f"environment.geometry (lab.geojson): {place}: ", what)
