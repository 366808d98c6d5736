"""Mutation testing: break one thing at a time in a module and see whether the tests notice.

Usage (from the repository root, with the project's venv)::

    .venv/bin/python tools/mutate.py qpretarget/filters.py --tests tests/test_filters.py
    .venv/bin/python tools/mutate.py qpretarget/scaling.py qpretarget/registration.py \\
        --tests tests/test_scaling.py tests/test_registration.py tests/test_pipeline.py
    .venv/bin/python tools/mutate.py qpretarget/filters.py --list          # the mutants
    .venv/bin/python tools/mutate.py qpretarget/filters.py --tests ... --only 17   # one

Each mutant is one small change to the module's syntax tree (the operators below), compiled
with the module's own file name and line numbers. The tests run in a process forked from
one that has already imported the heavy dependencies (numpy, scipy, MuJoCo, pytest), with
an import hook that serves the mutated module in place of the file, so a mutant costs the
test selection's run time and nothing else; the source files are never written. A mutant
is *killed* when the selection fails (or errors, or runs past the time limit), *survives*
when it passes. The module's own doctests always run with the selection.

Operators: comparisons (< <=, > >=, == !=, is / is not, in / not in), arithmetic
(+ -, * /, // /, ** *, % *), augmented assignments (+= -=, *= /=), and / or, dropping a
``not`` or a unary minus, numbers (n -> n + 1), True / False, ``return x`` -> ``return
None``, and removing a statement that is a bare call or an augmented assignment. Strings
(messages, docstrings), f-strings and annotations are never mutated.

Exit status: 0 always after a run (the score is the result), 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import ast
import importlib.abc
import importlib.util
import json
import os
import signal
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

COMPARE_SWAPS = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt,
                 ast.Eq: ast.NotEq, ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is,
                 ast.In: ast.NotIn, ast.NotIn: ast.In}
BINOP_SWAPS = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult,
               ast.FloorDiv: ast.Div, ast.Pow: ast.Mult, ast.Mod: ast.Mult}
BOOL_SWAPS = {ast.And: ast.Or, ast.Or: ast.And}
SYMBOLS = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==",
           ast.NotEq: "!=", ast.Is: "is", ast.IsNot: "is not", ast.In: "in",
           ast.NotIn: "not in", ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/",
           ast.FloorDiv: "//", ast.Pow: "**", ast.Mod: "%", ast.And: "and", ast.Or: "or"}


@dataclass
class Mutant:
    """One change: where, what, and the result once run."""

    id: int
    line: int
    col: int
    operator: str
    description: str
    source_line: str
    status: str = "not run"
    seconds: float = 0.0


def _skipped_nodes(tree: ast.AST) -> set[int]:
    """ids of nodes never mutated: annotations, f-strings, docstrings and their insides."""
    skipped: set[int] = set()

    def skip(node: ast.AST | None) -> None:
        if node is not None:
            skipped.update(id(inner) for inner in ast.walk(node))

    for node in ast.walk(tree):
        if isinstance(node, ast.JoinedStr):
            skip(node)
        elif isinstance(node, ast.AnnAssign):
            skip(node.annotation)
        elif isinstance(node, ast.arg):
            skip(node.annotation)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            skip(node.returns)
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(
                    getattr(body[0], "value", None), ast.Constant) and isinstance(
                    body[0].value.value, str):
                skip(body[0])
    return skipped


def _candidates(tree: ast.AST):
    """Yield (path to the node, operator name, description, apply(node) -> None) per mutant.

    The path is the list of (field, index) steps from the root, so that the same mutation
    can be applied to a fresh copy of the tree.
    """
    skipped = _skipped_nodes(tree)

    def walk(node: ast.AST, path: tuple):
        if id(node) in skipped:
            return
        yield from _mutations_of(node, path)
        for field, value in ast.iter_fields(node):
            if isinstance(value, list):
                for index, item in enumerate(value):
                    if isinstance(item, ast.AST):
                        yield from walk(item, path + ((field, index),))
            elif isinstance(value, ast.AST):
                yield from walk(value, path + ((field, None),))

    yield from walk(tree, ())


def _mutations_of(node: ast.AST, path: tuple):
    if isinstance(node, ast.Compare):
        for k, op in enumerate(node.ops):
            new = COMPARE_SWAPS.get(type(op))
            if new is not None:
                def apply(n, k=k, new=new):
                    n.ops[k] = new()
                yield path, node, "compare", f"{SYMBOLS[type(op)]} -> {SYMBOLS[new]}", apply
    elif isinstance(node, ast.BinOp) and type(node.op) in BINOP_SWAPS:
        new = BINOP_SWAPS[type(node.op)]

        def apply(n, new=new):
            n.op = new()
        yield path, node, "arithmetic", f"{SYMBOLS[type(node.op)]} -> {SYMBOLS[new]}", apply
    elif isinstance(node, ast.AugAssign) and type(node.op) in (ast.Add, ast.Sub, ast.Mult,
                                                               ast.Div):
        new = BINOP_SWAPS[type(node.op)]

        def apply(n, new=new):
            n.op = new()
        yield (path, node, "augmented", f"{SYMBOLS[type(node.op)]}= -> {SYMBOLS[new]}=",
               apply)
    elif isinstance(node, ast.BoolOp):
        new = BOOL_SWAPS[type(node.op)]

        def apply(n, new=new):
            n.op = new()
        yield path, node, "boolean", f"{SYMBOLS[type(node.op)]} -> {SYMBOLS[new]}", apply
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.Not, ast.USub)):
        what = "not" if isinstance(node.op, ast.Not) else "unary -"
        yield path, node, "unary", f"drop {what}", "unwrap"
    elif isinstance(node, ast.Constant) and type(node.value) in (int, float):
        value = node.value

        def apply(n, value=value):
            n.value = value + 1
        yield path, node, "number", f"{value!r} -> {value + 1!r}", apply
    elif isinstance(node, ast.Constant) and type(node.value) is bool:
        def apply(n):
            n.value = not n.value
        yield path, node, "bool", f"{node.value} -> {not node.value}", apply
    if isinstance(node, ast.Return) and node.value is not None and not (
            isinstance(node.value, ast.Constant) and node.value.value is None):
        def apply(n):
            n.value = ast.Constant(None)
        yield path, node, "return", "return x -> return None", apply
    if (isinstance(node, ast.Expr) and isinstance(node.value, ast.Call)) or isinstance(
            node, ast.AugAssign):
        def apply(n):
            return ast.Pass()
        yield path, node, "statement", "remove the statement", ("replace", apply)


def _locate(tree: ast.AST, path: tuple) -> tuple[ast.AST, ast.AST, str, int | None]:
    """(parent, node, field, index) of the node at ``path``."""
    parent, node, field, index = None, tree, "", None
    for field, index in path:
        parent = node
        value = getattr(node, field)
        node = value[index] if index is not None else value
    return parent, node, field, index


def mutants_of(path: Path) -> tuple[str, list[tuple[Mutant, tuple, object]]]:
    source = path.read_text(encoding="utf-8")
    tree = ast.parse(source, filename=str(path))
    lines = source.splitlines()
    found = []
    for number, (node_path, node, operator, description, apply) in enumerate(
            _candidates(tree), start=1):
        mutant = Mutant(number, node.lineno, node.col_offset, operator, description,
                        lines[node.lineno - 1].strip())
        found.append((mutant, node_path, apply))
    return source, found


def mutated_tree(source: str, filename: str, node_path: tuple, apply) -> ast.Module:
    tree = ast.parse(source, filename=filename)
    parent, node, field, index = _locate(tree, node_path)
    if apply == "unwrap" or (isinstance(apply, tuple) and apply[0] == "replace"):
        replacement = node.operand if apply == "unwrap" else apply[1](node)
        ast.copy_location(replacement, node)
        if index is None:
            setattr(parent, field, replacement)
        else:
            getattr(parent, field)[index] = replacement
    else:
        apply(node)
    return ast.fix_missing_locations(tree)


class _MutantLoader(importlib.abc.Loader):
    def __init__(self, code) -> None:
        self.code = code

    def create_module(self, spec):
        return None

    def exec_module(self, module) -> None:
        exec(self.code, module.__dict__)


class _MutantFinder(importlib.abc.MetaPathFinder):
    def __init__(self, name: str, filename: str, code) -> None:
        self.name, self.filename, self.code = name, filename, code

    def find_spec(self, fullname, path=None, target=None):
        if fullname != self.name:
            return None
        return importlib.util.spec_from_file_location(
            fullname, self.filename, loader=_MutantLoader(self.code))


def module_name(path: Path) -> str:
    relative = path.resolve().relative_to(ROOT).with_suffix("")
    parts = list(relative.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def run_tests(pytest_args: list[str], finder: _MutantFinder | None, timeout: float) -> tuple[
        str, float]:
    """Run pytest in a forked child (with the mutant served by ``finder``); its verdict."""
    started = time.perf_counter()
    pid = os.fork()
    if pid == 0:  # the child
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
            if finder is not None:
                sys.meta_path.insert(0, finder)
            import pytest

            code = pytest.main(pytest_args)
        except BaseException:  # noqa: BLE001 - any crash of a mutant is a kill
            code = 99
        os._exit(int(code) if int(code) < 256 else 99)
    deadline = started + timeout
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        if time.perf_counter() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return "timeout", time.perf_counter() - started
        time.sleep(0.01)
    seconds = time.perf_counter() - started
    code = os.waitstatus_to_exitcode(status)
    return ("survived" if code == 0 else "killed"), seconds


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("modules", nargs="+", type=Path, help="module files to mutate")
    parser.add_argument("--tests", nargs="+", default=[], help="the test selection (paths "
                        "or node ids); the module's doctests are always added")
    parser.add_argument("-k", default=None, help="pytest -k expression for the selection")
    parser.add_argument("--list", action="store_true", help="list the mutants and stop")
    parser.add_argument("--only", type=int, nargs="+", help="run only these mutant ids")
    parser.add_argument("--json", type=Path, help="write every mutant and its result here")
    parser.add_argument("--timeout-factor", type=float, default=5.0,
                        help="a mutant running this many times the clean run is killed")
    args = parser.parse_args(argv)
    os.chdir(ROOT)
    # This checkout's package, whatever is installed in the venv (an editable install of
    # another clone, or a wheel).
    sys.path.insert(0, str(ROOT))
    if not args.list and not args.tests:
        parser.error("give --tests (the selection that should kill the mutants)")

    results = []
    for path in args.modules:
        if not path.is_file():
            parser.error(f"{path} is not a file")
        source, found = mutants_of(path)
        if args.list:
            for mutant, _, _ in found:
                print(f"{mutant.id:4d} {path}:{mutant.line}:{mutant.col} {mutant.operator:10s} "
                      f"{mutant.description:24s} | {mutant.source_line}")
            continue
        selection = [str(path), *args.tests, "-x", "-q", "-p", "no:cacheprovider",
                     "-o", "addopts=--doctest-modules", "--no-header",
                     # pytest's assertion rewriter would serve the files named on the command
                     # line (the module, for its doctests) ahead of the mutant.
                     "--assert=plain"]
        if args.k:
            selection += ["-k", args.k]
        # Warm the parent: import what every child needs, then fork per mutant.
        import mujoco  # noqa: F401
        import numpy  # noqa: F401
        import pytest  # noqa: F401
        import scipy.spatial.transform  # noqa: F401
        for name in ("mink", "qpsolvers", "hypothesis", "matplotlib"):
            try:
                __import__(name)
            except ImportError:
                pass
        clean, seconds = run_tests(selection, None, timeout=600.0)
        if clean != "survived":
            print(f"{path}: the selection fails without any mutant ({clean}); fix that first",
                  file=sys.stderr)
            return 2
        name = module_name(path)
        print(f"{path} ({name}): {len(found)} mutants, clean run {seconds:.1f} s", flush=True)
        started = time.perf_counter()
        for mutant, node_path, apply in found:
            if args.only and mutant.id not in args.only:
                continue
            tree = mutated_tree(source, str(path.resolve()), node_path, apply)
            try:
                code = compile(tree, str(path.resolve()), "exec")
            except (SyntaxError, ValueError, TypeError):
                mutant.status = "invalid"
                results.append((path, mutant))
                continue
            finder = _MutantFinder(name, str(path.resolve()), code)
            mutant.status, mutant.seconds = run_tests(
                selection, finder, timeout=max(args.timeout_factor * seconds, seconds + 20))
            results.append((path, mutant))
            mark = {"killed": ".", "timeout": "t", "survived": "S"}[mutant.status]
            print(mark, end="" if mutant.id % 60 else "\n", flush=True)
        print(f"\n{path}: {time.perf_counter() - started:.0f} s")
    if args.list:
        return 0
    ran = [m for _, m in results if m.status in ("killed", "timeout", "survived")]
    killed = [m for m in ran if m.status != "survived"]
    print(f"\nmutation score: {len(killed)}/{len(ran)} killed "
          f"({100.0 * len(killed) / max(len(ran), 1):.1f} %)")
    for path, mutant in results:
        if mutant.status == "survived":
            print(f"  survived #{mutant.id} {path}:{mutant.line} {mutant.operator} "
                  f"{mutant.description} | {mutant.source_line}")
    if args.json:
        args.json.write_text(json.dumps([dict(asdict(m), module=str(p)) for p, m in results],
                                        indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
