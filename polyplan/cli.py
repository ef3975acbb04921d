"""The ``polyplan`` command line. Every user error is one line on stderr and exit code 2.

    polyplan validate MAP          check a map file, write nothing
    polyplan decompose MAP         convex cells             -> artifacts/<map>/decompose/
    polyplan plan MAP              one exit face per cell   -> artifacts/<map>/plan/
    polyplan run MAP [--until S]   the stages of a pipeline file (default: all)
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from . import __version__
from .errors import PolyplanError


def _fail(err: PolyplanError) -> None:
    click.echo(f"error: {err}", err=True)
    sys.exit(2)


_out = click.option("--out", "out", default="artifacts", show_default=True,
                    type=click.Path(file_okay=False, path_type=Path),
                    help="Folder for the artifacts; each map gets OUT/<map name>/<stage>/.")
_force = click.option("--force", is_flag=True,
                      help="Rerun stages even when their inputs did not change.")
_map = click.argument("map_file", metavar="MAP", type=click.Path(path_type=Path))


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="polyplan")
def main() -> None:
    """Safe, stabilizing landmark-feedback controllers for robots in polygonal maps.

    MAP is a YAML map file (see docs/map-format.md), for example maps/fig2.yaml.
    Each stage writes its artifacts to OUT/<map name>/<stage>/ with a manifest.json;
    a stage whose inputs did not change is skipped. Start with:

        polyplan validate maps/fig2.yaml
        polyplan run maps/fig2.yaml
    """


@main.command()
@_map
def validate(map_file: Path) -> None:
    """Check MAP (keys, types, geometry, objective) and write nothing."""
    from .config import describe, load_map

    try:
        click.echo(describe(load_map(map_file)))
    except PolyplanError as err:
        _fail(err)


def _run(map_file: Path, out: Path, force: bool, until: str | None,
         pipeline: Path | None = None) -> None:
    from .config import load_map
    from .pipeline import load_pipeline, run

    try:
        stages = load_pipeline(pipeline) if pipeline is not None else None
        cfg = load_map(map_file)
        run(cfg, out=out, stages=stages, until=until, force=force, echo=click.echo)
    except PolyplanError as err:
        _fail(err)


@main.command()
@_map
@_out
@_force
def decompose(map_file: Path, out: Path, force: bool) -> None:
    """Partition the free space of MAP into strictly convex cells.

    Writes decompose/cells.json (vertices, cells as CCW vertex ids, adjacency) and
    decompose/cells.png.
    """
    _run(map_file, out, force, "decompose")


@main.command()
@_map
@_out
@_force
def plan(map_file: Path, out: Path, force: bool) -> None:
    """Give every cell of MAP one exit face (runs decompose first if needed).

    Writes plan/plan.json (per cell: mode, exit face, next cell, goal vertex) and
    plan/plan.png.
    """
    _run(map_file, out, force, "plan")


@main.command("run")
@_map
@click.option("--pipeline", "pipeline", type=click.Path(path_type=Path), default=None,
              help="Pipeline file listing the stages (e.g. pipelines/default.yaml); "
                   "default: every stage.")
@click.option("--until", "until", default=None, metavar="STAGE",
              help="Stop after this stage.")
@_out
@_force
def run_cmd(map_file: Path, pipeline: Path | None, until: str | None, out: Path,
            force: bool) -> None:
    """Run the pipeline's stages on MAP, skipping those that are up to date."""
    _run(map_file, out, force, until, pipeline)


@main.command()
def stages() -> None:
    """List the stages, in the order they run."""
    from .pipeline import STAGES

    for s in STAGES.values():
        req = f" (after {', '.join(s.requires)})" if s.requires else ""
        click.echo(f"{s.name:<10} {s.help}{req}")


if __name__ == "__main__":  # pragma: no cover
    main()
