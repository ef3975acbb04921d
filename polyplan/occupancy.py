"""Occupancy grids (``environment.occupancy``): a ROS ``map_server`` map -> room and obstacles.

The map_server YAML (schema: :class:`polyplan.config.OccupancyFileSpec`) names an image
(PGM P2/P5 or PNG, 8- or 16-bit, read with Pillow), its ``resolution`` (map units per
pixel) and the ``origin`` ``[x, y, yaw]``: the pose of the lower-left corner of the
lower-left pixel; the grid is rotated by ``yaw`` about it. Row 0 of the image is the top.

Pixels are classified as map_server does (:func:`classify`): a value ``p`` of an 8-bit
image gives the occupancy ``occ = (255 - p) / 255`` (``p / 255`` with ``negate``; 65535
for 16-bit images); a pixel is *occupied* if ``occ > occupied_thresh``, *free* if
``occ < free_thresh`` and *unknown* otherwise. ``mode: scale`` also makes every pixel
that is not fully opaque unknown (the PNG's alpha); ``mode: raw`` reads the value itself
as the occupancy in percent (0 free ... 100 occupied, above 100 unknown: 255 is ROS's
-1) and ignores ``negate``, as map_server's raw mode does.

**Unknown is not free**: the free space is the union of the free pixels, polygonized
exactly along the pixel edges by rasterio's ``features.shapes`` (4-connected, in world
coordinates through the grid's affine transform). Then (:func:`free_space`):

1. obstacles (8-connected groups of occupied or unknown pixels that do not touch the
   grid's edge: the holes of the free space) of area below ``min_obstacle_area`` are made
   free (sensor noise);
2. the free component that holds the keep point (the goal, the first patrol waypoint;
   the largest otherwise) is kept, the others are dropped and reported;
3. it is simplified conservatively (:func:`simplify_inside`): the result lies inside the
   free pixels and contains every point farther than ``simplify`` from a non-free
   pixel: no wall moves into the free space by more than the tolerance, and none moves
   out of it at all. When that would remove fewer than 10% of the vertices (judged by
   Douglas-Peucker on the pixel polygon first; a tolerance below about 1.3 pixels removes
   none: a one-pixel step lies half a pixel off its chord), the exact pixel polygon is
   kept instead.

The robot's radius is applied afterwards (``geometry/robot.py``), and the part of the
shrunk space that holds the goal is taken *after* that erosion, so a gap narrower than
the robot never connects two regions.
"""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ConfigError, GeometryError

#: Largest image read (pixels): 10,000 x 10,000 (a 500 m floor at 5 cm).
MAX_PIXELS = 100_000_000
IMAGE_SUFFIXES = (".pgm", ".png")
#: Largest image file read (bytes).
MAX_IMAGE_BYTES = 256 * 1024 * 1024
#: Longest side of the grid image kept for the figures (a larger one is decimated).
BACKDROP_PIXELS = 1200
FREE, OCCUPIED, UNKNOWN = 0, 1, 2
#: The simplification's shrink and Douglas-Peucker tolerance, as fractions of ``simplify``
#: (:func:`simplify_inside`: DP < SHRINK, sqrt(2) SHRINK + DP <= 1).
SHRINK, DP = 0.42, 0.38
#: The simplified polygon is used only with at most this fraction of the pixel polygon's
#: vertices; otherwise the exact pixel edges are kept (:func:`free_space`).
KEEP_EXACT = 0.9
_LABELS = {FREE: "free", OCCUPIED: "occupied", UNKNOWN: "unknown"}


@dataclass(frozen=True)
class Backdrop:
    """The grid image for the figures: grey levels (decimated to at most
    :data:`BACKDROP_PIXELS` per side, row 0 at the top) as base64 text (so that the
    stages' settings hash it as one string), and where it lies in the world."""

    shape: tuple[int, int]  # rows, columns of ``pixels``
    pixels: str  # base64 of the uint8 grey levels (0 black .. 255 white)
    width: float  # world size of the whole grid (columns x resolution)
    height: float  # rows x resolution
    origin: tuple[float, float, float]  # x, y, yaw of the lower-left corner

    def array(self) -> np.ndarray:
        return np.frombuffer(base64.b64decode(self.pixels), dtype=np.uint8).reshape(self.shape)


