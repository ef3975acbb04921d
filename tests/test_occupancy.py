"""Occupancy-grid maps (environment.occupancy, polyplan/occupancy.py): real image files
written by Pillow (P2 by hand: Pillow writes binary PGM only), read back through load_map
and the CLI."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely
from click.testing import CliRunner
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from PIL import Image
from shapely import affinity
from shapely.geometry import Point, Polygon, box

from polyplan.cli import main
from polyplan.config import load_map
from polyplan.errors import ConfigError, GeometryError

pytest.importorskip("rasterio")

ROOT = Path(__file__).resolve().parents[1]
FREE, OCC, UNK = 0, 1, 2  # labels of the tests' grids
GREY = {FREE: 254, OCC: 0, UNK: 205}  # map_saver's grey levels
SETTINGS = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])


# ------------------------------------------------------------------------- helpers


def _write_image(path: Path, pixels: np.ndarray, fmt: str) -> str:
    """``pixels`` (row 0 at the top) as an image file; ``fmt``: p5, p2, png, png16, p5-16,
    la (grey + alpha: ``pixels`` is (rows, cols, 2)), rgb."""
    if fmt == "p2":
        name = path.with_suffix(".pgm")
        top = 65535 if pixels.max() > 255 else 255
        lines = [f"P2\n# written by test_occupancy\n{pixels.shape[1]} {pixels.shape[0]}\n{top}"]
        lines += [" ".join(str(int(v)) for v in row) for row in pixels]
        name.write_text("\n".join(lines) + "\n")
        return name.name
    if fmt in ("p5", "p5-16"):
        name = path.with_suffix(".pgm")
    else:
        name = path.with_suffix(".png")
    if fmt in ("png16", "p5-16"):
        img = Image.fromarray(pixels.astype(np.uint16))  # mode I;16
    elif fmt == "la":
        img = Image.fromarray(pixels.astype(np.uint8), mode="LA")
    elif fmt == "rgb":
        img = Image.fromarray(pixels.astype(np.uint8), mode="RGB")
    else:
        img = Image.fromarray(pixels.astype(np.uint8), mode="L")
    img.save(name)
    return name.name


def _grid_yaml(folder: Path, image: str, res: float, origin=(0.0, 0.0, 0.0), **keys) -> str:
    meta = {"image": image, "resolution": res, "origin": list(origin), **keys}
    text = "".join(f"{k}: {v}\n" for k, v in meta.items())
    (folder / "grid.yaml").write_text(text)
    return "grid.yaml"


def _map(folder: Path, goal, *, starts=(), radius=0.0, env_extra: str = "",
         name: str = "m.yaml") -> Path:
    p = folder / name
    goal = (float(goal[0]), float(goal[1]))
    starts = [(float(a), float(b)) for a, b in starts]
    p.write_text(
        "environment: {occupancy: grid.yaml" + env_extra + "}\n"
        f"objective: {{kind: stabilize, goal: [{goal[0]!r}, {goal[1]!r}]}}\n"
        "dynamics: {order: 1, input_bound: 1.0}\n"
        "gains: {K_h: [1.0], K_V: [0.02]}\n"
        f"robot: {{radius: {radius!r}}}\n"
        f"simulation: {{starts: {[list(s) for s in starts]}}}\n")
    return p


def _to_world(local, res_rows: int, origin):
    """Grid-local coordinates (metres from the lower-left corner) -> world."""
    x0, y0, yaw = origin
    return affinity.translate(affinity.rotate(local, yaw, origin=(0, 0), use_radians=True),
                              x0, y0)


def _world_point(u, v, origin):
    x0, y0, yaw = origin
    c, s = math.cos(yaw), math.sin(yaw)
    return (x0 + c * u - s * v, y0 + s * u + c * v)


def _rasterize(local: Polygon, rows: int, cols: int, res: float) -> np.ndarray:
    """Labels of a grid: FREE inside ``local`` (pixel centres), OCC elsewhere."""
    c, r = np.meshgrid(np.arange(cols), np.arange(rows))
    u, v = (c + 0.5) * res, (rows - r - 0.5) * res
    return np.where(shapely.contains_xy(local, u, v), FREE, OCC).astype(np.uint8)


def _grey(labels: np.ndarray) -> np.ndarray:
    out = np.empty(labels.shape, dtype=np.uint8)
    for k, g in GREY.items():
        out[labels == k] = g
    return out


def _cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


# ------------------------------------------------------------------ round trips


@st.composite
def _room(draw):
    """A random star-shaped room with 0-3 convex holes (grid-local metres), a
    resolution, and a real map's origin and yaw."""
    R = draw(st.floats(2.0, 20.0))
    n = draw(st.integers(5, 9))
    jitter = np.array(draw(st.lists(st.floats(-0.3, 0.3), min_size=n, max_size=n)))
    angles = 2 * math.pi * (np.arange(n) + jitter) / n
    radii = np.array(draw(st.lists(st.floats(0.75, 1.0), min_size=n, max_size=n)))
    pixels_per_r = draw(st.floats(40.0, 80.0))  # holes of 5 to 10 pixels radius
    res = R / pixels_per_r
    k = draw(st.integers(0, 3))
    turn = draw(st.floats(0, 2 * math.pi))
    centre = np.array([R + 4 * res, R + 4 * res])
    outer = centre + np.c_[radii * np.cos(angles), radii * np.sin(angles)] * R
    holes = []
    for j in range(k):
        a = turn + 2 * math.pi * j / 3
        c = centre + 0.38 * R * np.array([math.cos(a), math.sin(a)])
        m = draw(st.integers(3, 6))
        rot = draw(st.floats(0, 2 * math.pi))
        t = rot + 2 * math.pi * np.arange(m) / m
        holes.append(c + 0.12 * R * np.c_[np.cos(t), np.sin(t)])
    origin = (draw(st.floats(-50, 50)), draw(st.floats(-50, 50)), draw(st.floats(-math.pi, math.pi)))
    return Polygon(outer, holes), res, origin, centre


