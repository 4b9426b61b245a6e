"""How the columns of a drive-log file are read: contract columns by their names, every other
column (an *extra*, carried into the ``extra`` JSON of the states) under a name that can never
collide with what the reader itself adds.

DuckDB's ``read_parquet`` adds virtual columns (``filename``, ``file_index``, ``file_row_number``)
that a file column of the same name would shadow, matches identifiers without regard to case,
renames duplicates (``a``, ``a_1``) and empty names (``C1``). So the reader never trusts a file's
own spelling beyond the contract columns: each extra gets a *key* (its name in ``extra``: the
file's name, made unique without regard to case — ``name#2`` for a second ``name`` — and never
empty) and a *scan name*, which is the file's name when that is safe and otherwise
``__curation_x_<hash of the key>``. A file with an unsafe name is read from a copy whose columns
carry the scan names (:attr:`FileColumns.renamed`); the copy keeps the rows and their order, so row numbers
and quarantine records still name the original file.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from dataclasses import dataclass

from curation.states.discover import OPTIONAL, REQUIRED

#: what read_parquet itself may add to every row (virtual columns)
SCAN_RESERVED = frozenset({"filename", "file_index", "file_row_number"})
INTERNAL_PREFIX = "__curation_x_"
CONTRACT = (*REQUIRED, *OPTIONAL)
_CONTRACT_LOWER = {c.lower() for c in CONTRACT}
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


@dataclass(frozen=True)
class FileColumns:
    """The reading plan of one file: for each of its columns (by position) the scan name and, for
    an extra, its key in ``extra`` (None for a contract column)."""

    original: tuple[str, ...]
    scan: tuple[str, ...]
    keys: tuple[str | None, ...]

    @property
    def renamed(self) -> bool:
        """Whether the file must be read from a copy with renamed columns."""
        return self.scan != self.original


def scan_name(key: str) -> str:
    """The internal scan name of an extra whose own name is unsafe: stable across files."""
    return INTERNAL_PREFIX + hashlib.sha1(key.lower().encode("utf-8", "surrogatepass")).hexdigest()[:16]


def _safe(name: str) -> bool:
    low = name.lower()
    return (bool(name) and name == name.strip() and not _CONTROL.search(name) and low not in SCAN_RESERVED
            and low not in _CONTRACT_LOWER and not low.startswith(INTERNAL_PREFIX))


def extra_key(name: str) -> str:
    """An extra's key in the ``extra`` JSON: its name, control characters replaced, never empty."""
    key = _CONTROL.sub("\ufffd", name)
    return key if key.strip() else "(unnamed)"


def plan(columns: Sequence[str], taken: set[str] | None = None) -> FileColumns:
    """The reading plan of a file with these column names (in order). ``taken``: keys (lower case)
    already used by earlier columns of the file."""
    used = set() if taken is None else set(taken)
    scan: list[str] = []
    keys: list[str | None] = []
    for c in columns:
        if c in CONTRACT and c.lower() not in used:
            used.add(c.lower())
            scan.append(c)
            keys.append(None)
            continue
        key = base = extra_key(c)
        n = 1
        while key.lower() in used:
            n += 1
            key = f"{base}#{n}"
        used.add(key.lower())
        keys.append(key)
        scan.append(c if (key == c and _safe(c)) else scan_name(key))
    return FileColumns(tuple(columns), tuple(scan), tuple(keys))
