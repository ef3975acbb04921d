"""Figures: every figure function on a small map and on a generated ~2,000-cell map with a
bounded number of artists; legends, colorbars, axis labels; the `figures` section (every
requested format written by `polyplan run`, bad keys exit 2 naming the YAML path); huge
coordinates; a failing figure is a warning, not a failed run."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner
from matplotlib.collections import LineCollection
from matplotlib.quiver import Quiver

from polyplan import pipeline, plots
from polyplan.cli import main
from polyplan.config import load_map
from polyplan.geometry import RingInput, build_environment, decompose
from polyplan.planning import plan_stabilize

ROOT = Path(__file__).resolve().parents[1]
FIG2 = ROOT / "maps" / "fig2.yaml"
FIG7 = ROOT / "maps" / "fig7.yaml"


# ------------------------------------------------------------------------- fixtures


def _pillar_hall(k: int, offset: float = 0.0, unit: float = 10.0):
    """A square hall with a k x k grid of square pillars (about 3.1 k^2 cells)."""
    side = unit * (k + 1)
    outer = offset + np.array([(0, 0), (side, 0), (side, side), (0, side)], dtype=float)
    holes = []
    for i in range(k):
        for j in range(k):
            x, y = offset + unit * (i + 1) - 0.15 * unit, offset + unit * (j + 1) - 0.15 * unit
            holes.append(np.array([(x, y), (x + 0.3 * unit, y), (x + 0.3 * unit, y + 0.3 * unit),
                                   (x, y + 0.3 * unit)]))
    env = build_environment(RingInput("b", outer),
                            [RingInput(f"h{i}", h, f"p{i}") for i, h in enumerate(holes)])
    dec = decompose(env, "auto", (offset + side - 0.4 * unit, offset + side - 0.4 * unit))
    return env, dec, plan_stabilize(dec)


def _fake_loops(dec, order: int = 1):
    """A closed loop per cell that drives towards the goal (only the figure reads it)."""
    g = dec.vertices[dec.goal_vertex]
    if order == 1:
        return [SimpleNamespace(M=-np.eye(2), c=g.copy()) for _ in dec.cells]
    M = np.zeros((4, 4))
    M[:2, 2:] = np.eye(2)
    M[2:, :2] = -np.eye(2)
    c = np.concatenate([np.zeros(2), g])
    return [SimpleNamespace(M=M, c=c) for _ in dec.cells]


def _fake_sim(dec, n: int, order: int = 1):
    """``n`` straight trajectories from cell centroids to the goal; the last one failed."""
    g = dec.vertices[dec.goal_vertex]
    runs = []
    for i in range(n):
        s = plots.centroids(dec)[i % len(dec.cells)]
        t = np.linspace(0.0, 1.0, 50)
        z = s + np.outer(t, g - s)
        if order == 2:
            z = np.hstack([z, np.tile(g - s, (50, 1))])
        runs.append(SimpleNamespace(t=t, z=z, trajectory=SimpleNamespace(
            start=s, ok=i != n - 1)))
    return SimpleNamespace(runs=runs, order=order, map="fake", dynamics=None)


def _fake_variant(dec, label="scaled"):
    n = len(dec.cells)
    return SimpleNamespace(vertices=dec.vertices * 1.02 + 1.0, certified=list(range(n - 2)),
                           invalid={n - 1: "flipped"}, simulation=None, label=label)


@pytest.fixture(scope="module")
def fig2():
    cfg = load_map(FIG2)
    return cfg, pipeline.compute(cfg, "deform")


@pytest.fixture(scope="module")
def hall():
    env, dec, plan = _pillar_hall(26)
    assert 1800 <= len(dec.cells) <= 2600
    return env, dec, plan


def _all_figures(env, dec, plan, sim, ctrl, loops, variant):
    values = np.linspace(0.0, 1.0, len(dec.cells))
    values[0] = np.nan
    return {
        "cells": plots.cells_figure(env, dec, "m"),
        "plan": plots.plan_figure(env, dec, plan, "m"),
        "trajectories": plots.trajectories_figure(env, dec, plan, sim, "m"),
        "vector_field": plots.vector_field_figure(env, dec, ctrl, loops),
        "states": plots.states_figure(sim),
        "deformation": plots.deformation_figure(env, dec, plan, sim, variant, "m: scaled"),
        "value_map": plots.value_map_figure(env, dec, values, "rho_design", "m"),
    }


def _legend_labels(fig) -> list[str]:
    return [t.get_text() for ax in fig.axes if ax.get_legend() is not None
            for t in ax.get_legend().get_texts()]


def _unlabelled(fig, more_ok: bool = False) -> set[int]:
    """The cells the legend note lists as too small for their id (with ``more_ok``, also
    how many more it counts, as negative numbers)."""
    import re

    out = set()
    for s in _legend_labels(fig):
        if s.startswith("no room for the id of cell"):
            m = re.search(r" and (\d+) more$", s)
            assert more_ok or m is None, s
            if m:
                s = s[:m.start()]
                out |= {-k for k in range(1, int(m.group(1)) + 1)}
            out |= {int(x) for x in re.findall(r"\d+", s)}
    return out


def _arrows(fig) -> int:
    """Vector-field arrows (a quiver) and exit arrows (one compound patch of heads)."""
    return (sum(len(c.U) for ax in fig.axes for c in ax.collections if isinstance(c, Quiver))
            + len(plots.arrow_heads(fig)))


def _artists(ax) -> int:
    return len(ax.collections) + len(ax.patches) + len(ax.lines) + len(ax.texts)


# ---------------------------------------------------------------------------- tests


def test_small_map_figures_have_ids_labels_legend_and_render(fig2):
    cfg, v = fig2
    env, dec, plan, ctrl, sim = (cfg.environment, v["decompose"], v["plan"], v["synthesize"],
                                 v["simulate"])
    from polyplan.simulate import cell_loop

    loops = [cell_loop(ctrl, c) for c in ctrl.cells]
    variant = next(d for d in v["deform"].results if d.kind != "jitter").variants[-1]
    figs = _all_figures(env, dec, plan, sim, ctrl, loops, variant)
    n = len(dec.cells)
    for name, fig in figs.items():
        assert plots.to_png(fig)[:4] == b"\x89PNG", name
        if name == "states":
            assert fig.axes[-1].get_xlabel() == "t (time units)"
            assert all("map units" in ax.get_ylabel() for ax in fig.axes)
            continue
        ax = fig.axes[0]
        assert (ax.get_xlabel(), ax.get_ylabel()) == (plots.XLABEL, plots.YLABEL), name
        assert ax.get_aspect() == 1.0, name
        assert _legend_labels(fig), name
    # ids on every cell of a small map
    ids = {t.get_text() for t in figs["cells"].axes[0].texts}
    assert ids >= {str(c) for c in range(n)}
    assert not any("omitted" in s for s in _legend_labels(figs["cells"]))
    # the plan's arrows: one per exit cell
    assert _arrows(figs["plan"]) == sum(p.exit_face is not None for p in plan.cells)
    deform = plots.jitter_figure(next(d for d in v["deform"].results if d.kind == "jitter"), "m")
    assert deform.axes[0].get_xlabel() == "jitter radius (map units)"


def test_plan_legend_names_goal_exit_cycle_cells_arrows_and_adjacency(fig2):
    cfg, v = fig2
    labels = _legend_labels(plots.plan_figure(cfg.environment, v["decompose"], v["plan"], "m"))
    assert {"goal cell", "exit cell", "adjacency", "exit arrow", "goal"} <= set(labels)
    patrol = load_map(FIG7)
    pv = pipeline.compute(patrol, "plan")
    labels = _legend_labels(plots.plan_figure(patrol.environment, pv["decompose"], pv["plan"],
                                              "m"))
    assert {"cycle cell", "cycle exit arrow", "adjacency", "hole"} <= set(labels)
    assert "goal" not in labels


def test_large_map_figures_have_bounded_artists(hall):
    env, dec, plan = hall
    n = len(dec.cells)
    sim = _fake_sim(dec, 45)
    ctrl = SimpleNamespace(order=1, map="hall")
    figs = _all_figures(env, dec, plan, sim, ctrl, _fake_loops(dec), _fake_variant(dec))
    for name, fig in figs.items():
        for ax in fig.axes:
            # per-cell labels, arrows or patches would be thousands of artists
            assert len(ax.texts) <= plots.TRAJ_LABEL_LIMIT + 5, (name, len(ax.texts))
            assert _artists(ax) <= 80, (name, _artists(ax))
        assert _arrows(fig) <= plots.MAX_ARROWS, name
        if name != "states":
            assert any(f"cell ids omitted ({n:,} cells" in s for s in _legend_labels(fig)), name
    # the arrows are decimated but still cover the map
    assert 0.5 * plots.MAX_ARROWS <= _arrows(figs["plan"]) <= plots.MAX_ARROWS
    assert any("exit arrows of" in s for s in _legend_labels(figs["plan"]))
    assert 0.5 * plots.MAX_ARROWS <= _arrows(figs["vector_field"]) <= plots.MAX_ARROWS
    span = np.ptp(env.boundary, axis=0)
    assert np.all(np.ptp(plots.arrow_heads(figs["plan"]), axis=0) > 0.9 * span)
    for name in ("cells", "plan"):
        assert len(plots.to_png(figs[name])) > 1000


def test_spread_bounds_and_covers():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 100, (20000, 2))
    keep = plots.spread(pts, 500)
    assert 250 <= len(keep) <= 500 and len(set(keep)) == len(keep)
    sub = pts[keep]
    quad = (sub[:, 0] > 50).astype(int) * 2 + (sub[:, 1] > 50)
    counts = np.bincount(quad, minlength=4)  # every quadrant keeps about its share
    assert counts.min() >= 0.2 * len(keep)
    assert list(plots.spread(pts[:10], 500)) == list(range(10))
    # the one of highest priority is kept in its square
    pri = np.zeros(len(pts))
    best = int(np.argmin(np.hypot(*(pts - [50.3, 50.3]).T)))
    pri[best] = 1.0
    assert best in plots.spread(pts, 500, pri)
    # degenerate point sets: on a line, at one point
    line = np.column_stack([np.linspace(0, 1, 5000), np.full(5000, 7.0)])
    keep = plots.spread(line, 100)
    assert 90 <= len(keep) <= 100 and np.ptp(line[keep, 0]) > 0.95
    assert len(plots.spread(np.ones((5000, 2)), 100)) == 100


def test_more_than_ten_trajectories_get_distinct_styles(hall):
    env, dec, plan = hall
    sim = _fake_sim(dec, 45)
    fig = plots.trajectories_figure(env, dec, plan, sim, "m")
    paths = next(c for c in fig.axes[0].collections if isinstance(c, LineCollection))
    colors = [tuple(np.round(c, 6)) for c in paths.get_colors()]
    styles = [str(s) for s in paths.get_linestyles()]
    assert len(colors) == len(styles) == 45
    assert len(set(zip(colors, styles, strict=True))) == 45
    assert len(set(colors)) == 20
    assert "failure" in _legend_labels(fig)
    states = plots.states_figure(sim)
    lines = next(c for c in states.axes[0].collections if isinstance(c, LineCollection))
    assert [tuple(np.round(c, 6)) for c in lines.get_colors()] == colors


def test_colorbars_where_colour_carries_a_value(hall):
    env, dec, plan = hall
    fig = plots.vector_field_figure(env, dec, SimpleNamespace(order=2, map="hall"),
                                    _fake_loops(dec, order=2))
    assert len(fig.axes) == 2 and "|u|" in fig.axes[1].get_xlabel()
    vals = np.arange(len(dec.cells), dtype=float)
    vals[:3] = np.nan
    fig = plots.value_map_figure(env, dec, vals, "rho_design", "hall")
    assert len(fig.axes) == 2 and fig.axes[1].get_xlabel() == "rho_design"
    coll = fig.axes[0].collections[0]
    assert coll.get_clim() == (3.0, float(len(dec.cells) - 1))
    assert "no value (3 cells)" in _legend_labels(fig)
    with pytest.raises(ValueError, match="values for"):
        plots.value_map_figure(env, dec, vals[:-1], "rho_design", "hall")
    # no colorbar where colour carries no value
    assert len(plots.cells_figure(env, dec, "m").axes) == 1


def test_deformation_panels_share_limits(fig2):
    cfg, v = fig2
    dec = v["decompose"]
    variant = _fake_variant(dec)
    variant.vertices = dec.vertices * 1.5 + 20.0
    fig = plots.deformation_figure(cfg.environment, dec, v["plan"], v["simulate"], variant, "t")
    a, b = fig.axes[:2]
    assert a.get_xlim() == b.get_xlim() and a.get_ylim() == b.get_ylim()
    x0, x1 = a.get_xlim()
    y0, y1 = a.get_ylim()
    allv = np.vstack([dec.vertices, variant.vertices])
    assert x0 <= allv[:, 0].min() and allv[:, 0].max() <= x1
    assert y0 <= allv[:, 1].min() and allv[:, 1].max() <= y1
    assert {"not certified", "invalid deformation"} <= set(_legend_labels(fig))


@pytest.mark.parametrize("offset,unit", [(0.0, 1e8), (1e9, 10.0)])
def test_huge_coordinates_render(offset, unit):
    env, dec, plan = _pillar_hall(2, offset=offset, unit=unit)
    sim = _fake_sim(dec, 3)
    figs = _all_figures(env, dec, plan, sim, SimpleNamespace(order=1, map="huge"),
                        _fake_loops(dec), _fake_variant(dec))
    for name, fig in figs.items():
        data = plots.render(fig, ("png", "svg"), 130)
        assert data["png"][:4] == b"\x89PNG" and b"<svg" in data["svg"][:400], name
        assert len(data["png"]) < 5_000_000, name
    # the ids sit inside their cells
    fig = plots.cells_figure(env, dec, "m")
    texts = [t for t in fig.axes[0].texts if t.get_text().isdigit()]
    assert {int(t.get_text()) for t in texts} | _unlabelled(fig) == set(range(len(dec.cells)))
    lo, hi = env.boundary.min(axis=0), env.boundary.max(axis=0)
    for t in texts:
        x, y = t.get_position()
        assert lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]


def test_failing_figure_is_a_one_line_warning(capsys):
    def broken():
        raise ValueError("Image size of 1000000x10 pixels is too large.\nIt must be less")

    # a placeholder in every format (so that no report link is dead), and one warning line
    out = plots.figure_files("cells", broken, ("png", "svg"), 130, where="m")
    assert sorted(out) == ["cells.png", "cells.svg"] and out["cells.png"][:4] == b"\x89PNG"
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("warning: m: figure cells skipped: ValueError: Image size")
    ok = plots.figure_files("x", lambda: plots.sweep_figure(SimpleNamespace(
        name="s", variants=[SimpleNamespace(magnitude=0.5, certified=[0], total=2)]), "m"),
        ("png", "svg", "pdf"), 60)
    assert sorted(ok) == ["x.pdf", "x.png", "x.svg"]
    assert ok["x.pdf"][:4] == b"%PDF" and ok["x.png"][:4] == b"\x89PNG"


# ------------------------------------------------------------------------ the map file


def _map_with(tmp_path, figures: str, deformations: bool = False) -> Path:
    text = FIG2.read_text()
    if not deformations:
        text = text[:text.index("deformations:")]
    m = tmp_path / "fig2.yaml"
    m.write_text(text + f"figures: {figures}\n")
    return m


def test_run_writes_every_requested_format(tmp_path):
    m = _map_with(tmp_path, "{format: [png, svg, pdf], dpi: 60}", deformations=True)
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["run", str(m), "--out", str(out)])
    assert r.exit_code == 0, r.output
    d = out / "fig2"
    stems = {"decompose": ["cells"], "plan": ["plan"],
             "simulate": ["trajectories", "vector_field", "states"],
             "deform": ["squeeze-top", "shear", "jitter"]}
    magic = {"png": b"\x89PNG", "svg": b"<?xml", "pdf": b"%PDF"}
    for stage, names in stems.items():
        listed = json.loads((d / stage / "manifest.json").read_text())["files"]
        for stem in names:
            for fmt, head in magic.items():
                f = d / stage / f"{stem}.{fmt}"
                assert f.read_bytes()[:len(head)] == head, f
                assert f.name in listed
    # the dpi is applied to the PNG: 60 dpi is much smaller than the default 130
    from PIL import Image

    with Image.open(d / "plan" / "plan.png") as im:
        w60 = im.size[0]
    m2 = _map_with(tmp_path, "{format: [svg]}")
    out2 = tmp_path / "out2"
    assert CliRunner().invoke(main, ["run", str(m2), "--out", str(out2), "--until",
                                     "plan"]).exit_code == 0
    with Image.open(out2 / "fig2" / "plan" / "plan.png") as im:  # PNG always (the report)
        w130 = im.size[0]
    assert (out2 / "fig2" / "plan" / "plan.svg").is_file()
    assert not (out2 / "fig2" / "plan" / "plan.pdf").exists()
    assert 0.35 < w60 / w130 < 0.6
    # changing the formats reruns the figure stages (new files appear)
    m2.write_text(m2.read_text().replace("{format: [svg]}", "{format: [pdf]}"))
    r = CliRunner().invoke(main, ["run", str(m2), "--out", str(out2), "--until", "plan"])
    assert "[plan] ran" in r.stdout
    assert (out2 / "fig2" / "plan" / "plan.pdf").is_file()


def test_default_is_png_only_at_130_dpi(tmp_path):
    cfg = load_map(FIG2)
    assert cfg.spec.figures.format == ["png"] and cfg.spec.figures.dpi == 130
    stage = pipeline.STAGES["decompose"]
    files = stage.files(stage.settings(cfg), pipeline.compute(cfg, "decompose")[
        "decompose"], {})
    assert sorted(files) == ["cells.json", "cells.png", "summary.md"]


@pytest.mark.parametrize("figures,where,what", [
    ("{format: [png, jpg]}", "figures.format[1]", "must be 'png', 'svg' or 'pdf'"),
    ("{format: [svg, svg]}", "figures.format", "repeated format: svg"),
    ("{format: []}", "figures.format", "needs at least one"),
    ("{format: png}", "figures.format", "expected a list"),
    ("{dpi: 0}", "figures.dpi", "from 50 to 1200"),
    ("{dpi: 5000}", "figures.dpi", "from 50 to 1200"),
    ("{dpi: 2.5}", "figures.dpi", "expected an integer"),
    ("{dpi: true}", "figures.dpi", "expected an integer"),
    ("{formats: [png]}", "figures", "unknown key 'formats'"),
])
def test_bad_figures_section_is_exit_2_with_the_yaml_path(tmp_path, figures, where, what):
    m = _map_with(tmp_path, figures)
    r = CliRunner().invoke(main, ["run", str(m), "--out", str(tmp_path / "out")])
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"error: {m}: {where}: ") and what in lines[0], lines[0]
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------- issue 26: figures


def _failing_sim(dec, goal_cell: int, n: int = 3):
    """``n`` trajectories that all stop on barrier face 0 of ``goal_cell``, at the goal (the
    star's spot): a stand-in for a deformed map's simulation."""
    g = np.asarray(dec.goal, dtype=float)
    runs = []
    for i in range(n):
        s = plots.centroids(dec)[i]
        t = np.linspace(0.0, 2.0 + i, 30)
        z = s + np.outer(np.linspace(0, 1, 30), g - s)
        seg = SimpleNamespace(cell=goal_cell, end="barrier", z1=g.copy())
        runs.append(SimpleNamespace(t=t, z=z, trajectory=SimpleNamespace(
            start=list(s), ok=False, certified_start=True, segments=[seg], time=2.0 + i,
            status="failed", message=f"start ({s[0]:.4g}, {s[1]:.4g}): in cell {goal_cell} "
                                     f"the trajectory crosses barrier face 0 at t = {2.0 + i}")))
    ok = SimpleNamespace(t=np.linspace(0, 1, 5), z=np.tile(g, (5, 1)), trajectory=SimpleNamespace(
        start=list(g), ok=True, certified_start=True, segments=[], time=1.0, status="arrived",
        message=""))
    return SimpleNamespace(runs=[ok, *runs], order=1, map="fake", dynamics=None,
                           failed=runs and [r for r in runs])


def test_failed_trajectories_are_listed_with_start_cell_face_and_time(fig2):
    import dataclasses

    from polyplan import summaries

    cfg, v = fig2
    dec = v["decompose"]
    sim = _failing_sim(dec, dec.goal_cell)
    rows = summaries.failed_trajectories(sim)
    assert [f["index"] for f in rows] == [1, 2, 3]
    assert all(f["cell"] == dec.goal_cell and f["where"] == "face 0" for f in rows)
    assert [f["time"] for f in rows] == [2.0, 3.0, 4.0]
    rep = v["deform"]
    d = next(d for d in rep.results if d.kind != "jitter")
    bad = dataclasses.replace(d.variants[-1], simulation=sim)
    rep2 = dataclasses.replace(rep, results=[dataclasses.replace(d, variants=[bad])])
    text = summaries.deform_summary(rep2)
    assert "## Failed trajectories" in text and f"{bad.label}: 3 failed trajectories" in text
    s = sim.runs[1].trajectory.start
    assert f"| 1 | ({s[0]:.4g}, {s[1]:.4g}) | {dec.goal_cell} | face 0 | 2 |" in text
    # report.md embeds the deform summary
    from polyplan.report import report_md

    md = report_md(cfg, dec, v["plan"], v["synthesize"], v["check"], v["simulate"], "", rep2,
                   v["refine"])
    assert f"{bad.label}: 3 failed trajectories" in md and "| 1 | (" in md
    # the real fig2 run has no failure: no section
    assert "Failed trajectories" not in summaries.deform_summary(rep)


def test_deformation_figure_marks_failures_above_the_goal_star(fig2):
    cfg, v = fig2
    dec = v["decompose"]
    variant = _fake_variant(dec)
    variant.simulation = _failing_sim(dec, dec.goal_cell)
    fig = plots.deformation_figure(cfg.environment, dec, v["plan"], v["simulate"], variant, "t")
    ax = fig.axes[1]
    (marks,) = [c for c in ax.collections if c.get_gid() == "failure-marks"]
    assert len(marks.get_offsets()) == 3
    star = max(ln.get_zorder() for ln in ax.lines if ln.get_marker() == "*")
    assert marks.get_zorder() > star
    ids = {t.get_text() for t in ax.texts}
    assert {"#1", "#2", "#3"} <= ids
    # the ids sit off the star: their boxes do not overlap the star's marker box
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text

    r = FigureCanvasAgg(fig).get_renderer()
    fig.draw(r)
    g = ax.transData.transform(np.asarray(dec.goal, dtype=float))
    for t in ax.texts:
        if t.get_text().startswith("#"):
            bb = Text.get_window_extent(t, r)  # the id, not its leader line
            assert not (bb.x0 - 8 < g[0] < bb.x1 + 8 and bb.y0 - 8 < g[1] < bb.y1 + 8)
    assert any(s.startswith("failed trajectory (3)") for s in _legend_labels(fig))
    plots.to_png(fig)


def test_deformed_panel_draws_holes_grey_as_its_legend_says():
    env, dec, plan = _pillar_hall(2)
    variant = SimpleNamespace(vertices=dec.vertices * 1.02, certified=list(range(len(dec.cells))),
                              invalid={}, simulation=None, label="scaled")
    fig = plots.deformation_figure(env, dec, plan, None, variant, "t")
    ax = fig.axes[1]
    (holes,) = [p for p in ax.patches if p.get_gid() == "deformed-holes"]
    from matplotlib.colors import to_hex

    assert to_hex(holes.get_facecolor()) == plots._HOLE
    legend = [p for p in fig.axes[1].get_legend().legend_handles if p.get_label() == "hole"]
    assert to_hex(legend[0].get_facecolor()) == plots._HOLE
    # one hole per pillar, each about the pillar's (scaled) area
    path = holes.get_path()
    assert sum(1 for c in path.codes if c == path.MOVETO) == len(env.holes)


def _label_boxes(fig):
    """Per axes: the cell ids' text boxes (display pixels, drawn), the goal star's box and the
    other texts' boxes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    r = FigureCanvasAgg(fig).get_renderer()
    fig.draw(r)
    out = []
    for ax in fig.axes:
        labels = [t for t in ax.texts if t.get_gid() == "cell-label"]
        if not labels:
            continue
        half = 0.5 * plots.GOAL_MS * fig.dpi / 72.0
        stars = [ax.transData.transform(np.column_stack(ln.get_data()))[0] for ln in ax.lines
                 if ln.get_marker() == "*"]
        others = [t.get_window_extent(r) for t in ax.texts if t.get_gid() != "cell-label"]
        out.append((ax, labels, [t.get_window_extent(r) for t in labels],
                    [(s[0] - half, s[1] - half, s[0] + half, s[1] + half) for s in stars], others))
    return out


def _meet(a, b) -> bool:
    ax0, ay0, ax1, ay1 = a if isinstance(a, tuple) else (a.x0, a.y0, a.x1, a.y1)
    bx0, by0, bx1, by1 = b if isinstance(b, tuple) else (b.x0, b.y0, b.x1, b.y1)
    tol = 0.5  # pixels
    return ax0 < bx1 - tol and bx0 < ax1 - tol and ay0 < by1 - tol and by0 < ay1 - tol


def _assert_labels_apart(fig, dec, what):
    import shapely

    found = _label_boxes(fig)
    assert found, what
    for _ax, labels, boxes, stars, others in found:
        for i, a in enumerate(boxes):
            for b in boxes[i + 1:]:
                assert not _meet(a, b), (what, labels[i].get_text())
            for s in stars:
                assert not _meet(a, s), (what, "goal star", labels[i].get_text())
            for o in others:
                assert not _meet(a, o), (what, "text", labels[i].get_text())
        for t in labels:  # each id inside its own cell
            assert shapely.Polygon(dec.cell_vertices(int(t.get_text()))).contains(
                shapely.Point(t.get_position())), (what, t.get_text())
        ids = {int(t.get_text()) for t in labels}
        rest = _unlabelled(fig, more_ok=True)
        assert not ids & rest and len(ids) + len(rest) == len(dec.cells), what
        assert len(ids) >= 0.7 * len(dec.cells), what  # most cells get their id (office: door slivers)


def _goal_loops(dec):
    g = np.asarray(dec.goal, dtype=float)
    return [SimpleNamespace(M=-np.eye(2), c=g.copy()) for _ in dec.cells]


@pytest.mark.parametrize("which", ["fig2", "office", "hall"])
def test_cell_ids_do_not_overlap_each_other_the_goal_or_hole_names(which):
    if which == "hall":
        env, dec, plan = _pillar_hall(7)  # ~150 cells: labelled, at the smaller font size
        assert 100 < len(dec.cells) <= plots.LABEL_LIMIT
    else:
        cfg = load_map(ROOT / "maps" / f"{which}.yaml")
        v = pipeline.compute(cfg, "plan")
        env, dec, plan = cfg.environment, v["decompose"], v["plan"]
    n = len(dec.cells)
    ref = SimpleNamespace(decomposition=dec, cells_before=n, rounds=1,
                          how=["cut" if c % 3 == 0 else "kept" for c in range(n)])
    figs = {"cells": plots.cells_figure(env, dec, "m"),
            "refine/cells": plots.refinement_figure(env, dec, ref, "m"),
            "plan": plots.plan_figure(env, dec, plan, "m"),
            "rho_design": plots.value_map_figure(env, dec, np.linspace(0, 1, n), "rho", "m")}
    if n <= plots.SMALL_LABEL_LIMIT:
        figs["vector_field"] = plots.vector_field_figure(
            env, dec, SimpleNamespace(order=1, map="m"), _goal_loops(dec))
    for what, fig in figs.items():
        _assert_labels_apart(fig, dec, f"{which} {what}")
    if which == "fig2":  # every cell of fig2 gets its id
        assert not _unlabelled(figs["cells"])


def _luminance(rgba) -> float:
    from matplotlib.colors import to_rgba

    lin = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in to_rgba(rgba)[:3]]
    return 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]