@settings(SETTINGS, max_examples=60)
@given(_room(), st.sampled_from(["p5", "png"]), st.sampled_from([0.0, 0.5, 1.0, 2.0]))
def test_random_rooms_round_trip(tmp_path_factory, room, fmt, simplify_px):
    """Within 1.5 pixels at the default tolerance (one pixel) and below: rasterizing moves
    a wall by up to sqrt(2)/2 pixel, and a tolerance below about 1.3 pixels keeps the
    pixel edges. A larger tolerance moves walls by up to 0.974 of it on top."""
    local, res, origin, centre = room
    holes = [Polygon(h) for h in local.interiors]
    # a valid room whose holes keep 4 pixels from the walls and from each other
    assume(local.is_valid and all(local.exterior.distance(h) > 4 * res for h in holes))
    assume(all(a.distance(b) > 4 * res for i, a in enumerate(holes) for b in holes[i + 1:]))
    folder = tmp_path_factory.mktemp("room")
    side = int(math.ceil(max(local.bounds[2:]) / res)) + 4
    rows = cols = side
    labels = _rasterize(local, rows, cols, res)
    image = _write_image(folder / "grid", _grey(labels), fmt)
    _grid_yaml(folder, image, res, origin)
    goal = _world_point(*centre, origin)
    cfg = load_map(_map(folder, goal, env_extra=f", simplify: {simplify_px * res!r}"))
    env = cfg.environment
    world = _to_world(local, rows, origin)
    got = env.polygon
    # the same obstacles: holes that touch at a point (an obstacle of pixels pinched at a
    # corner is two rings) are one obstacle
    obstacles = shapely.union_all([Polygon(h.vertices).buffer(1e-6 * res, quad_segs=1)
                                   for h in env.holes])
    assert len(getattr(obstacles, "geoms", [obstacles] if env.holes else [])) == len(world.interiors)
    # every ring read is within 1.5 pixels of its ring drawn, both ways (densified: the
    # distance between the lines, not only between their vertices)
    bound = (1.5 if simplify_px <= 1 else math.sqrt(2) / 2 + 0.974 * simplify_px) * res
    assert _hausdorff(world.exterior, Polygon(env.boundary).exterior) <= bound
    parts = list(getattr(obstacles, "geoms", [obstacles])) if env.holes else []
    for h in world.interiors:
        assert min(_hausdorff(h, p.exterior) for p in parts) <= bound
    outer = Polygon(env.boundary)
    for h in env.holes:
        assert outer.contains(Polygon(h.vertices))
    # the free space read lies inside the free pixels (no wall moved out of an obstacle)
    free_pixels = _pixels(labels == FREE, res)
    assert _to_world(free_pixels, rows, origin).buffer(1e-9 * res * side).contains(got)


