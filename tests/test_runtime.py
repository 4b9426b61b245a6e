"""The command line's allocator set-up (curation.runtime, decision 0012)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from curation import runtime

TUNED = ":".join(f"{k}={v}" for k, v in runtime.MALLOC_TUNABLES)


def test_adds_the_tunables_to_an_empty_environment() -> None:
    env = runtime.tuned_environ({"PATH": "/bin"}, glibc="2.36")
    assert env == {"PATH": "/bin", "GLIBC_TUNABLES": TUNED}


def test_keeps_what_the_user_set() -> None:
    env = runtime.tuned_environ({"GLIBC_TUNABLES": "glibc.malloc.mmap_threshold=65536:glibc.rtld.nns=2"},
                                glibc="2.36")
    assert env is not None
    assert env["GLIBC_TUNABLES"] == "glibc.malloc.mmap_threshold=65536:glibc.rtld.nns=2:glibc.malloc.hugetlb=1"
    assert runtime.allocator_tunables(env) in ({}, {"glibc.malloc.mmap_threshold": "65536", "glibc.malloc.hugetlb": "1"})


@pytest.mark.parametrize("env, glibc", [
    ({"GLIBC_TUNABLES": TUNED}, "2.36"),         # already tuned: no second restart
    ({"CURATION_TUNE_MALLOC": "0"}, "2.36"),     # opted out
    ({"CURATION_TUNE_MALLOC": "off"}, "2.36"),
    ({}, None),                                  # not glibc (musl, macOS, Windows)
])
def test_nothing_to_change(env: dict[str, str], glibc: str | None) -> None:
    assert runtime.tuned_environ(env, glibc=glibc) is None


def _version(cmd: list[str], **extra: str) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", runtime.OPT_OUT)} | extra
    out = subprocess.run(cmd + ["--version"], env=env, capture_output=True, text=True, timeout=120, check=True)
    return out.stdout.strip()


@pytest.mark.skipif(runtime.glibc_version() is None, reason="the tunables are glibc's")
def test_the_command_line_restarts_with_the_tuned_allocator() -> None:
    module = [sys.executable, "-m", "curation.cli"]
    assert _version(module).endswith(f"(allocator: {TUNED})")
    assert _version(module, CURATION_TUNE_MALLOC="0").endswith("(allocator: defaults)")
    script = Path(sys.executable).parent / "curation"  # the installed console script
    if script.exists():
        assert _version([str(script)]).endswith(f"(allocator: {TUNED})")


def test_library_calls_do_not_restart(capsys: pytest.CaptureFixture[str]) -> None:
    from curation.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.startswith("curation ")
