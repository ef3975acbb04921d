"""Every command's --help, read against what the command does: every option has a help
text, -q/-v are accepted by every command in the same place (its last options), and the
options whose meaning differs between commands (--allow-infeasible, --out) say what they
do there, which the cheap ones are run to confirm."""

import json
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from polyplan.cli import main

ROOT = Path(__file__).resolve().parents[1]
FIG2 = ROOT / "maps" / "fig2.yaml"
TOO_FAST = ROOT / "maps" / "infeasible" / "fig2-too-fast.yaml"
COMMANDS = sorted(main.commands)


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _help(command: str) -> str:
    r = _run(command, "--help")
    assert r.exit_code == 0, r.output
    return " ".join(r.output.split())  # click wraps the lines


def _options(command: click.Command) -> list[click.Option]:
    return [p for p in command.params if isinstance(p, click.Option)]


def test_every_command_is_listed_and_documented():
    assert {"validate", "run", "export", "sweep", "paper", "stages", "synthesize", "check",
            "refine", "simulate", "deform", "report", "decompose", "plan"} <= set(COMMANDS)
    cli_md = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    for name in COMMANDS:
        assert f"`polyplan {name}" in cli_md, name
        assert main.commands[name].help, name


@pytest.mark.parametrize("name", COMMANDS)
def test_every_option_has_help_and_verbosity_comes_last(name):
    cmd = main.commands[name]
    opts = _options(cmd)
    for o in opts:
        assert o.help and len(o.help) > 10, (name, o.name)
    # -q / -v on every command, as its last two options (before --help)
    assert [o.name for o in opts if o.name != "help"][-2:] == ["quiet", "verbose"], name
    text = _help(name)
    assert "-q, --quiet" in text and "-v, --verbose" in text, name
    others = [o.opts[0] for o in opts if o.name not in ("quiet", "verbose", "help")]
    assert all(text.index(f"{o} ") < text.index("-q, --quiet") for o in others), name


def test_group_verbosity_is_the_same_flags():
    assert [o.name for o in _options(main) if o.name in ("quiet", "verbose")] == \
        ["quiet", "verbose"]


@pytest.mark.parametrize("args", [
    ["-q", "export", FIG2, "--format", "json", "--out"],
    ["export", FIG2, "--format", "json", "-q", "--out"],
    ["-q", "stages"],
    ["stages", "-q"],
])
def test_quiet_export_and_stages_print_nothing(tmp_path, args):
    r = _run(*args, tmp_path / "o") if args[-1] == "--out" else _run(*args)
    assert r.exit_code == 0, r.output
    assert r.stdout == "" and r.stderr == ""
    if "export" in args:
        assert (tmp_path / "o" / "controllers.json").is_file()


def test_export_verbose_prints_the_tables(tmp_path):
    r = _run("export", FIG2, "--format", "json", "--out", tmp_path, "-v")
    assert r.exit_code == 0, r.output
    assert "| cell |" in r.stdout and r.stdout.rstrip().endswith("controllers.schema.json")


def test_allow_infeasible_says_what_it_does_for_each_command(tmp_path):
    """For the stage commands it excuses infeasible cells (exit 0); for export it exports a
    design that is not certified."""
    text = _help("synthesize")
    assert "Exit 0 even if some cells are infeasible" in text
    r = _run("synthesize", TOO_FAST, "--out", tmp_path, "--allow-infeasible")
    assert r.exit_code == 0, r.output
    text = _help("export")
    assert "--allow-infeasible Export the design even if it is not certified" in text
    assert "Exit 0" not in text.split("--allow-infeasible")[1].split("--jobs")[0]
    r = _run("export", TOO_FAST, "--format", "json", "--out", tmp_path / "e")
    assert r.exit_code == 1 and not (tmp_path / "e").exists()
    r = _run("export", TOO_FAST, "--format", "json", "--out", tmp_path / "e",
             "--allow-infeasible")
    assert r.exit_code == 0, r.output
    cells = json.loads((tmp_path / "e" / "controllers.json").read_text())["cells"]
    assert any(c["status"] != "optimal" for c in cells)  # an uncertified law, as it says


def test_out_help_describes_each_commands_layout(tmp_path):
    assert "OUT/<map name>/<stage>/" in _help("run")
    sweep = _help("sweep")
    assert "OUT/<sweep>/sweep.csv, sweep.md and sweep.png" in sweep
    assert "OUT/<sweep>/<map>-<i>/<map name>/<stage>/" in sweep
    assert "OUT/paper/report.md" in _help("paper")
    assert "Folder to write the files into" in _help("export")
    # the sweep's layout, as planned (the folder names the help promises)
    from polyplan.sweep import plan_sweep

    plan = plan_sweep(None, [FIG2], ["gains.K_V=0.01,0.02"], False)
    assert plan.name == "sweep"
    assert [p.id for p in plan.points] == ["fig2-000", "fig2-001"]
    assert {p.cfg.name for p in plan.points} == {"fig2"}


@pytest.mark.parametrize("command", ["run", "export", "sweep", "paper"])
def test_out_naming_a_file_is_one_line_naming_it(tmp_path, command):
    f = tmp_path / "afile"
    f.write_text("x")
    args = {"run": ["run", FIG2], "export": ["export", FIG2, "--format", "json"],
            "sweep": ["sweep", FIG2], "paper": ["paper"]}[command]
    r = _run(*args, "--out", f)
    assert r.exit_code == 2, r.output
    assert r.stderr == (f"error: {f}: cannot write the artifacts: {f} is a file, and --out "
                        "must name a folder (created if missing)\n")
    assert f.read_text() == "x"
