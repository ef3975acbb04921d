"""The ``polyplan`` command line. Every user error is one line on stderr and exit code 2.

    polyplan validate MAP          check a map file, write nothing
    polyplan decompose MAP         convex cells             -> artifacts/<map>/decompose/
    polyplan plan MAP              one exit face per cell   -> artifacts/<map>/plan/
    polyplan synthesize MAP        robust LP per cell       -> artifacts/<map>/synthesize/
    polyplan check MAP             certificates and poles   -> artifacts/<map>/check/
    polyplan refine MAP            split failing cells      -> artifacts/<map>/refine/
    polyplan simulate MAP          exact trajectories       -> artifacts/<map>/simulate/
    polyplan deform MAP            stored gains, moved map  -> artifacts/<map>/deform/
    polyplan report MAP            everything, one file     -> artifacts/<map>/report.md
    polyplan run MAP [--until S]   the stages of a pipeline file (default: all)
    polyplan export MAP --format c|casadi|json --out DIR   the switched law as code
    polyplan sweep MAP --grid gains.K_V=0.01,0.02   one run per setting -> OUT/sweep/sweep.md
"""

from __future__ import annotations

import contextlib
import os
import sys
import warnings
from pathlib import Path

import click

from . import __version__
from .errors import PolyplanError


def _fail(err: PolyplanError) -> None:
    click.echo(f"error: {err}", err=True)
    sys.exit(err.exit_code)


def _progress(it, length: int, label: str):
    """A time-based progress bar on stderr (a terminal only; from half a second on)."""
    from .progress import progress

    yield from progress(it, length, label, sys.stderr)


def _no_progress(it, length: int, label: str):
    return it


def _heartbeat(label: str):
    """A line on stderr every 10 s in which a long stage printed nothing else."""
    from .progress import Heartbeat

    return Heartbeat(label, sys.stderr)


_VERBOSE_HELP = ("Also print every stage's Markdown tables (they are always written to its "
                 "summary.md).")


def _verbosity(f=None, *, verbose_help: str = _VERBOSE_HELP):
    """-q / -v, on the group and on every command, after its other options (either place
    counts; together they are an error)."""
    if f is None:
        return lambda g: _verbosity(g, verbose_help=verbose_help)
    f = click.option("-v", "--verbose", "verbose", is_flag=True, default=False,
                     help=verbose_help)(f)
    f = click.option("-q", "--quiet", "quiet", is_flag=True, default=False,
                     help="Print nothing but errors and warnings (no stage lines, no progress "
                          "bar).")(f)
    return f


def _level() -> int:
    """0 quiet, 1 one line per stage (default), 2 verbose: the tables too."""
    ctx = click.get_current_context(silent=True)
    if ctx is None:
        return 1
    quiet = verbose = False
    for c in (ctx.find_root(), ctx):
        quiet = quiet or bool(c.params.get("quiet"))
        verbose = verbose or bool(c.params.get("verbose"))
    if quiet and verbose:
        click.echo("error: -q/--quiet and -v/--verbose exclude each other", err=True)
        sys.exit(2)
    return 0 if quiet else 2 if verbose else 1


