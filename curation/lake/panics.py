"""Keep the panic reports of deltalake's Rust core off the terminal.

When deltalake's Rust core panics (a full disk can make it), Rust's panic hook writes a report
(``thread '…' panicked at …``, the message, a ``note: run with `RUST_BACKTRACE=1` …`` line or a
backtrace) straight to file descriptor 2, before Python sees the error; neither deltalake nor pyo3
can turn that hook off from Python, and a ``sys.stderr`` swap does not see output written to the
descriptor. :func:`quiet_panics` points descriptor 2 at an in-memory file (a deleted temporary
file where the system has no memfd) for the duration of one call, then puts it back, writes
everything captured that is not a panic report to descriptor 2 again (a real warning is only
delayed to the end of the call, never lost) and logs the panic reports at debug level (``--debug``
shows them). The error itself reaches the caller as usual: a ``PanicException`` carries the panic
message, and the lake turns it into a one-line ``LakeError``.

Threads: descriptor 2 belongs to the process, so while a call is inside the window, output of other
threads to it is captured too (and written out when the window closes). Calls of several threads
share one window: it opens with the first and closes, in a ``finally``, when the last one leaves.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import sys
import tempfile
import threading
from collections.abc import Iterator

log = logging.getLogger(__name__)

_HEADER = re.compile(r"thread '[^']*'(?: \(\d+\))? panicked at ")
_NOTE = re.compile(r"note: (?:run with `RUST_BACKTRACE|Some details are omitted)")
_FRAME = re.compile(r"\s+(?:\d+: |at )")

_lock = threading.Lock()
_users = 0
_saved: int | None = None  # the descriptor that fd 2 was before the window opened
_capture: int | None = None  # the in-memory file that fd 2 points at while it is open


def split_panic_reports(text: str) -> tuple[str, list[str]]:
    """``text`` written to stderr, as (the text that is not a Rust panic report, the reports).

    A report starts at a ``thread '…' panicked at`` line (with the blank line Rust prints before it)
    and ends with the ``note: …`` line or the backtrace that follow the message. A panic after the
    first of a process has no note: its message then ends at the first blank line."""
    lines = text.splitlines(keepends=True)
    kept: list[str] = []
    reports: list[str] = []
    i = 0
    while i < len(lines):
        if not _HEADER.match(lines[i]):
            kept.append(lines[i])
            i += 1
            continue
        if kept and not kept[-1].strip():
            kept.pop()  # the blank line before the header is Rust's
        end = _report_end(lines, i)
        reports.append("".join(lines[i:end]).rstrip("\n"))
        i = end
    return "".join(kept), reports


def _report_end(lines: list[str], start: int) -> int:
    """The index just past the panic report whose header is ``lines[start]``."""
    i = start + 1
    terminated = False
    for ln in lines[i:]:
        if _HEADER.match(ln):
            break
        if _NOTE.match(ln) or ln.rstrip("\n") == "stack backtrace:":
            terminated = True
            break
    while i < len(lines) and not _HEADER.match(lines[i]):  # the message
        line = lines[i].rstrip("\n")
        if line == "stack backtrace:" or _NOTE.match(line):
            break
        if not terminated and not line.strip():
            return i
        i += 1
    if i < len(lines) and lines[i].rstrip("\n") == "stack backtrace:":
        i += 1
        while i < len(lines) and _FRAME.match(lines[i]):
            i += 1
    if i < len(lines) and _NOTE.match(lines[i]):
        i += 1
    return i


def _open_window() -> bool:
    """Point fd 2 at a new capture file; False (and fd 2 as it was) when fd 2 cannot be redirected."""
    global _saved, _capture
    _flush_stderr()
    try:
        saved = os.dup(2)
    except OSError:
        return False
    try:
        if hasattr(os, "memfd_create"):  # in memory: a full disk does not stop it
            capture = os.memfd_create("curation-stderr", os.MFD_CLOEXEC)
        else:
            capture, path = tempfile.mkstemp(prefix="curation-stderr-")
            os.unlink(path)
        # appends: threads writing at once would otherwise race on the file offset (a memfd is not
        # opened with the atomic offset of regular files) and overwrite each other's lines
        if sys.platform != "win32":
            import fcntl

            fcntl.fcntl(capture, fcntl.F_SETFL, fcntl.fcntl(capture, fcntl.F_GETFL) | os.O_APPEND)
        os.dup2(capture, 2)
    except OSError:
        os.close(saved)
        return False
    _saved, _capture = saved, capture
    return True


def _close_window() -> bytes:
    """Put fd 2 back and return what was written to it while the window was open."""
    global _saved, _capture
    assert _saved is not None and _capture is not None
    saved, capture, _saved, _capture = _saved, _capture, None, None
    try:
        _flush_stderr()
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    try:
        size = os.fstat(capture).st_size
        return os.pread(capture, size, 0) if size else b""
    except OSError:  # not readable back: the call's own outcome matters more than its output
        return b""
    finally:
        os.close(capture)


def _flush_stderr() -> None:
    with contextlib.suppress(Exception):  # a closed or replaced stream: nothing of ours is buffered in it
        if sys.stderr is not None:
            sys.stderr.flush()


def _emit(captured: bytes) -> None:
    """Write ``captured`` to fd 2 again, less its Rust panic reports (logged at debug level)."""
    if not captured:
        return
    kept, reports = split_panic_reports(captured.decode("utf-8", "replace"))
    for report in reports:
        log.debug("deltalake's Rust core panicked:\n%s", report)
    data = kept.encode("utf-8", "replace") if reports else captured
    with contextlib.suppress(OSError):  # stderr gone: there is nowhere to show it
        while data:
            data = data[os.write(2, data):]


@contextlib.contextmanager
def quiet_panics() -> Iterator[None]:
    """Run the body with Rust panic reports kept off file descriptor 2 (see the module's doc).

    Without a usable fd 2 (closed, not duplicable) the body runs as it is."""
    global _users
    with _lock:
        opened = _users > 0 or _open_window()
        if opened:
            _users += 1
    if not opened:
        log.debug("cannot redirect file descriptor 2; Rust panic reports are not filtered")
        yield
        return
    try:
        yield
    finally:
        with _lock:
            _users -= 1
            if _users == 0:
                _emit(_close_window())