@dataclass(frozen=True)
class Grid:
    """A classified grid: ``labels`` (FREE/OCCUPIED/UNKNOWN, row 0 at the top) and its
    pose in the world."""

    labels: np.ndarray  # (rows, cols) uint8
    resolution: float
    origin: tuple[float, float, float]
    image: str  # the image file as named in the map_server YAML (for messages)
    grey: np.ndarray  # (rows, cols) uint8, for the figures

    @property
    def transform(self):
        """rasterio's affine transform: (column, row) of pixel corners -> world (x, y)."""
        from affine import Affine

        x0, y0, yaw = self.origin
        r, c, s = self.resolution, math.cos(yaw), math.sin(yaw)
        h = self.labels.shape[0]
        return Affine(r * c, r * s, x0 - s * r * h, r * s, -r * c, y0 + c * r * h)

    def pixel_of(self, point) -> tuple[int, int] | None:
        """The (row, column) of the pixel holding ``point``, ``None`` outside the grid."""
        x0, y0, yaw = self.origin
        dx, dy = float(point[0]) - x0, float(point[1]) - y0
        c, s = math.cos(yaw), math.sin(yaw)
        u, v = c * dx + s * dy, -s * dx + c * dy  # grid-local, from the lower-left corner
        rows, cols = self.labels.shape
        col, row = u / self.resolution, rows - v / self.resolution
        if not (0 <= row < rows and 0 <= col < cols):
            return None
        return int(row), int(col)

    def centre(self, row: int, col: int) -> tuple[float, float]:
        x0, y0, yaw = self.origin
        u, v = (col + 0.5) * self.resolution, (self.labels.shape[0] - row - 0.5) * self.resolution
        c, s = math.cos(yaw), math.sin(yaw)
        return (x0 + c * u - s * v, y0 + s * u + c * v)

    def backdrop(self) -> Backdrop:
        step = max(1, math.ceil(max(self.grey.shape) / BACKDROP_PIXELS))
        small = np.ascontiguousarray(self.grey[::step, ::step])
        rows, cols = self.labels.shape
        return Backdrop(tuple(int(n) for n in small.shape),
                        base64.b64encode(small.tobytes()).decode("ascii"),
                        cols * self.resolution, rows * self.resolution,
                        tuple(float(v) for v in self.origin))


# ------------------------------------------------------------------------- the image


def read_image(path: Path, rel: str) -> tuple[np.ndarray, np.ndarray | None, int]:
    """The grey levels of an image (colour channels averaged), its alpha channel (or
    ``None``) and its largest value (255 or 65535)."""
    import warnings

    from PIL import Image, UnidentifiedImageError

    try:
        # the size is checked here, from the header, against polyplan's own limit (not by
        # changing Pillow's, which other code shares)
        with warnings.catch_warnings(), Image.open(path) as im:
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            if im.size[0] * im.size[1] > MAX_PIXELS:
                raise ConfigError(f"'{rel}': {im.size[0]} x {im.size[1]} pixels; the limit is "
                                  f"{MAX_PIXELS}", where="image")
            im.load()
            mode = im.mode
            if mode == "P":
                im = im.convert("RGBA" if "transparency" in im.info else "RGB")
                mode = im.mode
            if mode == "1":
                im = im.convert("L")
                mode = "L"
            a = np.asarray(im)
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError,
            Image.DecompressionBombError):
        raise ConfigError(f"'{rel}': not a readable PGM or PNG image", where="image") from None
    if a.size == 0:
        raise ConfigError(f"'{rel}': an empty image", where="image")
    alpha = None
    if mode in ("L", "LA", "RGB", "RGBA"):
        top = 255
        if mode in ("LA", "RGBA"):
            alpha = a[..., -1]
            a = a[..., :-1]
        if a.ndim == 3:
            a = np.rint(a.astype(np.float64).mean(axis=2))
    elif mode.startswith("I"):  # 16-bit grey (Pillow reads it as I;16 or I)
        top = 65535
        if a.min() < 0 or a.max() > top:
            raise ConfigError(f"'{rel}': values outside 0..65535", where="image")
    else:
        raise ConfigError(f"'{rel}': image mode {mode} is not supported (grey, RGB(A) or "
                          "16-bit grey)", where="image")
    return np.asarray(a), alpha, top