def _hausdorff(a, b) -> float:
    return float(shapely.hausdorff_distance(a, b, densify=0.05))


def _pixels(mask: np.ndarray, res: float):
    """The union of the pixels of ``mask`` (grid-local metres), from runs along the rows."""
    rows = mask.shape[0]
    boxes = []
    for r in range(rows):
        row = np.r_[False, mask[r], False].astype(np.int8)
        starts, ends = np.nonzero(np.diff(row) == 1)[0], np.nonzero(np.diff(row) == -1)[0]
        boxes += [box(a * res, (rows - r - 1) * res, b * res, (rows - r) * res)
                  for a, b in zip(starts, ends, strict=True)]
    return shapely.union_all(boxes)


def test_simplification_keeps_walls_within_the_tolerance(tmp_path):
    """A round room (a staircase of pixels): simplified, it has far fewer vertices, lies
    inside the free pixels, and holds every point farther than the tolerance from them."""
    res, rows = 0.1, 120
    local = Point(6.0, 6.0).buffer(5.0, quad_segs=64)
    labels = _rasterize(local, rows, rows, res)
    _grid_yaml(tmp_path, _write_image(tmp_path / "grid", _grey(labels), "p5"), res)
    free = _pixels(labels == FREE, res)
    for tol in (0.05, 0.1, 0.2, 0.3):
        cfg = load_map(_map(tmp_path, (6.0, 6.0), env_extra=f", simplify: {tol}"))
        got = cfg.environment.polygon
        assert free.buffer(1e-9).contains(got)
        assert got.buffer(1e-9).contains(free.buffer(-tol, quad_segs=16))
        if tol >= 0.2:  # two pixels straighten a staircase; one pixel cannot (map-format.md)
            assert len(cfg.environment.boundary) < 0.5 * len(free.exterior.coords)


# ------------------------------------------------------------------------ noise


@SETTINGS
@given(st.lists(st.tuples(st.integers(1, 8), st.integers(1, 8), st.booleans()),
                min_size=1, max_size=8, unique_by=lambda t: t[:2]))
def test_noise_below_min_obstacle_area_is_dropped(tmp_path_factory, specks):
    """Lone pixels and pairs (1-2 pixels' area) go; a 6 x 6 pixel obstacle stays; with
    min_obstacle_area 0 every speck is an obstacle."""
    folder = tmp_path_factory.mktemp("noise")
    res, n = 0.1, 80
    labels = np.full((n, n), FREE, dtype=np.uint8)
    labels[[0, -1], :] = labels[:, [0, -1]] = OCC
    labels[60:66, 60:66] = OCC
    specks = [(6 * r, 6 * c, pair) for r, c, pair in specks]  # apart, off the 6 x 6 one
    for r, c, pair in specks:
        labels[r, c] = OCC
        if pair:
            labels[r, c + 1] = OCC
    _grid_yaml(folder, _write_image(folder / "grid", _grey(labels), "p5"), res)
    goal = (7.45, 0.55)  # (row 74, col 74): free
    cfg = load_map(_map(folder, goal))
    assert len(cfg.environment.holes) == 1
    notes = " ".join(cfg.environment.notes)
    assert f"{len(specks)} obstacle(s) smaller than min_obstacle_area" in notes
    cfg0 = load_map(_map(folder, goal, env_extra=", min_obstacle_area: 0"))
    assert len(cfg0.environment.holes) == 1 + len(specks)


# ------------------------------------------------------------------------- gaps


def _two_rooms(gap_px: int, res: float) -> np.ndarray:
    """Two rooms side by side, 60 x 40 pixels each, joined by a gap of ``gap_px`` pixels in
    the wall (4 pixels thick) between them."""
    rows, cols = 44, 128
    labels = np.full((rows, cols), OCC, dtype=np.uint8)
    labels[2:-2, 2:62] = FREE
    labels[2:-2, 66:-2] = FREE
    top = rows // 2 - gap_px // 2
    labels[top:top + gap_px, 62:66] = FREE
    return labels


