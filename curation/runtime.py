"""Process set-up of the ``curation`` command: the memory allocator's tunables (decision 0012).

DuckDB writes query results to Arrow by growing each column's buffer with ``realloc``, and the
state builder fetches ~125 bytes per raw row that way, so most of a build's system time goes to
first-touch page faults on memory that glibc ``malloc`` hands back to the kernel between uses
(measured in ``docs/benchmarks/states.md``). Two glibc tunables cut that cost:

* ``glibc.malloc.hugetlb=1``: ``malloc`` advises transparent huge pages on the memory it maps, so
  a fresh 2 MiB region takes one fault instead of 512 (the kernel's THP mode ``madvise``, the
  common default, only gives huge pages to memory advised so);
* ``glibc.malloc.mmap_threshold=131072``: glibc's initial threshold, held fixed (by default glibc
  raises it up to 32 MiB as large blocks are freed), so large buffers stay mapped on their own,
  THP-eligible, and grow by ``mremap`` instead of being copied by ``realloc``.

Arrow's own allocator (mimalloc, in pyarrow's wheels) keeps the pages that Arrow frees for Arrow
alone, so what a Parquet decode or an IPC read frees is not what numpy allocates next, and the
process faults in fresh pages for both. The command runs Arrow on the system allocator
(``ARROW_DEFAULT_MEMORY_POOL=system``, :data:`ARROW_POOL`): Arrow's buffers then come from glibc's
heap like every array's, and the clustering stage's kept memory serves both (night 25 of the
streaming benchmark: 25.1 → 21.8 s, night 3 unchanged; ``docs/benchmarks/streaming.md``).

glibc reads tunables only when a process starts (and Arrow its pool's variable when it first
allocates), so :func:`reexec_with_tuned_allocator` restarts the command-line process once with
them set in ``GLIBC_TUNABLES`` and the environment (values the user already set win). It does
nothing off glibc, or when ``CURATION_TUNE_MALLOC=0``. A library caller gets the same effect by
starting Python with :func:`tuned_environ`'s variables.

The clustering stage runs inside :func:`reuse_freed_memory`: while it runs, ``malloc`` keeps what
is freed for reuse instead of unmapping it (``mallopt``, which can change at run time).
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator, Mapping
from typing import Any

#: the tunables the command line runs with (name, value)
MALLOC_TUNABLES: tuple[tuple[str, str], ...] = (
    ("glibc.malloc.hugetlb", "1"),
    ("glibc.malloc.mmap_threshold", "131072"),
)
#: the environment variable and value that put Arrow on the system allocator (glibc's heap)
ARROW_POOL: tuple[str, str] = ("ARROW_DEFAULT_MEMORY_POOL", "system")
#: set to ``0`` (or ``false``/``no``/``off``) to keep the allocator's defaults
OPT_OUT = "CURATION_TUNE_MALLOC"


def glibc_version() -> str | None:
    """``'2.36'`` when this process runs on glibc, else None."""
    try:
        found = os.confstr("CS_GNU_LIBC_VERSION")
    except (AttributeError, ValueError, OSError):
        return None
    if not found or not found.startswith("glibc "):
        return None
    return found.split()[1]


def _parse(tunables: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in tunables.split(":"):
        name, sep, value = item.partition("=")
        if name and sep:
            out[name] = value
    return out


def tuned_environ(environ: Mapping[str, str] | None = None, *, glibc: str | None = "auto") -> dict[str, str] | None:
    """``environ`` with :data:`MALLOC_TUNABLES` added to ``GLIBC_TUNABLES`` and :data:`ARROW_POOL`
    set, or None when nothing is to change (not glibc, opted out, or everything already set, by us
    or the user)."""
    env = dict(os.environ if environ is None else environ)
    if (glibc_version() if glibc == "auto" else glibc) is None:
        return None
    if env.get(OPT_OUT, "").strip().lower() in {"0", "false", "no", "off"}:
        return None
    current = env.get("GLIBC_TUNABLES", "")
    have = _parse(current)
    missing = [f"{k}={v}" for k, v in MALLOC_TUNABLES if k not in have]
    pool = ARROW_POOL[0] not in env
    if not missing and not pool:
        return None
    if missing:
        env["GLIBC_TUNABLES"] = ":".join([t for t in current.split(":") if t] + missing)
    if pool:
        env[ARROW_POOL[0]] = ARROW_POOL[1]
    return env


def release_arrow_memory() -> None:
    """Hand the memory Arrow's pool keeps back to the system, unless the pool is the system
    allocator's: what Arrow freed is then glibc's free memory, which the next arrays reuse (a
    trim would unmap it and they would fault in fresh pages)."""
    import pyarrow as pa

    pool = pa.default_memory_pool()
    if pool.backend_name != "system":
        pool.release_unused()


def allocator_tunables(environ: Mapping[str, str] | None = None) -> dict[str, str]:
    """The :data:`MALLOC_TUNABLES` in effect for this process (read back from its environment)."""
    env = os.environ if environ is None else environ
    if glibc_version() is None:
        return {}
    have = _parse(env.get("GLIBC_TUNABLES", ""))
    return {k: have[k] for k, _ in MALLOC_TUNABLES if k in have}


def reexec_with_tuned_allocator() -> None:
    """Restart this process (same interpreter, options and arguments) with the tuned allocator;
    returns only when no restart is needed or possible."""
    env = tuned_environ()
    if env is None or not getattr(sys, "orig_argv", None) or not sys.executable:
        return
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        os.execve(sys.executable, list(sys.orig_argv), env)
    except OSError:  # cannot restart (e.g. the interpreter moved): run with the defaults
        return


#: mallopt(3) parameters (glibc's malloc.h) and glibc's defaults for them
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_DEFAULTS = {_M_MMAP_MAX: ("glibc.malloc.mmap_max", 65536), _M_TRIM_THRESHOLD: ("glibc.malloc.trim_threshold", 128 * 1024)}
#: the trim threshold while freed memory is kept (mallopt takes a C int)
_NEVER_TRIM = 2**31 - 1


def _libc() -> Any:
    import ctypes
    import ctypes.util

    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")


@contextlib.contextmanager
def reuse_freed_memory(environ: Mapping[str, str] | None = None) -> Iterator[bool]:
    """While the block runs, glibc ``malloc`` keeps the memory its callers free and serves later
    requests from it: no block gets a mapping of its own (``M_MMAP_MAX`` 0) and the heap is not
    trimmed. A clustering run frees and allocates arrays of the summary's size many times over,
    and each fresh mapping costs first-touch page faults (on a virtual machine, the kernel zeroing
    pages the host must back) that reuse avoids (decision 0012). On exit glibc's settings come
    back (those the user set in ``GLIBC_TUNABLES`` too) and the free memory goes back to the
    kernel (``malloc_trim``). Only in a process that runs with the command's tunables
    (:func:`allocator_tunables`), so never in a library caller's; yields whether it took effect."""
    env = os.environ if environ is None else environ
    active = bool(allocator_tunables(env))
    libc = None
    if active:
        try:
            libc = _libc()
            active = bool(libc.mallopt(_M_MMAP_MAX, 0)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, _NEVER_TRIM))
        except (OSError, AttributeError):
            active = False
    try:
        yield active
    finally:
        if active and libc is not None:
            user = _parse(env.get("GLIBC_TUNABLES", ""))
            for param, (name, default) in _DEFAULTS.items():
                value = user.get(name, "")
                libc.mallopt(param, min(int(value), _NEVER_TRIM) if value.isdigit() else default)
            libc.malloc_trim(0)