def _all_cores() -> int:
    """The cores this process may run on (the default of --jobs)."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _run_context(**kw):
    """(echo, RunContext) for the verbosity of the command line."""
    from .pipeline import RunContext

    level = _level()
    if level:
        kw["heartbeat"] = _heartbeat
    return (click.echo if level else None,
            RunContext(progress=_progress if level else _no_progress, verbose=level >= 2, **kw))


def _folder(ctx, param, value: Path | None) -> Path | None:
    """--out must name a folder (created if missing): an existing file is one error line."""
    if value is not None and value.exists() and not value.is_dir():
        from .errors import PipelineError

        _fail(PipelineError(f"cannot write the artifacts: {value} is a file, and "
                            f"{param.opts[0]} must name a folder (created if missing)",
                            where=str(value)))
    return value


def _out_option(help: str, default: str | None = "artifacts"):
    return click.option("--out", "out", default=default, required=default is None,
                        show_default=default is not None, type=click.Path(path_type=Path),
                        callback=_folder, help=help)


_out = _out_option("Folder for the artifacts; each map gets OUT/<map name>/<stage>/.")
_force = click.option("--force", is_flag=True,
                      help="Rerun stages even when their inputs did not change.")
_map = click.argument("map_file", metavar="MAP", type=click.Path(path_type=Path))


def _geometry_outside() -> bool:
    """The group option --allow-geometry-outside (False outside a command line)."""
    ctx = click.get_current_context(silent=True)
    return bool(ctx and ctx.find_root().params.get("allow_geometry_outside"))


def _warn_one_line(message, category, filename, lineno, file=None, line=None) -> None:
    click.echo(f"warning: {message}", err=True)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="polyplan")
@click.option("--allow-geometry-outside", is_flag=True,
              help="Let environment.geometry name a file outside the map file's folder "
                   "(an absolute path, '..', a symlink out).")
@_verbosity
def main(allow_geometry_outside: bool, quiet: bool, verbose: bool) -> None:
    """Safe, stabilizing landmark-feedback controllers for robots in polygonal maps.

    MAP is a YAML map file (see docs/map-format.md), for example maps/fig2.yaml.
    Each stage writes its artifacts to OUT/<map name>/<stage>/ with a manifest.json;
    a stage whose inputs did not change is skipped. Start with:

        polyplan validate maps/fig2.yaml
        polyplan run maps/fig2.yaml
    """
    previous = warnings.showwarning  # warnings (e.g. a dropped z coordinate): one line each
    warnings.showwarning = _warn_one_line
    click.get_current_context().call_on_close(lambda: setattr(warnings, "showwarning", previous))
    # numerical warnings of the geometry library on degenerate input are not for users:
    # every problem they hint at is reported as one error line
    warnings.filterwarnings("ignore", category=RuntimeWarning, module=r"shapely(\..*)?")


@main.command()
@_map
@_verbosity(verbose_help="Accepted, like on every command; validate prints the same summary "
                         "line.")
def validate(map_file: Path, quiet: bool, verbose: bool) -> None:
    """Check MAP (keys, types, geometry, objective) and write nothing."""
    from .config import describe, load_map

    try:
        cfg = load_map(map_file, allow_geometry_outside=_geometry_outside())
        text = describe(cfg)
        if _level():
            click.echo(text)
            for note in cfg.environment.notes:
                click.echo(f"note: {note}")
    except PolyplanError as err:
        _fail(err)


def _run(map_file: Path, out: Path, force: bool, until: str | None,
         pipeline: Path | None = None, solver: str | None = None,
         formulation: str | None = None, allow_infeasible: bool = False,
         jobs: int | None = None, scheduler: str | None = None) -> None:
    from .config import load_map
    from .pipeline import load_pipeline, run

    try:
        if scheduler:
            from .cluster import check_address

            check_address(scheduler)
        echo, ctx = _run_context(allow_infeasible=allow_infeasible, jobs=jobs or _all_cores(),
                                 scheduler=scheduler or None)
        stages = load_pipeline(pipeline) if pipeline is not None else None
        cfg = load_map(map_file, allow_geometry_outside=_geometry_outside()).with_synthesis(
            solver=solver, formulation=formulation)
        run(cfg, out=out, stages=stages, until=until, force=force, echo=echo, ctx=ctx)
    except PolyplanError as err:
        _fail(err)


_ALLOW_INFEASIBLE = ("Exit 0 even if some cells are infeasible (their diagnostics are still "
                     "written); a feasible cell whose certificate fails still exits 1.")


def _synthesis_options(f=None, *, allow_help: str = _ALLOW_INFEASIBLE):
    if f is None:
        return lambda g: _synthesis_options(g, allow_help=allow_help)
    f = click.option("--scheduler", "scheduler", default=None, metavar="ADDRESS",
                     help="A running Dask scheduler, e.g. tcp://host:8786: the synthesize "
                          "stage's blocks of cells (maps of 128 cells or more) and the deform "
                          "stage's jitter samples (those this command runs) run on its "
                          "workers instead of --jobs local processes. No result depends on "
                          "it.")(f)
    f = click.option("--jobs", "jobs", type=click.IntRange(min=1), default=None,
                     help="Processes for the synthesize stage's cells, the check stage's "
                          "second-order certificates and the deform stage's jitter samples "
                          "(those this command runs; default: all cores; below 128 cells, 512 "
                          "cells and 8 samples they stay in this process). No result depends "
                          "on it.")(f)
    f = click.option("--allow-infeasible", is_flag=True, help=allow_help)(f)
    f = click.option("--formulation", type=click.Choice(["dual", "vertex"]), default=None,
                     help="LP formulation: the dual (default) or the vertex-enumerated primal "
                          "(for cross-checking). Overrides synthesis.formulation.")(f)
    f = click.option("--solver", default=None, metavar="PLUGIN",
                     help="CasADi conic plugin for the LP, e.g. highs (default) or clp. "
                          "Overrides synthesis.solver.")(f)
    return f


def _stage_command(stage) -> None:
    """The subcommand ``polyplan <stage>``: runs the stages up to ``stage`` (with the
    synthesis options when the synthesize stage is among them); its help is the stage's
    ``command``."""
    from .pipeline.registry import stage_order

    def command(map_file: Path, out: Path, force: bool, quiet: bool, verbose: bool,
                solver: str | None = None, formulation: str | None = None,
                allow_infeasible: bool = False, jobs: int | None = None,
                scheduler: str | None = None) -> None:
        _run(map_file, out, force, stage.name, solver=solver, formulation=formulation,
             allow_infeasible=allow_infeasible, jobs=jobs, scheduler=scheduler)

    command.__doc__ = stage.command or stage.help
    options = _synthesis_options if "synthesize" in stage_order(None, stage.name) else None
    body = _verbosity(command)
    main.command(stage.name)(_map(_out(_force(options(body) if options else body))))


def _stage_commands() -> None:
    """One subcommand per registered stage (``polyplan/pipeline/registry.py``)."""
    from .pipeline.registry import STAGES

    for stage in STAGES.values():
        _stage_command(stage)


_stage_commands()


@main.command("run")
@_map
@click.option("--pipeline", "pipeline", type=click.Path(path_type=Path), default=None,
              help="Pipeline file listing the stages (e.g. pipelines/default.yaml); "
                   "default: every stage.")
@click.option("--until", "until", default=None, metavar="STAGE",
              help="Stop after this stage.")
@_out
@_force
@_synthesis_options
@_verbosity
def run_cmd(map_file: Path, pipeline: Path | None, until: str | None, out: Path,
            force: bool, solver: str | None, formulation: str | None,
            allow_infeasible: bool, jobs: int | None, scheduler: str | None, quiet: bool,
            verbose: bool) -> None:
    """Run the pipeline's stages on MAP, skipping those that are up to date."""
    _run(map_file, out, force, until, pipeline, solver, formulation, allow_infeasible, jobs,
         scheduler)


