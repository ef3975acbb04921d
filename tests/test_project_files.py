"""The files around the code: .gitignore covers the folders the README writes to, and
pyproject.toml uses the forms current setuptools accepts without a deprecation warning."""

import re
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python 3.11+

ROOT = Path(__file__).resolve().parent.parent


def _ignored() -> set[str]:
    lines = (ROOT / ".gitignore").read_text(encoding="utf-8").splitlines()
    return {ln.strip().rstrip("/") for ln in lines if ln.strip() and not ln.startswith("#")}


def test_gitignore_holds_every_output_folder_the_readme_writes_to():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    folders = set(re.findall(r'export\("([\w-]+)/"', readme))  # d.export("out/", ...)
    folders |= {"artifacts"}
    assert "out" in folders
    assert folders <= _ignored(), folders - _ignored()


def test_pyproject_license_is_an_spdx_string():
    """A ``{text = ...}`` table makes setuptools (>= 77) print a deprecation warning on
    every install (``make pipeline`` installs first); the SPDX string needs setuptools 77."""
    data = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert data["project"]["license"] == "MIT"
    req = [r for r in data["build-system"]["requires"] if r.startswith("setuptools")]
    assert req and int(re.search(r">=(\d+)", req[0]).group(1)) >= 77