def test_rho_design_ids_contrast_with_their_cell_and_the_goal_region_is_marked(fig2):
    from polyplan.vocab import GOAL, OPTIMAL

    cfg, v = fig2
    dec, ctrl = v["decompose"], v["synthesize"]
    vals = np.array([c.rho_design if c.status == OPTIMAL else np.nan for c in ctrl.cells])
    goals = [c.spec.id for c in ctrl.cells if c.spec.mode == GOAL]
    assert goals == [dec.goal_cell] and vals[dec.goal_cell] > 0  # fig2: a goal region
    fig = plots.value_map_figure(cfg.environment, dec, vals, "rho_design (x)", "m", goals)
    ax = fig.axes[0]
    (coll,) = [c for c in ax.collections if c.get_array() is not None]
    fills = coll.to_rgba(np.asarray(vals))
    labels = [t for t in ax.texts if t.get_gid() == "cell-label"]
    assert len(labels) == len(dec.cells)
    colours = set()
    for t in labels:
        a, b = _luminance(t.get_color()), _luminance(fills[int(t.get_text())])
        assert (max(a, b) + 0.05) / (min(a, b) + 0.05) >= 4.5, t.get_text()  # WCAG AA
        colours.add(t.get_color())
    assert colours == {"black", "white"}  # fig2 has dark and light cells
    (hatch,) = [p for p in ax.patches if p.get_gid() == "goal-cells"]
    assert hatch.get_hatch() == "//"
    assert f"goal region: rho_design {vals[dec.goal_cell]:.3g}" in _legend_labels(fig)
    # goal cells at 0 by design (no goal region) say so
    plain = plots.value_map_figure(cfg.environment, dec, np.where(np.arange(len(vals)) == 3, 0.0,
                                                                   vals), "rho (x)", "m", [3])
    assert "goal cell: rho 0 (0 by design)" in _legend_labels(plain)
    import warnings

    with warnings.catch_warnings():  # every cell infeasible: no numpy warning (a run's stderr)
        warnings.simplefilter("error")
        none = plots.value_map_figure(cfg.environment, dec, np.full(len(vals), np.nan), "rho (x)",
                                      "m", [3])
    assert "goal cell: no value" in _legend_labels(none)