@SETTINGS
@given(st.integers(1, 8), st.floats(0.02, 0.1), st.floats(0.55, 3.0), st.booleans())
def test_a_gap_narrower_than_the_robot_never_connects(tmp_path_factory, gap_px, res, over, simp):
    """Gap width w, robot radius r with 2r > w: the room beyond the gap is dropped (after
    the erosion: simplification off or on), and a start there is refused."""
    folder = tmp_path_factory.mktemp("gap")
    w = gap_px * res
    r = over * w  # 2 r > w
    labels = _two_rooms(gap_px, res)
    _grid_yaml(folder, _write_image(folder / "grid", _grey(labels), "p5"), res)
    rows = labels.shape[0]
    goal = (30 * res, (rows / 2) * res)  # in the left room
    beyond = (98 * res, (rows / 2) * res)  # in the right room
    extra = "" if simp else ", simplify: 0"
    if r >= 20 * res:  # the robot does not fit in a room at all: not the case tested
        return
    cfg = load_map(_map(folder, goal, radius=r, env_extra=extra))
    free = cfg.environment.polygon
    assert free.distance(Point(beyond)) > r
    assert free.bounds[2] <= 62 * res + 1e-9
    with pytest.raises(GeometryError, match="simulation.starts"):
        load_map(_map(folder, goal, radius=r, starts=[beyond], env_extra=extra))


def test_a_gap_wider_than_the_robot_connects(tmp_path):
    res, gap_px = 0.05, 12  # 0.6 m
    labels = _two_rooms(gap_px, res)
    _grid_yaml(tmp_path, _write_image(tmp_path / "grid", _grey(labels), "p5"), res)
    rows = labels.shape[0]
    cfg = load_map(_map(tmp_path, (30 * res, rows / 2 * res), radius=0.2,
                        starts=[(98 * res, rows / 2 * res)]))
    assert cfg.environment.polygon.contains(Point(98 * res, rows / 2 * res))


# ------------------------------------------------------------------ encodings


def _layout() -> np.ndarray:
    """A room with a shelf (occupied), an unknown patch and unknown beyond the walls."""
    labels = np.full((50, 70), UNK, dtype=np.uint8)
    labels[3:-3, 3:-3] = OCC
    labels[5:-5, 5:-5] = FREE
    labels[15:22, 20:45] = OCC
    labels[30:38, 50:58] = UNK
    return labels


def _encodings(labels):
    """(format, pixels, map_server keys) triples that all mean ``labels``."""
    grey = _grey(labels).astype(np.int64)
    g16 = np.where(labels == FREE, 65535 - 257, np.where(labels == OCC, 0, 205 * 257))
    raw = np.where(labels == FREE, 0, np.where(labels == OCC, 100, 255))
    alpha = np.dstack([grey, np.full(grey.shape, 255)])
    alpha_unknown = np.dstack([np.where(labels == UNK, 254, grey),
                               np.where(labels == UNK, 0, 255)])
    return [
        ("p5", grey, {}),
        ("p2", grey, {}),
        ("png", grey, {}),
        ("p5", 255 - grey, {"negate": 1}),
        ("png", 255 - grey, {"negate": "true"}),
        ("png16", g16, {}),
        ("p5-16", g16, {}),
        ("p2", g16, {}),
        ("p5", grey, {"mode": "scale"}),
        ("la", alpha, {"mode": "trinary"}),
        ("la", alpha_unknown, {"mode": "scale"}),
        ("rgb", np.dstack([grey, grey, grey]), {}),
        ("p5", raw, {"mode": "raw"}),
        ("png", raw, {"mode": "raw", "negate": 1}),  # raw ignores negate
    ]


def test_every_encoding_reads_the_same(tmp_path):
    labels = _layout()
    origin = (2.0, -3.0, 0.4)
    res = 0.1
    goal = _world_point(10 * res, (50 - 10) * res, origin)
    first = None
    for i, (fmt, pixels, keys) in enumerate(_encodings(labels)):
        folder = tmp_path / f"e{i}"
        folder.mkdir()
        image = _write_image(folder / "grid", pixels, fmt)
        _grid_yaml(folder, image, res, origin, **keys)
        env = load_map(_map(folder, goal)).environment
        assert len(env.holes) == 2, (fmt, keys)
        if first is None:
            first = env.polygon
        else:
            assert first.symmetric_difference(env.polygon).area < 1e-9, (fmt, keys)


