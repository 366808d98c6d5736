"""The documentation says what the machine does: every flag the README's command-line
section names is a flag of that subcommand's parser, and every ``qpretarget`` command a
document shows parses, and runs (``--help``, or for real when it is cheap)."""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest
from conftest import shared_dir

from qpretarget.apps.cli import build_parser, main

REPO_ROOT = Path(__file__).resolve().parents[1]

#: The documents whose commands are checked (the README and every docs/*.md, the
#: examples' README).
DOCUMENTS = sorted([REPO_ROOT / "README.md", REPO_ROOT / "examples" / "README.md",
                    *(REPO_ROOT / "docs").glob("*.md")])


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def command_parser(words: list[str]) -> tuple[list[str], argparse.ArgumentParser]:
    """The (sub)command path that ``words`` (after ``qpretarget``) names, and its parser:
    ``["sim", "grasp", "--out", ...]`` -> ``(["sim", "grasp"], the grasp parser)``."""
    parser, path = build_parser(), []
    for word in words:
        children = _subparsers(parser)
        if word not in children:
            break
        parser, path = children[word], [*path, word]
    return path, parser


def flags_of(parser: argparse.ArgumentParser) -> set[str]:
    return {flag for action in parser._actions for flag in action.option_strings}


def readme_command_lines() -> list[str]:
    """The README's command-line section's synopsis, one command per entry (continuation
    lines joined, comments dropped)."""
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Command line", 1)[1].split("\n## ", 1)[0]
    synopsis = re.search(r"```bash\n(.*?)```", section, flags=re.S)
    assert synopsis, "the README's command-line section lost its synopsis"
    commands: list[str] = []
    for line in synopsis.group(1).splitlines():
        line = line.split("  #")[0].rstrip()
        if line.startswith("qpretarget "):
            commands.append(line)
        elif line.strip() and commands:
            commands[-1] += " " + line.strip()
    return commands


def test_every_flag_of_the_readme_synopsis_is_a_flag_of_its_subcommand():
    commands = readme_command_lines()
    assert len(commands) >= 12, commands
    seen = set()
    for command in commands:
        words = command.split()[1:]
        path, parser = command_parser(words)
        assert path, f"no subcommand in {command!r}"
        seen.add(" ".join(path))
        for flag in re.findall(r"(?<![\w-])(--?[a-z][a-z0-9-]*)", command):
            assert flag in flags_of(parser), (
                f"the README shows {flag} for `qpretarget {' '.join(path)}`, whose parser "
                f"has {sorted(flags_of(parser))}")
        # The choices the synopsis lists (`--assist on|off|both`) are the parser's.
        for flag, shown in re.findall(r"(--[a-z-]+) ([a-z0-9-]+(?:\|[a-z0-9-]+)+)\]",
                                      command):
            action = next(a for a in parser._actions if flag in a.option_strings)
            if action.choices is not None:
                assert set(shown.split("|")) == set(action.choices), (command, flag)
    # Every subcommand of the parser is in the synopsis.
    parser = build_parser()
    names = set()
    for name, child in _subparsers(parser).items():
        grandchildren = _subparsers(child)
        names |= {f"{name} {g}" for g in grandchildren if g != "stream"} or {name}
        if name == "bench":
            names.add("bench")
    assert names <= seen, sorted(names - seen)


# --- every command the documents show --------------------------------------------------

#: Commands that run for real here, in a second or two; the others are parsed, and their
#: subcommand's --help shown (their runs are the tests of each command, and CI's stages).
CHEAP = ("models", "controllers")


def documented_commands() -> list[tuple[str, int, str]]:
    """(document, line, command) of every ``qpretarget ...`` line in a code block of a
    document, with its continuation lines (a trailing backslash) joined, comments dropped;
    the README's synopsis (with its ``[...]`` and ``|``) is checked above."""
    found = []
    for document in DOCUMENTS:
        text = document.read_text(encoding="utf-8")
        for block in re.finditer(r"```[a-z]*\n(.*?)```", text, flags=re.S):
            first_line = text[:block.start()].count("\n") + 2
            lines = block.group(1).splitlines()
            k = 0
            while k < len(lines):
                line, number = lines[k], first_line + k
                while line.endswith("\\") and k + 1 < len(lines):
                    k += 1
                    line = line[:-1] + " " + lines[k].strip()
                k += 1
                for part in line.split("  #")[0].split("&&"):
                    part = part.strip()
                    words = part.split()
                    # An environment assignment first (MUJOCO_GL=egl qpretarget ...).
                    while words and re.fullmatch(r"[A-Z_]+=\S*", words[0]):
                        words = words[1:]
                    if (words and Path(words[0]).name == "qpretarget" and "[" not in part
                            and "|" not in part):
                        found.append((document.relative_to(REPO_ROOT).as_posix(), number,
                                      part))
    return found


COMMANDS = documented_commands()


def test_the_documents_show_commands():
    documents = {document for document, _, _ in COMMANDS}
    assert {"README.md", "docs/physics.md", "docs/results.md",
            "docs/paper-preset.md"} <= documents, documents


@pytest.mark.parametrize("document,line,command", COMMANDS,
                         ids=[f"{d}:{n}" for d, n, _ in COMMANDS])
def test_a_documented_command_parses_and_runs(document, line, command, capsys):
    words = shlex.split(command)
    needs_shared = any("shared" in w for w in words)
    words = words[[Path(w).name for w in words].index("qpretarget") + 1:]
    path, parser = command_parser(words)
    assert path, f"{document}:{line}: no subcommand in {command!r}"
    # It parses: every flag exists and takes the values shown (argparse exits 2 otherwise).
    try:
        parser.parse_args(words[len(path):])
    except SystemExit as exit_:
        pytest.fail(f"{document}:{line}: `{command}` does not parse (exit {exit_.code}): "
                    f"{capsys.readouterr().err}")
    if needs_shared and shared_dir() is None:
        pytest.skip("../shared is not beside this checkout (set QPRETARGET_SHARED to use it)")
    if " ".join(path) in CHEAP:
        assert main(words) == 0
    else:
        with pytest.raises(SystemExit) as exit_:
            main([*path, "--help"])
        assert exit_.value.code == 0
    assert capsys.readouterr().out.strip()