@main.command()
@click.argument("pipeline_file", metavar="PIPELINE", type=click.Path(path_type=Path),
                default=Path("pipelines/paper.yaml"))
@_out_option("Folder for the artifacts: OUT/paper/report.md, and each experiment's runs in "
             "OUT/paper/<experiment>/<map name>/<stage>/ (with margins: "
             "OUT/paper/<experiment>-margin/).")
@_force
@_verbosity
def paper(pipeline_file: Path, out: Path, force: bool, quiet: bool, verbose: bool) -> None:
    """Run the paper's experiments (pipelines/paper.yaml) and write OUT/paper/report.md."""
    from .paper import run_paper

    try:
        echo, ctx = _run_context()
        run_paper(pipeline_file, out=out, force=force, echo=echo or (lambda _: None),
                  ctx=ctx)
    except PolyplanError as err:
        _fail(err)


@main.command("sweep")
@click.argument("maps", metavar="[MAP]...", nargs=-1, type=click.Path(path_type=Path))
@click.option("--pipeline", "sweep_file", type=click.Path(path_type=Path), default=None,
              help="Sweep file: maps, grid and stages (e.g. pipelines/sweep-fig2.yaml).")
@click.option("--grid", "grid", multiple=True, metavar="KEY=V1,V2,...",
              help="A grid axis, e.g. gains.K_V=0.01,0.02 (repeatable; replaces the same key "
                   "of the sweep file). Values are YAML: [0.06,0.5] is one list.")
@_out_option("Folder for the sweep: OUT/<sweep>/sweep.csv, sweep.md and sweep.png, and one "
             "run per point in OUT/<sweep>/<map>-<i>/<map name>/<stage>/ (<sweep>: the "
             "sweep file's name, its stem, or 'sweep').")
@_force
@click.option("--jobs", "jobs", type=click.IntRange(min=1), default=None,
              help="Worker processes of the local cluster (default: all cores).")
@click.option("--scheduler", "scheduler", envvar="DASK_SCHEDULER_ADDRESS", default=None,
              metavar="ADDRESS",
              help="A running Dask scheduler, e.g. tcp://host:8786 (default: "
                   "$DASK_SCHEDULER_ADDRESS, else a local cluster). Its workers must see "
                   "--out at the same path.")