def test_unknown_is_not_free_and_yaw_is_honoured(tmp_path):
    """The unknown patch is a hole; a quarter turn of the origin turns the map about it."""
    labels = _layout()
    res = 0.1
    _grid_yaml(tmp_path, _write_image(tmp_path / "grid", _grey(labels), "png"), res,
               (1.0, 2.0, math.pi / 2))
    # pixel (row 10, col 10): local (1.05, 3.95) -> world (1 - 3.95, 2 + 1.05)
    env = load_map(_map(tmp_path, (1.0 - 3.95, 2.0 + 1.05))).environment
    patch = _world_point(54 * res, (50 - 34) * res, (1.0, 2.0, math.pi / 2))  # unknown
    assert not env.polygon.contains(Point(patch))
    assert env.polygon.bounds == pytest.approx((1.0 - 4.5, 2.0 + 0.5, 1.0 - 0.5, 2.0 + 6.5),
                                               abs=2 * res)


# ------------------------------------------------------------------- bad input


def _good(folder: Path) -> Path:
    labels = _layout()
    _grid_yaml(folder, _write_image(folder / "grid", _grey(labels), "p5"), 0.1)
    return _map(folder, (1.0, 4.0))


def _bad_cases(folder: Path):
    """(name, map path, words in the error) for every bad input."""
    base = _good(folder)
    cases = []

    def variant(name, grid_text=None, image_bytes=None, goal=(1.0, 4.0), extra=""):
        d = folder / name
        d.mkdir()
        for f in folder.glob("grid.*"):
            (d / f.name).write_bytes(f.read_bytes())
        if grid_text is not None:
            (d / "grid.yaml").write_text(grid_text)
        if image_bytes is not None:
            (d / "grid.pgm").write_bytes(image_bytes)
        return _map(d, goal, env_extra=extra)

    g = "image: grid.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n"
    cases.append(("missing image", variant("a", grid_text=g.replace("grid.pgm", "nope.pgm")),
                  ["environment.occupancy (grid.yaml): image", "'nope.pgm' not found"]))
    cases.append(("unreadable image", variant("b", image_bytes=b"P5\nthis is no image\n"),
                  ["grid.yaml): image", "not a readable PGM or PNG image"]))
    cases.append(("mode", variant("c", grid_text=g + "mode: fancy\n"),
                  ["grid.yaml): mode", "trinary"]))
    cases.append(("occupied_thresh", variant("d", grid_text=g + "occupied_thresh: 1.5\n"),
                  ["grid.yaml): occupied_thresh", "must be in [0, 1]"]))
    cases.append(("free_thresh", variant("e", grid_text=g + "free_thresh: 0.7\n"),
                  ["grid.yaml): free_thresh", "must be below occupied_thresh"]))
    cases.append(("negate", variant("f", grid_text=g + "negate: 2\n"),
                  ["grid.yaml): negate", "must be 0 or 1"]))
    cases.append(("origin", variant("f2", grid_text=g.replace("[0, 0, 0]", "[0, 0]")),
                  ["grid.yaml): origin", "a pose is [x, y, yaw], got [0, 0]"]))
    cases.append(("unknown key", variant("f3", grid_text=g + "negat: 1\n"),
                  ["grid.yaml)", "unknown key 'negat'", "did you mean 'negate'?"]))
    cases.append(("no resolution", variant("f4", grid_text=g.replace("resolution: 0.1\n", "")),
                  ["grid.yaml): resolution", "missing required key"]))
    cases.append(("occupied goal", variant("g", goal=(2.55, 3.15)),
                  ["objective.goal", "occupied pixel (row 18, column 25", "(2.55, 3.15)"]))
    cases.append(("unknown goal", variant("h", goal=(5.35, 1.55)),
                  ["objective.goal", "unknown pixel (row 34, column 53"]))
    cases.append(("outside", variant("i", goal=(50.0, 1.0)),
                  ["objective.goal", "outside the occupancy grid"]))
    tiny = np.full((20, 20), OCC, dtype=np.uint8)
    tiny[8:12, 8:12] = FREE
    d = folder / "j"
    d.mkdir()
    _grid_yaml(d, _write_image(d / "grid", _grey(tiny), "p5"), 0.1)
    cases.append(("component too small", _map(d, (1.0, 1.0), env_extra=", simplify: 0"),
                  ["environment.occupancy", "less than the smallest allowed"]))
    cases.append(("missing grid yaml", _map(variant_dir(folder, "k"), (1.0, 4.0)),
                  ["environment.occupancy", "'grid.yaml' not found"]))
    cases.append(("simplify without occupancy", _geometry_map(folder),
                  ["environment", "'simplify' is only used with 'occupancy'"]))
    cases.append(("negative simplify", variant("l", extra=", simplify: -1"),
                  ["environment.simplify", ">= 0"]))
    assert base.is_file()
    return cases