def classify(values: np.ndarray, alpha: np.ndarray | None, top: int, *, mode: str,
             negate: bool, occupied_thresh: float, free_thresh: float) -> np.ndarray:
    """FREE / OCCUPIED / UNKNOWN per pixel, as map_server reads the image (module doc)."""
    v = values.astype(np.float64)
    if mode == "raw":
        occ = v / 100.0
        labels = np.full(v.shape, UNKNOWN, dtype=np.uint8)
        known = v <= 100
    else:
        occ = v / top if negate else (top - v) / top
        labels = np.full(v.shape, UNKNOWN, dtype=np.uint8)
        known = np.ones(v.shape, dtype=bool)
        if mode == "scale" and alpha is not None:
            known &= alpha >= (255 if alpha.dtype == np.uint8 else alpha.max())
    labels[known & (occ > occupied_thresh)] = OCCUPIED
    labels[known & (occ < free_thresh)] = FREE
    return labels


def read_grid(spec, image_path: Path) -> Grid:
    """The classified grid of a validated map_server YAML (``OccupancyFileSpec``)."""
    values, alpha, top = read_image(image_path, spec.image)
    labels = classify(values, alpha, top, mode=spec.mode, negate=bool(spec.negate),
                      occupied_thresh=spec.occupied_thresh, free_thresh=spec.free_thresh)
    grey = (labels == FREE) * 254 + (labels == UNKNOWN) * 205  # map_saver's grey levels
    return Grid(labels, spec.resolution, tuple(spec.origin), spec.image, grey.astype(np.uint8))


def check_point(grid: Grid, point, where: str) -> None:
    """A point the map must hold (goal, start, waypoint) lies on a free pixel."""
    from .geometry.polygon import fmt_point

    px = grid.pixel_of(point)
    if px is None:
        raise GeometryError(f"point {fmt_point(point)} is outside the occupancy grid "
                            f"'{grid.image}'", where=where)
    label = int(grid.labels[px])
    if label != FREE:
        raise GeometryError(
            f"point {fmt_point(point)} is on an {_LABELS[label]} pixel (row {px[0]}, column "
            f"{px[1]}; centre {fmt_point(grid.centre(*px))}) of '{grid.image}'; only free "
            "pixels are free space", where=where)


# -------------------------------------------------------------------- the polygons


