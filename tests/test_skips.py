"""The skip helpers of conftest.py: an absent package skips, a broken one fails."""

from __future__ import annotations

import sys

import pytest
from conftest import import_or_skip, missing_modules


@pytest.fixture
def packages(tmp_path, monkeypatch):
    """A folder on sys.path to write throw-away packages into."""
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    for name in [n for n in sys.modules if n.startswith("qpr_probe_")]:
        del sys.modules[name]


def test_an_absent_package_gives_a_skip_reason(packages) -> None:
    assert missing_modules("qpr_probe_absent") == "qpr_probe_absent is not installed"
    assert missing_modules("qpr_probe_absent.sub") == "qpr_probe_absent is not installed"
    with pytest.raises(pytest.skip.Exception, match="qpr_probe_absent is not installed: pip"):
        import_or_skip("qpr_probe_absent", "pip install it")


def test_a_present_package_imports(packages) -> None:
    (packages / "qpr_probe_fine").mkdir()
    (packages / "qpr_probe_fine" / "__init__.py").write_text("VALUE = 3\n")
    assert missing_modules("qpr_probe_fine") is None
    assert import_or_skip("qpr_probe_fine").VALUE == 3


def test_a_dependency_missing_inside_an_installed_package_fails(packages) -> None:
    """dex-retargeting installed without six: a broken install, not an absent one."""
    (packages / "qpr_probe_broken").mkdir()
    (packages / "qpr_probe_broken" / "__init__.py").write_text("import qpr_probe_missing_dep\n")
    with pytest.raises(ModuleNotFoundError, match="qpr_probe_missing_dep"):
        missing_modules("qpr_probe_broken")
    with pytest.raises(ModuleNotFoundError):
        import_or_skip("qpr_probe_broken")


def test_an_error_raised_at_import_fails(packages) -> None:
    (packages / "qpr_probe_raises.py").write_text("raise RuntimeError('torch: bad build')\n")
    with pytest.raises(RuntimeError, match="bad build"):
        missing_modules("qpr_probe_raises")
    (packages / "qpr_probe_old.py").write_text("from json import no_such_name\n")
    with pytest.raises(ImportError, match="no_such_name"):   # a wrong version's API
        missing_modules("qpr_probe_old")