@pytest.mark.parametrize("name", ["fig2", "fig2-order2"])
def test_states_figure_has_ids_a_speed_panel_and_u_against_the_input_bound(name):
    from polyplan.simulate import cell_loop
    from polyplan.stages.refine import final

    cfg = load_map(ROOT / "maps" / f"{name}.yaml")
    v = pipeline.compute(cfg, "simulate")
    _, _, ctrl, _ = final(v)
    sim = v["simulate"]
    fig = plots.states_figure(sim, [cell_loop(ctrl, c) for c in ctrl.cells])
    ids = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert ids == [f"#{i}" for i in range(len(sim.runs))]
    assert fig.axes[-2].get_ylabel().startswith("speed |v|")
    ax_u = fig.axes[-1]
    assert ax_u.get_ylabel().startswith("max_i |u_i|")
    (bound,) = [ln for ln in ax_u.lines if ln.get_gid() == "input-bound"]
    assert bound.get_ydata()[0] == sim.input_bound
    assert f"input bound {sim.input_bound:.3g}" in [t.get_text()
                                                    for t in ax_u.get_legend().get_texts()]
    # the curves are the simulation's: the largest |u_i| and |v| of each run are its metrics'
    (us,) = ax_u.collections
    (vs,) = fig.axes[-2].collections
    for r, u, sp in zip(sim.runs, us.get_segments(), vs.get_segments(), strict=True):
        assert u[:, 1].max() == pytest.approx(r.metrics.max_input, rel=1e-6)
        assert sp[:, 1].max() >= r.metrics.max_speed * (1 - 1e-6)  # |v| >= max_i |v_i|
        assert sp[:, 1].max() <= r.metrics.max_speed * np.sqrt(2) * (1 + 1e-6)
    assert u[:, 1].max() <= sim.input_bound * (1 + 1e-9)
    assert plots.to_png(fig)[:4] == b"\x89PNG"