@_verbosity
def sweep_cmd(maps: tuple[Path, ...], sweep_file: Path | None, grid: tuple[str, ...],
              out: Path, force: bool, jobs: int | None, scheduler: str | None, quiet: bool,
              verbose: bool) -> None:
    """Run the pipeline on every point of a grid of settings over one or more maps.

    Each point is one pipeline run (OUT/<sweep>/<map>-<i>/), executed by Dask: a local
    cluster by default, or the scheduler at --scheduler. Writes OUT/<sweep>/sweep.csv,
    sweep.md and sweep.png (robustness against arrival time, Pareto front) and suggests
    the Pareto-best setting.
    """
    from .progress import Progress
    from .sweep import plan_sweep, run_sweep

    try:
        level = _level()
        if scheduler:
            from .cluster import check_address

            check_address(scheduler, "--scheduler" if not os.environ.get(
                "DASK_SCHEDULER_ADDRESS") == scheduler else "DASK_SCHEDULER_ADDRESS")
        plan = plan_sweep(sweep_file, list(maps), list(grid), _geometry_outside())
        res = run_sweep(plan, out=out.resolve(), jobs=jobs or _all_cores(),
                        scheduler=scheduler or None, force=force,
                        echo=click.echo if level else None,
                        progress=(lambda n: Progress(n, "sweep", sys.stderr)) if level else None)
    except PolyplanError as err:
        _fail(err)
    if level >= 2:
        click.echo((res.folder / "sweep.md").read_text(encoding="utf-8"))
    if level:
        best = res.rows[res.best]["point"] if res.best is not None else "none (no point is " \
            "fully certified with every trajectory arriving)"
        click.echo(f"[sweep] {len(res.rows)} points, {len(res.front)} on the Pareto front, "
                   f"suggested: {best} -> {res.folder}/sweep.md")


@main.command("export")
@_map
@click.option("--format", "fmt", type=click.Choice(["c", "casadi", "json"]), required=True,
              help="c: C source, header and example main (CasADi code generation); casadi: "
                   "a serialized casadi.Function; json: controllers.json and its JSON Schema.")
@_out_option("Folder to write the files into (created if needed).", default=None)
@click.option("--name", "name", default="polyplan_controller", show_default=True,
              help="Name of the function (and of the files): a C identifier.")
@_synthesis_options(allow_help="Export the design even if it is not certified (infeasible "
                               "cells, failed certificates): the files then hold an "
                               "uncertified law. Without it such a design exits 1 and writes "
                               "nothing.")
@_verbosity(verbose_help="Also print the synthesis and check tables of the design (the "
                         "summary.md tables of synthesize and check).")
def export_cmd(map_file: Path, fmt: str, out: Path, name: str, solver: str | None,
               formulation: str | None, allow_infeasible: bool, jobs: int | None,
               scheduler: str | None, quiet: bool, verbose: bool) -> None:
    """Synthesize and check MAP in memory, then write its switched law to OUT.

    The function maps x (order 2: x, v) to (u, cell); cell is -1 and u = 0 outside every
    cell (docs/api.md); the unicycle's maps the pose (x, y, th) to (vw, cell), vw = (v,
    omega). Exits 1, writing nothing, if the design is not certified, unless
    --allow-infeasible.
    """
    from .api import load_map, synthesize

    try:
        level = _level()
        if scheduler:
            from .cluster import check_address

            check_address(scheduler)
        m = load_map(map_file, allow_geometry_outside=_geometry_outside())
        with _heartbeat("[export]") if level else contextlib.nullcontext():
            d = synthesize(m, solver=solver, formulation=formulation,
                           jobs=jobs or _all_cores(), scheduler=scheduler or None,
                           progress=_progress if level else _no_progress)
        if level >= 2:  # -v: the tables of the stages that ran in memory
            from . import summaries

            click.echo(summaries.synthesis_summary(d.controllers))
            click.echo(summaries.check_summary(m.name, d.check))
        for f in d.export(out, format=fmt, name=name, allow_uncertified=allow_infeasible):
            if level:
                click.echo(f"wrote {f}")
    except PolyplanError as err:
        _fail(err)


@main.command()
@_verbosity(verbose_help="Accepted, like on every command; the list is the same.")
def stages(quiet: bool, verbose: bool) -> None:
    """List the stages, in the order they run (-q: print nothing)."""
    from .pipeline import STAGES

    if not _level():
        return
    for s in STAGES.values():
        req = f" (after {', '.join(s.requires)})" if s.requires else ""
        click.echo(f"{s.name:<10} {s.help}{req}")


if __name__ == "__main__":  # pragma: no cover
    main()
