"""The README's commands run: every ```bash and ```python block is marked ``<!-- doc-test: run -->``
(run here, in order, in one scratch folder) or ``<!-- doc-test: skip (why) -->``."""

from __future__ import annotations

import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
FENCE = re.compile(r"(?:^<!-- doc-test: (?P<mark>run|skip \([^)]+\)) -->\n)?^```(?P<lang>\w*)\n(?P<body>.*?)^```$",
                   re.M | re.S)
FIRST_BLOCK = "make demo", "make test"  # the README starts with these two (Makefile, .ci/run)


def blocks(text: str) -> list[tuple[str | None, str, str]]:
    """(mark, language, body) of every fenced block."""
    return [(m["mark"], m["lang"], m["body"]) for m in FENCE.finditer(text)]


def test_every_block_is_marked_and_the_readme_starts_with_the_two_commands() -> None:
    found = blocks(README.read_text(encoding="utf-8"))
    first_mark, first_lang, first_body = found[0]
    assert first_lang == "bash" and tuple(line.split("#")[0].strip() for line in first_body.splitlines()) == FIRST_BLOCK
    unmarked = [body.splitlines()[0] for mark, lang, body in found[1:] if lang in ("bash", "python") and mark is None]
    assert not unmarked, f"README blocks without a doc-test mark: {unmarked}"
    assert sum(mark == "run" for mark, _, _ in found) >= 3


def test_the_first_two_commands_exist() -> None:
    targets = re.findall(r"^([\w-]+):", (ROOT / "Makefile").read_text(encoding="utf-8"), re.M)
    assert {"demo", "test"} <= set(targets)
    assert "make test" in (ROOT / ".ci" / "run").read_text(encoding="utf-8")


@pytest.mark.integration
def test_readme_blocks_run(tmp_path: Path) -> None:
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    shim = bin_dir / "curation"
    shim.write_text(f"#!/bin/sh\nexec {sys.executable} -m curation \"$@\"\n")
    shim.chmod(shim.stat().st_mode | stat.S_IEXEC)
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}",
           "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    work = tmp_path / "work"
    work.mkdir()
    for mark, lang, body in blocks(README.read_text(encoding="utf-8")):
        if mark != "run":
            continue
        cmd = ["bash", "-euo", "pipefail", "-c", body] if lang == "bash" else [sys.executable, "-c", body]
        r = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, f"README block failed ({r.returncode}):\n{body}\n--- stderr:\n{r.stderr[-3000:]}"
    assert any((work / "my-lake" / "reports").rglob("report.html"))