def test_sweep_figure_draws_a_one_point_front_in_time_units_and_titles_read_once():
    from polyplan.sweep import sweep_title, table_md

    def row(i, rho, t, cert=1.0):
        return {"point": f"fig2-{i:03d}", "map": "fig2", "gains.K_V": [0.01 * (i + 1)],
                "error": None, "certified_fraction": cert, "arrived": 1.0, "min_rho_design": rho,
                "mean_arrival_time": t, "cells": 18, "mean_path_length": 1.0, "synthesis_s": 0.1}

    rows = [row(0, 1.0, 10), row(1, 0.5, 12), row(2, 3.0, 5, cert=0.5)]
    title = sweep_title("sweep", rows, ["gains.K_V"])
    fig = plots.pareto_figure(rows, [0], 0, title)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "mean arrival time (time units)"
    (front,) = [ln for ln in ax.lines if ln.get_gid() == "pareto-front"]
    assert front.get_marker() not in ("", "None", None) and len(front.get_xdata()) == 1
    handle = next(h for h in ax.get_legend().legend_handles
                  if h.get_label().startswith("Pareto front"))
    assert handle.get_marker() not in ("", "None", None)  # the legend shows a symbol
    md = table_md("sweep", rows, ["gains.K_V"], [0], 0)
    assert md.startswith("# Parameter sweep of fig2 over gains.K_V\n")
    assert "Sweep sweep" not in md and "sweep sweep" not in ax.get_title().lower()
    assert table_md("sweep-fig2", rows, ["gains.K_V"], [0], 0).startswith(
        "# Parameter sweep of fig2 over gains.K_V (`sweep-fig2`)")
    assert plots.to_png(fig)[:4] == b"\x89PNG"


