"""Every `curation …` command shown in the docs parses with today's CLI: its subcommand and every
option it uses exist (the README's blocks also run, in test_docs.py; these are parsed, not run,
since they name datasets and machines this suite does not have)."""

from __future__ import annotations

import contextlib
import io
import re
import shlex
from pathlib import Path

import pytest

from curation.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted([*ROOT.glob("docs/**/*.md"), ROOT / "jobs" / "README.md", *ROOT.glob("curation/**/README.md")])


def commands(text: str) -> list[str]:
    """The `curation …` lines of the fenced and indented code blocks of a markdown text, with
    backslash continuations joined and trailing comments dropped."""
    out: list[str] = []
    fenced = False
    pending = ""
    for raw in text.splitlines():
        if raw.lstrip().startswith("```"):
            fenced = not fenced
            continue
        if not (fenced or raw.startswith("    ")):
            pending = ""
            continue
        line = raw.strip()
        if pending:
            line = pending + " " + line
            pending = ""
        if line.endswith("\\"):
            pending = line[:-1].strip()
            continue
        if line.startswith("curation "):
            out.append(line)
    return out


def args_of(line: str) -> list[str]:
    """The arguments of a documented command: comments dropped, optional parts of a synopsis
    (``[--out FILE]``) kept as plain options, a synopsis' placeholders (``N``, ``RUN_ID``) given a
    value every option type takes, ellipses dropped."""
    synopsis = "[" in line
    words = [w.strip("[]") for w in shlex.split(line, comments=True)[1:]]
    return ["1" if synopsis and re.fullmatch(r"[A-Z][A-Z_]*", w) else w for w in words
            if w not in ("", "…", "...", "|")]


CASES = [(p.relative_to(ROOT).as_posix(), c) for p in DOCS for c in commands(p.read_text(encoding="utf-8"))]


def test_the_docs_show_commands() -> None:
    assert len(CASES) >= 15, CASES


@pytest.mark.parametrize(("doc", "line"), CASES, ids=[f"{d}:{i}" for i, (d, _) in enumerate(CASES)])
def test_documented_command_parses(doc: str, line: str) -> None:
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            build_parser().parse_args(args_of(line))
        except SystemExit as e:
            pytest.fail(f"{doc}: `{line}` does not parse ({e.code}): {err.getvalue().strip()}")


def test_a_wrong_option_is_caught() -> None:
    with contextlib.redirect_stderr(io.StringIO()), pytest.raises(SystemExit):
        build_parser().parse_args(args_of("curation nightly --lake lake --no-such-option 1"))
    assert re.search("nightly", " ".join(args_of("curation nightly --lake lake  # comment")))