def variant_dir(folder: Path, name: str) -> Path:
    d = folder / name
    d.mkdir()
    return d


def _geometry_map(folder: Path) -> Path:
    p = folder / "poly.yaml"
    p.write_text("environment: {boundary: [[0, 0], [4, 0], [4, 4], [0, 4]], simplify: 0.1}\n"
                 "objective: {kind: stabilize, goal: [1, 1]}\n"
                 "gains: {K_h: [1.0], K_V: [0.02]}\n")
    return p


def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path):
    (tmp_path / "maps").mkdir()
    cases = _bad_cases(tmp_path / "maps")
    for name, path, words in cases:
        for cmd in (["validate", path], ["run", path, "--out", tmp_path / "out"]):
            r = _cli(*cmd)
            assert r.exit_code == 2, (name, cmd[0], r.output)
            lines = r.stderr.strip().splitlines()
            assert len(lines) == 1, (name, r.stderr)
            for w in words:
                assert w in lines[0], (name, w, lines[0])
            assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir()), name


def test_missing_rasterio_is_one_line(tmp_path, monkeypatch):
    path = _good(tmp_path)
    monkeypatch.setitem(sys.modules, "rasterio", None)
    monkeypatch.setitem(sys.modules, "rasterio.features", None)
    with pytest.raises(ConfigError, match=r"needs the rasterio package \(pip install "
                                          r"'polyplan\[occupancy\]'\)") as err:
        load_map(path)
    assert "\n" not in str(err.value)


# ------------------------------------------------------------ the shipped example


def test_warehouse_is_generated_and_reads_as_documented():
    import subprocess

    grid = ROOT / "maps" / "grids" / "warehouse.pgm"
    before = grid.read_bytes()
    cfg = load_map(ROOT / "maps" / "warehouse.yaml")
    env = cfg.environment
    notes = " ".join(env.notes)
    assert "8 obstacle(s) smaller than min_obstacle_area" in notes
    assert "unknown (not free)" in notes
    # the side room behind the one-pixel gap is not part of the free space
    assert env.polygon.distance(Point(18.5, 2.0)) > 0.5
    assert env.backdrop is not None and max(env.backdrop.shape) <= 1200
    # the generator is deterministic: the committed image is what it writes
    subprocess.run([sys.executable, str(ROOT / "maps" / "tools" / "make_warehouse.py")],
                   check=True, capture_output=True, cwd=ROOT)
    assert grid.read_bytes() == before


def test_figures_draw_the_grid_under_the_cells(tmp_path):
    from polyplan import plots
    from polyplan.geometry.decompose import decompose

    cfg = load_map(_good(tmp_path))
    env = cfg.environment
    fig = plots.cells_figure(env, decompose(env, "auto", cfg.objective.goal), "m")
    images = fig.axes[0].get_images()
    assert len(images) == 1 and images[0].get_array().shape == (50, 70)


def test_image_size_limit_is_one_line(tmp_path, monkeypatch):
    from polyplan import occupancy

    path = _good(tmp_path)
    monkeypatch.setattr(occupancy, "MAX_PIXELS", 1000)
    r = _cli("validate", path)
    assert r.exit_code == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "image: 'grid.pgm': 70 x 50 pixels; the limit is 1000" in r.stderr