@pytest.mark.parametrize("name", ["fig2-order2", "fig7-order2"])
def test_start_speed_is_a_smooth_image_clipped_to_the_cells_with_ids(name):
    import shapely

    cfg = load_map(ROOT / "maps" / f"{name}.yaml")
    v = pipeline.compute(cfg, "synthesize")
    env, dec, ctrl = cfg.environment, v["decompose"], v["synthesize"]
    assert all(c.entry_set is not None for c in ctrl.cells)
    fig = plots.start_speed_figure(env, dec, ctrl, name)
    ax = fig.axes[0]
    assert "certified start speed" in ax.get_title()
    (im,) = [a for a in ax.images if a.get_gid() == "start-speed"]
    assert im.get_interpolation() == "bilinear" and im.get_clip_path() is not None
    data = np.ma.getdata(im.get_array())
    assert data.size >= 40_000
    # no gaps: every grid point has a value, also along walls and holes (the old scatter of
    # squares left white stripes there); the image is clipped to the cells instead
    assert np.isfinite(data).all() and data.min() >= 0
    extent, vals, cells = plots._speed_grid(env, dec, ctrl)
    union = shapely.union_all([shapely.Polygon(dec.cell_vertices(c)) for c in range(len(dec.cells))])
    ny, nx = vals.shape
    gx = extent[0] + (np.arange(nx) + 0.5) * (extent[1] - extent[0]) / nx
    gy = extent[2] + (np.arange(ny) + 0.5) * (extent[3] - extent[2]) / ny
    X, Y = np.meshgrid(gx, gy)
    inside = shapely.contains_xy(union, X, Y)
    assert inside.mean() > 0.5 and np.isfinite(vals[inside]).all()
    ids = {int(t.get_text()) for t in ax.texts if t.get_gid() == "cell-label"}
    assert ids | _unlabelled(fig) == set(range(len(dec.cells)))
    _assert_labels_apart(fig, dec, name)
    assert plots.to_png(fig)[:4] == b"\x89PNG"
