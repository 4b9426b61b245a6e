"""Access to the SQL files shipped in ``sql/`` (one query per file, named after what it produces)."""

from __future__ import annotations

import functools
import re
from pathlib import Path

_HERE = Path(__file__).resolve().parent


@functools.cache
def sql_dir() -> Path:
    """The folder holding the SQL: ``curation/sql`` in a wheel, ``<repo>/sql`` in a checkout."""
    for cand in (_HERE / "sql", _HERE.parent / "sql"):
        if (cand / "macros.sql").is_file():
            return cand
    raise FileNotFoundError(f"the curation SQL files were not found next to {_HERE}")


@functools.cache
def load(name: str) -> str:
    """Return the text of ``sql/<name>.sql`` (``name`` may contain a sub-folder, e.g. 'states/grid')."""
    path = sql_dir() / f"{name}.sql"
    return path.read_text(encoding="utf-8")


def statements(text: str) -> list[str]:
    """Split a file of several statements (macros) on semicolons at line ends."""
    parts = re.split(r";\s*\n", text)
    out = []
    for part in parts:
        body = "\n".join(line for line in part.splitlines() if not line.strip().startswith("--"))
        if body.strip():
            out.append(part.strip().rstrip(";"))
    return out


def quote_ident(name: str) -> str:
    """Quote an identifier for DuckDB (the only text Python ever puts into SQL)."""
    return '"' + name.replace('"', '""') + '"'
