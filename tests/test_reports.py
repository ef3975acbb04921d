"""report.md: every image link exists, for a certified run and for a failed design (which
still gets its report, saying what failed)."""

import re
from pathlib import Path

from click.testing import CliRunner

from polyplan.cli import main

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"!\[[^\]]*\]\(([^)]+)\)")


def _links_exist(report: Path) -> list[str]:
    links = LINK.findall(report.read_text())
    assert links, "a report without figures"
    return [lk for lk in links if not (report.parent / lk).is_file()]


def test_every_image_link_of_a_certified_run_exists(tmp_path):
    r = CliRunner().invoke(main, ["run", str(ROOT / "maps" / "fig2.yaml"), "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    report = tmp_path / "fig2" / "report.md"
    assert not _links_exist(report)
    assert "synthesize/rho_design.png" in report.read_text()


def test_a_failed_design_still_writes_its_report(tmp_path):
    r = CliRunner().invoke(main, ["run", str(ROOT / "maps" / "uncertified" / "fig2-order2-paper.yaml"),
                                  "--out", str(tmp_path)])
    assert r.exit_code == 1
    report = tmp_path / "fig2-order2-paper" / "report.md"
    text = report.read_text()
    assert "the design failed" in text and "handoff to cell" in text
    # refinement stopped ("not_geometric" in refinement.json): worded, never the internal word
    refine_md = (tmp_path / "fig2-order2-paper" / "refine" / "summary.md").read_text()
    assert "No round ran: refinement cannot fix this" in refine_md
    assert "No round ran: refinement cannot fix this" in text
    assert "not_geometric" not in text and "not_geometric" not in refine_md
    assert not _links_exist(report)
    assert not (tmp_path / "fig2-order2-paper" / "simulate").exists()  # stopped at the check


def test_the_report_does_not_depend_on_the_cache_state(tmp_path):
    """Delete report/ and run again: deform is read back from its folder (skipped) and the
    report is byte for byte the one written when every stage ran."""
    import shutil

    from click.testing import CliRunner

    from polyplan.cli import main

    fig7 = Path(__file__).resolve().parents[1] / "maps" / "fig7.yaml"
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["run", str(fig7), "--out", str(out)])
    assert r.exit_code == 0, r.output
    first = (out / "fig7" / "report.md").read_bytes()
    assert b"## Deformations" in first and b"See `deform/summary.md`" not in first
    shutil.rmtree(out / "fig7" / "report")
    r = CliRunner().invoke(main, ["run", str(fig7), "--out", str(out)])
    assert r.exit_code == 0 and "[deform] skipped" in r.output and "[report] ran" in r.output
    assert (out / "fig7" / "report.md").read_bytes() == first


def test_every_refinement_stop_is_worded_in_the_summary_and_the_report():
    from types import SimpleNamespace

    from polyplan import report, summaries
    from polyplan.vocab import STOPPED

    assert set(summaries.STOPPED_LABELS) == set(STOPPED)
    check = SimpleNamespace(certificates=[SimpleNamespace()] * 3, failed=[SimpleNamespace()])
    for word in STOPPED:
        for rounds in (0, 2):
            ref = SimpleNamespace(enabled=True, rounds=rounds, certified=False, stopped=word,
                                  stop_reason="", cells_before=3, splits=[], resolved_cells=1,
                                  reused_cells=2, check=check, unresolved=[],
                                  decomposition=SimpleNamespace(cells=[()] * 5))
            label = summaries.STOPPED_LABELS[word]
            md = summaries.refine_summary("m", ref)
            assert label in md, (word, md)
            if "_" in word:  # an internal word (max_rounds may appear as decomposition.max_rounds)
                assert f"({word})" not in md and f": {word}" not in md, (word, md)
            if rounds:
                row = report._refine_row(ref)
                assert f"({label})" in row and f"({word})" not in row, (word, row)
