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

glibc reads tunables only when a process starts, so :func:`reexec_with_tuned_allocator` restarts
the command-line process once with them set in ``GLIBC_TUNABLES`` (values the user already set
there win). It does nothing off glibc, or when ``CURATION_TUNE_MALLOC=0``. A library caller gets
the same effect by starting Python with :func:`tuned_environ`'s variables.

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
    """``environ`` with :data:`MALLOC_TUNABLES` added to ``GLIBC_TUNABLES``, or None when nothing
    is to change (not glibc, opted out, or every tunable already set, by us or the user)."""
    env = dict(os.environ if environ is None else environ)
    if (glibc_version() if glibc == "auto" else glibc) is None:
        return None
    if env.get(OPT_OUT, "").strip().lower() in {"0", "false", "no", "off"}:
        return None
    current = env.get("GLIBC_TUNABLES", "")
    have = _parse(current)
    missing = [f"{k}={v}" for k, v in MALLOC_TUNABLES if k not in have]
    if not missing:
        return None
    env["GLIBC_TUNABLES"] = ":".join([t for t in current.split(":") if t] + missing)
    return env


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