def drop_small_obstacles(free: np.ndarray, min_pixels: float) -> tuple[np.ndarray, int, int]:
    """``free`` with every obstacle of fewer than ``min_pixels`` pixels made free: an
    obstacle is a connected group of pixels that are not free (8-connected: the holes of
    the 4-connected free space) that does not touch the grid's edge. Also: how many were
    dropped, and their pixels (scipy ``ndimage.label``)."""
    from scipy import ndimage

    labels, n = ndimage.label(~free, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return free, 0, 0
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    small = sizes < min_pixels
    small[0] = False
    edge = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    small[edge] = False
    if not small.any():
        return free, 0, 0
    return free | small[labels], int(small.sum()), int(sizes[small].sum())


def polygonize(grid: Grid, free: np.ndarray | None = None) -> list:
    """The free pixels (``free``, default: the grid's) as shapely polygons with holes,
    exact along the pixel edges, in world coordinates (rasterio ``features.shapes``,
    4-connected)."""
    from rasterio import features
    from shapely.geometry import Polygon

    free = grid.labels == FREE if free is None else free
    if not free.any():
        return []
    shapes = features.shapes(free.view(np.uint8), mask=free, connectivity=4,
                             transform=grid.transform)
    return [Polygon(g["coordinates"][0], g["coordinates"][1:]) for g, _ in shapes]


def simplify_inside(free, tol: float, keep=None):
    """``free`` (a polygon of pixels: every corner a right angle) simplified: inside
    ``free`` and holding every point farther than ``tol`` from its boundary.

    ``free`` is shrunk by ``e = 0.42 tol`` with mitred corners (for right-angled corners:
    the walls grow by a square of half-side ``e``, so every point left is at least ``e``
    from a wall, and none is dropped that is farther than ``sqrt(2) e`` from one);
    simplified by Douglas-Peucker with tolerance ``d = 0.38 tol`` (each new edge lies
    within ``d < e`` of the shrunk boundary, so the result stays inside ``free``); made
    valid; and cut with ``free`` itself should any part still leave the free pixels
    (round-off, a collapsed ring). So no wall moves out of an obstacle, and every point
    farther than ``sqrt(2) e + d = 0.974 tol`` from a wall stays. The part that holds
    ``keep`` is returned (the largest without ``keep``; ``None`` if nothing is left)."""
    import shapely
    from shapely.geometry import Point

    if tol <= 0:
        return free
    inner = free.buffer(-SHRINK * tol, join_style="mitre", mitre_limit=2.0)
    out = shapely.make_valid(shapely.simplify(inner, DP * tol, preserve_topology=False))
    shapely.prepare(free)
    if not free.contains(out):
        out = shapely.make_valid(shapely.intersection(out, free))
    parts = [g for g in getattr(out, "geoms", [out]) if g.geom_type == "Polygon" and not g.is_empty]
    if not parts:
        return None
    if keep is not None:
        p = Point(keep)
        return min(parts, key=lambda g: g.distance(p))
    return max(parts, key=lambda g: g.area)


@dataclass(frozen=True)
class FreeSpace:
    """The free component kept (a shapely polygon, simplified) and what was dropped."""

    polygon: object
    notes: tuple[str, ...]


def free_space(grid: Grid, *, simplify: float, min_obstacle_area: float,
               keep=None, min_area: float) -> FreeSpace:
    """The free component of the grid for the map (module docstring, steps 1-3)."""
    import shapely
    from shapely.geometry import Point

    free = grid.labels == FREE
    if not free.any():
        raise GeometryError(f"'{grid.image}' has no free pixel", where="environment.occupancy")
    free, n_small, small_pixels = drop_small_obstacles(
        free, min_obstacle_area / grid.resolution ** 2)
    small_area = small_pixels * grid.resolution ** 2
    polys = polygonize(grid, free)
    total = sum(p.area for p in polys)
    if keep is not None:
        p = Point(keep)
        kept = min(polys, key=lambda g: g.distance(p))
    else:
        kept = max(polys, key=lambda g: g.area)
    others = [g for g in polys if g is not kept]
    pixels = int((grid.labels == FREE).sum())
    notes = [f"occupancy grid '{grid.image}': {grid.labels.shape[1]} x {grid.labels.shape[0]} "
             f"pixels at {grid.resolution:g}, {pixels} free ({_pct(pixels, grid.labels.size)}), "
             f"{int((grid.labels == UNKNOWN).sum())} unknown (not free)",
             f"{n_small} obstacle(s) smaller than min_obstacle_area {min_obstacle_area:.6g} "
             f"dropped (area {small_area:.6g})"]
    notes.append(f"kept the free component with {'the goal' if keep is not None else 'the largest area'}: "
                 f"area {kept.area:.6g} of {total:.6g}; dropped {len(others)} other "
                 f"component(s) of area {sum(g.area for g in others):.6g}")
    n_before = _n_vertices(kept)
    # Douglas-Peucker on the pixel polygon itself (cheap) tells whether the shrunk one
    # would lose enough vertices; if not, the exact polygon is kept without the shrink
    # (which is always sound: it is the free pixels themselves)
    quick = shapely.simplify(kept, DP * simplify, preserve_topology=False) if simplify > 0 else kept
    if shapely.get_num_coordinates(quick) > KEEP_EXACT * shapely.get_num_coordinates(kept):
        region = kept
        few = simplify > 0
    else:
        region = simplify_inside(kept, simplify, keep)
        few = region is not None and _n_vertices(region) > KEEP_EXACT * n_before
    if few:
        # too little gained: a tolerance below about 1.3 pixels removes no corner of a pixel
        # polygon (a one-pixel step is half a pixel off its chord), and only shrank it
        notes.append(f"simplify {simplify:.6g} would remove too few of the {n_before} vertices: "
                     "the exact pixel edges are kept (walls not moved; two pixels or more "
                     "straighten staircases)")
        region = kept
    elif region is not None and kept.area - region.area > 0:
        notes.append(f"simplification (walls moved into the free space by at most "
                     f"{simplify:.6g}) took area {kept.area - region.area:.6g}, including "
                     "any part cut off by gaps narrower than the tolerance")
    if region is None or region.area < min_area:
        got = 0.0 if region is None else region.area
        raise GeometryError(
            f"the free component {'with the goal ' if keep is not None else ''}has area "
            f"{got:.6g} after simplification, less than the smallest allowed ({min_area:.6g}: "
            f"25 pixels); the grid's largest free component has area "
            f"{max(g.area for g in polys):.6g}", where="environment.occupancy")
    notes.append(f"free space: {n_before} -> {_n_vertices(region)} vertices, "
                 f"{len(region.interiors)} obstacle(s), area {region.area:.6g}")
    return FreeSpace(region, tuple(notes))


def _n_vertices(p) -> int:
    return len(p.exterior.coords) - 1 + sum(len(r.coords) - 1 for r in p.interiors)


def _pct(a: int, b: int) -> str:
    return f"{100.0 * a / b:.1f}%" if b else "0%"
