"""No function in ``curation`` is over 100 lines (``end_lineno - lineno + 1`` of its ``def``, so
without its decorators) unless its ``def`` line (the first line of the signature) says why, in a
comment with ``long:`` and a reason of at least three words::

    def _merge_loop(P, w, ...):  # long: the numba merge loop stays one compiled loop

``PENDING`` may list functions allowed over the limit for now, each with its length: one that
grows past its entry fails; an entry that no longer matches a function over the limit is
reported, to be deleted.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "curation"
MAX_LINES = 100
REASON = re.compile(r"\blong:\s*\S+\s+\S+\s+\S+")

#: (path under curation/, qualified name) → its length in lines now
PENDING: dict[tuple[str, str], int] = {}


@dataclass(frozen=True)
class LongFunction:
    path: str  # under the package folder, '/'-separated
    name: str  # qualified: Class.method, outer.inner
    lineno: int
    lines: int
    reason: str | None  # the ``long:`` comment on its def line, None without one


def _comments(source: str) -> dict[int, str]:
    out: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            out[tok.start[0]] = tok.string
    return out


def _functions(tree: ast.AST, prefix: str = "") -> Iterator[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]]:
    """Every function in ``tree`` with its qualified name (``Class.method``, ``outer.inner``)."""
    for child in ast.iter_child_nodes(tree):
        if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            name = prefix + child.name
            if not isinstance(child, ast.ClassDef):
                yield name, child
            yield from _functions(child, name + ".")
        else:
            yield from _functions(child, prefix)


def long_functions(root: Path, max_lines: int = MAX_LINES) -> list[LongFunction]:
    """Every function (methods and nested ones included) under ``root`` longer than ``max_lines``."""
    out: list[LongFunction] = []
    for path in sorted(root.rglob("*.py")):
        source = path.read_text(encoding="utf-8")
        sized = [(name, f, (f.end_lineno or f.lineno) - f.lineno + 1) for name, f in _functions(ast.parse(source))]
        long = [s for s in sized if s[2] > max_lines]
        comments = _comments(source) if long else {}
        for name, f, lines in long:
            comment = comments.get(f.lineno, "")
            out.append(LongFunction(path.relative_to(root).as_posix(), name, f.lineno, lines,
                                    comment if REASON.search(comment) else None))
    return out


def offenders(found: list[LongFunction], pending: dict[tuple[str, str], int]) -> list[str]:
    """The long functions without a reason that ``pending`` does not allow (or allows shorter)."""
    bad = []
    for f in found:
        allowed = pending.get((f.path, f.name))
        if f.reason is None and (allowed is None or f.lines > allowed):
            limit = f"PENDING allows {allowed}" if allowed is not None else f"the limit is {MAX_LINES}"
            bad.append(f"curation/{f.path}:{f.lineno} {f.name} is {f.lines} lines ({limit}): split it, or "
                       "give its def line a '# long: <reason>' comment")
    return bad


def test_no_function_is_over_100_lines_without_a_reason() -> None:
    found = long_functions(ROOT)
    bad = offenders(found, PENDING)
    assert not bad, "\n".join(bad)
    over = {(f.path, f.name) for f in found if f.reason is None}
    for entry in sorted(set(PENDING) - over):
        print(f"PENDING entry {entry} is no longer a function over {MAX_LINES} lines; delete it")


def _function(header: str, indent: str = "") -> str:
    """A function of 101 lines: its def line and 100 statements."""
    return "\n".join([indent + header] + [f"{indent}    x{i} = {i}" for i in range(100)]) + "\n"


def test_the_check_finds_long_functions(tmp_path: Path) -> None:
    pkg = tmp_path / "curation"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "sub" / "m.py").write_text("\n\n".join([
        "def short():\n    return 1\n",
        _function("def long_one():"),
        _function("def long_with_reason():  # long: one compiled loop that helpers would slow"),
        _function("def long_with_a_bare_marker():  # long: yes"),
        "class C:\n" + _function("def method(self):", "    "),
        "def outer():\n" + _function("def inner():", "    ") + "    return inner\n",
    ]))
    found = {f.name: f for f in long_functions(pkg)}
    assert set(found) == {"long_one", "long_with_reason", "long_with_a_bare_marker", "C.method", "outer",
                          "outer.inner"}
    assert (found["long_one"].path, found["long_one"].lines, found["outer"].lines) == ("sub/m.py", 101, 103)
    assert found["long_with_reason"].reason is not None
    assert found["long_with_a_bare_marker"].reason is None  # a reason is more than a word
    bad = offenders(list(found.values()), {("sub/m.py", "C.method"): 101, ("sub/m.py", "outer"): 101})
    assert [b.split()[1] for b in bad] == ["long_one", "long_with_a_bare_marker", "outer", "outer.inner"]
    assert "PENDING allows 101" in bad[2] and "the limit is 100" in bad[0]
