"""The generated parts of ``docs/reference.md``: the commands, every setting and the SQL views,
each from the code itself (the parser, the settings classes, the headers of ``sql/views/``).

``python -m curation.reference`` prints them; ``python -m curation.reference --write docs/reference.md``
replaces the text between each pair of markers of that file (``tests/test_settings.py`` fails when
the file is not current).
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path


def _marker(name: str) -> tuple[str, str]:
    return (f"<!-- generated: {name} (python -m curation.reference --write docs/reference.md) -->",
            f"<!-- end of generated: {name} -->")


def commands_reference() -> str:
    """One row per command and sub-command, with its help line."""
    from curation.cli import build_parser

    rows = ["| command | what it does |", "|---|---|"]

    def walk(parser: argparse.ArgumentParser, prefix: str) -> None:
        for action in parser._actions:  # argparse keeps its sub-parsers only here
            if isinstance(action, argparse._SubParsersAction):
                helps = {a.dest: a.help for a in action._choices_actions}
                for name, sub in action.choices.items():
                    if any(isinstance(a, argparse._SubParsersAction) for a in sub._actions):
                        walk(sub, f"{prefix} {name}")
                    else:
                        rows.append(f"| `{prefix} {name}` | {helps.get(name) or ''} |")

    walk(build_parser(), "curation")
    return "\n".join(rows)


def settings_reference() -> str:
    """One table per section of the nightly job's TOML file, with the options of the same settings."""
    from curation.nightly.config import SECTIONS
    from curation.settings import reference_table

    # the sections whose settings are also the options of a command
    commands = {"states": "curation states", "cluster": "curation cluster", "select": "curation select"}
    parts = []
    for name, cls in SECTIONS.items():
        options = name in commands
        where = f"`{commands[name]}` options and the" if options else "The"
        parts.append(f"#### `[{name}]`\n\n{where} `[{name}]` section of the nightly job's TOML file "
                     f"(`{cls.__module__}.{cls.__name__}`).\n\n" + reference_table(cls, name, cli=options))
    return "\n\n".join(parts)


def views_reference() -> str:
    """One row per view in ``sql/views/``, with the question its header says it answers."""
    from curation.sqlfiles import sql_dir

    rows = ["| view | question it answers |", "|---|---|"]
    for path in sorted((sql_dir() / "views").glob("*.sql")):
        header = path.read_text(encoding="utf-8").split("\n\n", 1)[0]
        found = re.search(r"^-- question: (.*?)(?=^-- \w+:|\Z)", header, re.S | re.M)
        question = " ".join(line.lstrip("- ").strip() for line in (found.group(1) if found else "").splitlines())
        rows.append(f"| `{path.stem}` | {question} |")
    return "\n".join(rows)


PARTS: dict[str, Callable[[], str]] = {"commands": commands_reference, "settings": settings_reference,
                                       "views": views_reference}


def render(text: str) -> str:
    """``text`` (the reference page) with each generated part replaced by the current one."""
    for name, make in PARTS.items():
        begin, end = _marker(name)
        if begin not in text or end not in text:
            raise ValueError(f"the page has no generated part {name!r}: it needs the lines {begin!r} and {end!r}")
        head, rest = text.split(begin, 1)
        _, tail = rest.split(end, 1)
        text = f"{head}{begin}\n\n{make()}\n\n{end}{tail}"
    return text


def main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == "--write":
        page = Path(argv[1])
        page.write_text(render(page.read_text(encoding="utf-8")), encoding="utf-8")
        return 0
    if argv:
        print("usage: python -m curation.reference [--write docs/reference.md]", file=sys.stderr)
        return 2
    print("\n\n".join(make() for make in PARTS.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
