"""What the sdist and the wheel carry: the licence, and every package of the source tree."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
tomllib = pytest.importorskip("tomllib", reason="tomllib is in the standard library from 3.11")


def _project() -> dict:
    return tomllib.loads((REPO_ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def test_the_apache_licence_is_there_and_declared():
    text = (REPO_ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.split("\n", 3)[:3] == ["                                 Apache License",
                                      "                           Version 2.0, January 2004",
                                      "                        http://www.apache.org/licenses/"]
    assert "END OF TERMS AND CONDITIONS" in text
    assert "Copyright 2026 qpretarget developers" in text
    project = _project()["project"]
    assert project["license"] == "Apache-2.0"
    # PEP 639 metadata: setuptools puts the listed files in the sdist and the wheel.
    assert "LICENSE" in project["license-files"]
    requires = " ".join(_project()["build-system"]["requires"])
    assert re.search(r"setuptools>=(7[7-9]|[89]\d|\d{3})", requires), requires


def test_every_package_of_the_tree_is_packaged():
    """A package folder left out of ``[tool.setuptools] packages`` is missing from the
    wheel, and ``pip install .`` gives a library that fails to import."""
    listed = set(_project()["tool"]["setuptools"]["packages"])
    found = {".".join(path.parent.relative_to(REPO_ROOT).parts)
             for path in (REPO_ROOT / "qpretarget").rglob("__init__.py")
             if "__pycache__" not in path.parts}
    assert found - listed == set(), f"not in pyproject's packages: {sorted(found - listed)}"


def test_the_script_is_the_applications_command_line():
    assert _project()["project"]["scripts"] == {"qpretarget": "qpretarget.apps.cli:main"}
