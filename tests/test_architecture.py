"""The layout: the library core never imports the applications of ``qpretarget.apps``.

The core is every module of ``qpretarget/`` outside ``apps/``, except ``__main__.py``,
which is an entry point like the ``qpretarget`` script. The checks read the checkout's
sources (not an installed copy), so they hold for the code under review.
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIR = REPO_ROOT / "qpretarget"
APPS = "qpretarget.apps"


def module_name(path: Path) -> str:
    """The dotted name of a module file of the package (``__init__`` names its package)."""
    parts = list(path.relative_to(REPO_ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def core_modules() -> list[Path]:
    """Every core module file: the package minus ``apps/`` and ``__main__.py``."""
    return sorted(path for path in PACKAGE_DIR.rglob("*.py")
                  if "apps" not in path.relative_to(PACKAGE_DIR).parts[:-1]
                  and path.name != "__main__.py")


def imported_modules(source: str, name: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``source``, relative ones resolved.

    ``name`` is the dotted name of the module the source belongs to; relative imports are
    resolved against its package (the module itself when ``is_package``). For
    ``from X import a, b`` both ``X`` and ``X.a``, ``X.b`` are listed, as ``a`` may be a
    submodule. Calls of ``importlib.import_module`` / ``__import__`` with a constant
    string count too.
    """
    package = name if is_package else name.rpartition(".")[0]
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base_parts = parts[:len(parts) - (node.level - 1)]
                if node.level - 1 > len(parts) - 1:
                    raise ValueError(f"{name}:{node.lineno}: relative import above the package")
                base = ".".join(base_parts)
                target = f"{base}.{node.module}" if node.module else base
            else:
                target = node.module or ""
            found.append((node.lineno, target))
            found += [(node.lineno, f"{target}.{alias.name}") for alias in node.names
                      if alias.name != "*"]
        elif isinstance(node, ast.Call):
            function = node.func
            called = (function.attr if isinstance(function, ast.Attribute)
                      else function.id if isinstance(function, ast.Name) else "")
            if (called in ("import_module", "__import__") and node.args
                    and isinstance(node.args[0], ast.Constant)
                    and isinstance(node.args[0].value, str)):
                found.append((node.lineno, node.args[0].value))
    return found


def apps_imports(source: str, name: str, is_package: bool = False) -> list[str]:
    """The imports of ``qpretarget.apps`` (or its modules) in ``source``, as ``line: name``.

    Example: ``apps_imports("from ..apps import cli", "qpretarget.control.qp")`` gives
    ``["1: qpretarget.apps", "1: qpretarget.apps.cli"]``.
    """
    return [f"{line}: {target}" for line, target in imported_modules(source, name, is_package)
            if target == APPS or target.startswith(APPS + ".")]


def test_the_core_imports_nothing_from_the_applications():
    modules = core_modules()
    assert len(modules) > 20, "the walk found too few core modules; is PACKAGE_DIR right?"
    offences = []
    for path in modules:
        source = path.read_text(encoding="utf-8")
        for found in apps_imports(source, module_name(path), path.name == "__init__.py"):
            offences.append(f"{path.relative_to(REPO_ROOT)}:{found}")
    assert not offences, ("core modules import the applications (qpretarget.apps), which "
                          "only entry points may do:\n  " + "\n  ".join(offences))


@pytest.mark.parametrize("source, module, is_package, expected", [
    ("from ..apps import cli", "qpretarget.control.qp", False,
     ["1: qpretarget.apps", "1: qpretarget.apps.cli"]),
    ("from .apps.bench import bench_step", "qpretarget.models", False,
     ["1: qpretarget.apps.bench", "1: qpretarget.apps.bench.bench_step"]),
    ("from . import apps", "qpretarget", True, ["1: qpretarget.apps"]),
    ("import qpretarget.apps.cli as cli", "qpretarget.io", False, ["1: qpretarget.apps.cli"]),
    ("def f():\n    from ..apps import shared", "qpretarget.tasks.dip_task", False,
     ["2: qpretarget.apps", "2: qpretarget.apps.shared"]),
    ("import importlib\nimportlib.import_module('qpretarget.apps.plots')", "qpretarget.io",
     False, ["2: qpretarget.apps.plots"]),
    # Not the applications: a name that only starts alike, and core imports.
    ("from .appsettings import x", "qpretarget.models", False, []),
    ("from ..control import make_controller\nimport numpy", "qpretarget.tasks.dip_task",
     False, []),
    ("from . import models", "qpretarget.control", True, []),
])
def test_the_import_checker_finds_application_imports(source, module, is_package, expected):
    """The checker itself can fail: it sees every spelling of an import of the apps."""
    assert apps_imports(source, module, is_package) == expected


def test_importing_qpretarget_and_its_core_loads_no_application_module():
    """In a fresh interpreter: ``import qpretarget`` and every core module leave
    ``qpretarget.apps`` out of ``sys.modules``."""
    names = [module_name(path) for path in core_modules()]
    script = "\n".join([
        "import importlib, sys",
        "import qpretarget",
        "after_package = sorted(m for m in sys.modules if m.startswith('qpretarget.apps'))",
        f"for name in {names!r}:",
        "    importlib.import_module(name)",
        "after_core = sorted(m for m in sys.modules if m.startswith('qpretarget.apps'))",
        "print(repr((after_package, after_core)))",
    ])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(REPO_ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    completed = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                               cwd=REPO_ROOT, env=env, timeout=300)
    assert completed.returncode == 0, completed.stderr
    after_package, after_core = ast.literal_eval(completed.stdout.strip().splitlines()[-1])
    assert after_package == [], f"import qpretarget loaded {after_package}"
    assert after_core == [], f"importing the core modules loaded {after_core}"


def test_every_exception_and_warning_is_used():
    """No dead classes in exceptions.py: each is raised, issued, caught or subclassed
    somewhere else in the package."""
    exceptions_py = PACKAGE_DIR / "exceptions.py"
    defined = re.findall(r"^class (\w+)\(", exceptions_py.read_text(encoding="utf-8"), re.M)
    others = "\n".join(path.read_text(encoding="utf-8") for path in PACKAGE_DIR.rglob("*.py")
                       if path != exceptions_py)
    within = exceptions_py.read_text(encoding="utf-8")
    unused = [name for name in defined
              if not re.search(rf"\b{name}\b", others)
              and not re.search(rf"^class \w+\([^)]*\b{name}\b", within, re.M)]
    assert not unused, f"defined in exceptions.py but used nowhere: {', '.join(unused)}"


def test_the_controllers_and_the_settings_do_not_import_the_retargeters_configuration():
    """No import cycle: ``qpretarget.config`` (the Retargeter's configuration, which
    re-exports the controllers' own) imports the controllers; the controllers, their
    settings and everything below them never import it back."""
    below = [path for path in core_modules()
             if path.relative_to(PACKAGE_DIR).parts[0] in
             ("control", "solvers", "tasks", "limits", "settings.py", "models.py",
              "keypoints.py", "targets.py", "exceptions.py")]
    assert len(below) > 20
    offending = []
    for path in below:
        name = module_name(path)
        for line, target in imported_modules(path.read_text(encoding="utf-8"), name,
                                             path.name == "__init__.py"):
            if target == "qpretarget.config" or target.startswith("qpretarget.config."):
                offending.append(f"{path.relative_to(REPO_ROOT)}:{line}")
    assert offending == []
