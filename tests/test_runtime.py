"""The command line's allocator set-up (curation.runtime, decision 0012)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from curation import runtime

TUNED = ":".join(f"{k}={v}" for k, v in runtime.MALLOC_TUNABLES)


POOL = {runtime.ARROW_POOL[0]: runtime.ARROW_POOL[1]}


def test_adds_the_tunables_to_an_empty_environment() -> None:
    env = runtime.tuned_environ({"PATH": "/bin"}, glibc="2.36")
    assert env == {"PATH": "/bin", "GLIBC_TUNABLES": TUNED, "ARROW_DEFAULT_MEMORY_POOL": "system"}


def test_keeps_what_the_user_set() -> None:
    env = runtime.tuned_environ({"GLIBC_TUNABLES": "glibc.malloc.mmap_threshold=65536:glibc.rtld.nns=2"},
                                glibc="2.36")
    assert env is not None
    assert env["GLIBC_TUNABLES"] == "glibc.malloc.mmap_threshold=65536:glibc.rtld.nns=2:glibc.malloc.hugetlb=1"
    assert runtime.allocator_tunables(env) in ({}, {"glibc.malloc.mmap_threshold": "65536", "glibc.malloc.hugetlb": "1"})
    env = runtime.tuned_environ({"ARROW_DEFAULT_MEMORY_POOL": "jemalloc"}, glibc="2.36")
    assert env == {"GLIBC_TUNABLES": TUNED, "ARROW_DEFAULT_MEMORY_POOL": "jemalloc"}
    assert runtime.tuned_environ({"GLIBC_TUNABLES": TUNED}, glibc="2.36") == {"GLIBC_TUNABLES": TUNED} | POOL


@pytest.mark.parametrize("env, glibc", [
    ({"GLIBC_TUNABLES": TUNED} | POOL, "2.36"),  # already tuned: no second restart
    ({"CURATION_TUNE_MALLOC": "0"}, "2.36"),     # opted out
    ({"CURATION_TUNE_MALLOC": "off"}, "2.36"),
    ({}, None),                                  # not glibc (musl, macOS, Windows)
])
def test_nothing_to_change(env: dict[str, str], glibc: str | None) -> None:
    assert runtime.tuned_environ(env, glibc=glibc) is None


def _version(cmd: list[str], **extra: str) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", runtime.OPT_OUT, runtime.ARROW_POOL[0])} \
        | extra
    out = subprocess.run(cmd + ["--version"], env=env, capture_output=True, text=True, timeout=120, check=True)
    return out.stdout.strip()


@pytest.mark.skipif(runtime.glibc_version() is None, reason="the tunables are glibc's")
def test_the_command_line_restarts_with_the_tuned_allocator() -> None:
    module = [sys.executable, "-m", "curation.cli"]
    assert _version(module).endswith(f"(allocator: {TUNED}; arrow pool: system)")
    untuned = _version(module, CURATION_TUNE_MALLOC="0")
    assert "(allocator: defaults; arrow pool: " in untuned and not untuned.endswith("arrow pool: system)")
    script = Path(sys.executable).parent / "curation"  # the installed console script
    if script.exists():
        assert _version([str(script)]).endswith(f"(allocator: {TUNED}; arrow pool: system)")


def test_arrow_memory_is_released_unless_it_is_the_system_allocators(monkeypatch: pytest.MonkeyPatch) -> None:
    """Arrow's own pool hands its kept pages back; on the system allocator nothing is trimmed (what
    Arrow freed is the heap's free memory, for the next arrays)."""
    import pyarrow as pa

    released = []

    class Pool:
        def __init__(self, name: str) -> None:
            self.backend_name = name

        def release_unused(self) -> None:
            released.append(self.backend_name)

    for name in ("mimalloc", "jemalloc", "system"):
        monkeypatch.setattr(pa, "default_memory_pool", lambda name=name: Pool(name))
        runtime.release_arrow_memory()
    assert released == ["mimalloc", "jemalloc"]


def test_library_calls_do_not_restart(capsys: pytest.CaptureFixture[str]) -> None:
    from curation.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.startswith("curation ")


_REUSE_PROBE = """
import ctypes, json, sys
from curation import runtime

class Info(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                               "fsmblks", "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = Info
libc.malloc.restype = ctypes.c_void_p
libc.free.argtypes = [ctypes.c_void_p]

def mapped_after_malloc():
    base = libc.mallinfo2().hblkhd
    p = libc.malloc(64 << 20)
    got = libc.mallinfo2().hblkhd - base
    libc.free(p)
    return got

out = {"before": mapped_after_malloc()}
with runtime.reuse_freed_memory({"GLIBC_TUNABLES": sys.argv[1]}) as active:
    out["active"] = active
    out["inside"] = mapped_after_malloc()
    out["heap_kept"] = libc.mallinfo2().fordblks >= 64 << 20
out["after"] = mapped_after_malloc()
with runtime.reuse_freed_memory({}) as untuned:
    out["untuned"] = untuned
print(json.dumps(out))
"""


@pytest.mark.skipif(runtime.glibc_version() is None, reason="glibc's malloc only")
def test_freed_memory_is_reused_while_a_clustering_runs() -> None:
    """Inside ``reuse_freed_memory`` a large block comes from the heap and stays there once freed;
    outside it (and in a process without the command's tunables, which it leaves alone) large
    blocks are mapped on their own, as glibc does by default."""
    import json

    try:
        import ctypes

        ctypes.CDLL("libc.so.6").mallinfo2  # noqa: B018 — glibc 2.33 or later
    except (OSError, AttributeError):
        pytest.skip("no mallinfo2")
    got = json.loads(subprocess.run([sys.executable, "-c", _REUSE_PROBE, TUNED], capture_output=True, text=True,
                                    check=True).stdout)
    assert got["active"] is True and got["untuned"] is False
    assert got["before"] >= 64 << 20 and got["after"] >= 64 << 20     # mapped on its own
    assert got["inside"] == 0                                         # from the heap
    assert got["heap_kept"]                                           # freed, kept for reuse
