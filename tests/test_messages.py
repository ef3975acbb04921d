"""The failure lines point to the fix (issue 26): a failure that refinement can fix says
that `polyplan refine` (or `run`) splits the cells, one it cannot says what will, and no
line names an internal word (a snake_case word that is not a map key)."""

import re
from pathlib import Path

import pytest
from click.testing import CliRunner

import polyplan
from polyplan.cli import main

ROOT = Path(__file__).resolve().parents[1]
FIG2 = (ROOT / "maps" / "fig2.yaml").read_text()
FIG2 = FIG2[:FIG2.index("deformations:")]
PAPER2 = ROOT / "maps" / "uncertified" / "fig2-order2-paper.yaml"
SPLITS = "`polyplan refine` (or `polyplan run`, whose refine stage does it) splits the failing cells"
#: snake_case words a message may name without their section (flags, API keywords)
ALLOWED = {"allow_uncertified"}


def _map(tmp_path, name: str, **replace) -> Path:
    text = FIG2.replace("name: fig2", f"name: {name}")
    for a, b in replace.items():
        text = text.replace(a, b)
    p = tmp_path / f"{name}.yaml"
    p.write_text(text)
    return p


def _error(*args) -> str:
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert r.exit_code == 1, r.output
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: "), r.stderr
    return r.stderr.strip()


def assert_no_internal_words(line: str) -> None:
    """Every snake_case word is part of a map key (``section.key``) or allowed."""
    for m in re.finditer(r"[A-Za-z0-9.]*[a-z0-9]_[a-z0-9_]+", line):
        word = m.group(0)
        assert "." in word.strip(".") or word in ALLOWED, (word, line)
    for word in ("not_geometric", "ECLF", "rows_certified", "handoff_failure", "entry_set"):
        assert word not in line, (word, line)


def test_infeasible_cells_refinement_can_split_say_so(tmp_path):
    m = _map(tmp_path, "fig2-kv", **{"K_V: [0.02]": "K_V: [0.1]"})
    line = _error("synthesize", m, "--out", tmp_path / "o")
    assert "17 of 18 cells are infeasible" in line and SPLITS in line, line
    assert_no_internal_words(line)
    # and it is true: the refine stage certifies every cell
    r = CliRunner().invoke(main, ["run", str(m), "--until", "refine", "--out",
                                  str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    assert "certified) -> " in r.stdout.splitlines()[-1]
    last = r.stdout.splitlines()[-1]
    cells, certified = re.search(r"(\d+) cells, (\d+) certified\)", last).groups()
    assert cells == certified and int(cells) > 7, last


def test_refinement_turned_off_says_how_to_turn_it_on(tmp_path):
    line = _error("synthesize", ROOT / "maps" / "infeasible" / "fig2-too-fast.yaml", "--out",
                  tmp_path)
    assert "set decomposition.refine: true and `polyplan refine`" in line, line
    assert_no_internal_words(line)
    with pytest.raises(polyplan.DesignError) as e:  # the API says why refinement did not
        polyplan.synthesize(ROOT / "maps" / "infeasible" / "fig2-too-fast.yaml") \
            .require_certified()
    assert "decomposition.refine is off; set it to true" in str(e.value)


def test_cells_no_refinement_can_certify_say_what_will(tmp_path):
    m = _map(tmp_path, "hopeless", **{"K_V: [0.02]": "K_V: [1000000.0]"})
    line = _error("synthesize", m, "--out", tmp_path / "o")
    assert "refinement cannot certify the map" in line and "polyplan refine" not in line, line
    assert line.endswith("lower gains.K_V or raise dynamics.input_bound; --allow-infeasible "
                         "continues anyway"), line
    assert_no_internal_words(line)


@pytest.mark.parametrize("command", ["check", "refine"])
def test_a_failed_handoff_names_the_handoff_design_and_the_velocity_bound(tmp_path, command):
    line = _error(command, PAPER2, "--out", tmp_path)
    assert "synthesis.design: handoff (the default)" in line, line
    assert "dynamics.velocity_bound" in line and "(80, 22)" in line, line  # the corner
    assert "refinement cannot fix this" in line and SPLITS not in line
    assert_no_internal_words(line)


def test_a_cached_check_gives_refine_the_same_failures(tmp_path):
    """The refine stage reads check.json back when check was run before: the failed
    handoffs it must not split are the same as in a fresh run (they were split before)."""
    fresh = CliRunner().invoke(main, ["refine", str(PAPER2), "--out", str(tmp_path / "a")])
    CliRunner().invoke(main, ["check", str(PAPER2), "--out", str(tmp_path / "b")])
    cached = CliRunner().invoke(main, ["refine", str(PAPER2), "--out", str(tmp_path / "b")])
    assert fresh.exit_code == cached.exit_code == 1
    assert "[check] skipped" in cached.stdout
    assert fresh.stdout.splitlines()[-1].split(" (")[1].split(")")[0] == \
        cached.stdout.splitlines()[-1].split(" (")[1].split(")")[0] == \
        "0 rounds, 7 cells before, 7 cells, 6 certified"
    assert fresh.stderr == cached.stderr


def test_zero_error_radii_say_which_keys_give_room(tmp_path):
    m = _map(tmp_path, "no-room", **{"decomposition: {method: auto}":
                                     "decomposition: {method: auto}\nsynthesis: "
                                     "{landmark_error: 0.0}"})
    line = _error("check", m, "--out", tmp_path / "o")
    assert "no room for errors" in line and "synthesis.landmark_error" in line, line
    assert "refinement cannot fix this" in line
    assert_no_internal_words(line)
    line = _error("refine", m, "--out", tmp_path / "o")
    assert "synthesis.landmark_error" in line and "synthesis.design: paper" in line, line
    assert_no_internal_words(line)
