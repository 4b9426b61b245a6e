"""One run per lake at a time: a lock file that survives its holder's crash and is detected stale.

The lock is ``<lake>/_curation.lock``, created atomically (O_CREAT | O_EXCL on a local disk; a
conditional write, create-if-absent, on an object store) with the holder's host, pid, run id and
start time. A lock is stale when its holder's process is gone (same host) or it is older than
``stale_after_s``; a stale lock is taken over (with a warning), a live one refused. On a store
without conditional writes the create is a check and then a write, so the lock is advisory there.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import os
import socket
from pathlib import Path
from types import TracebackType
from typing import Any

from curation.errors import CurationError
from curation.lake import Lake, parent_of

log = logging.getLogger(__name__)

EXIT_LOCKED = 4


class LockedError(CurationError):
    """Another run holds the lake's lock."""

    exit_code = EXIT_LOCKED


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class LakeLock:
    def __init__(self, lake: Lake | str | Path, run_id: str, stale_after_s: float = 12 * 3600) -> None:
        self.lake = lake if isinstance(lake, Lake) else Lake(lake)
        self.path = self.lake.path("_curation.lock")
        self.run_id = run_id
        self.stale_after_s = stale_after_s
        self.took_over: dict[str, Any] | None = None

    def holder(self) -> dict[str, Any] | None:
        try:
            info: dict[str, Any] = json.loads(self.lake.read_text(self.path))
            return info
        except (FileNotFoundError, json.JSONDecodeError):
            return None

    def _stale(self, info: dict[str, Any] | None) -> bool:
        if info is None:
            return True  # unreadable: a holder that died while writing it
        try:
            started = dt.datetime.fromisoformat(info["started_at"])
        except (KeyError, ValueError):
            return True
        age = (dt.datetime.now(dt.UTC) - started).total_seconds()
        if age > self.stale_after_s:
            return True
        return info.get("host") == socket.gethostname() and not _alive(int(info.get("pid", -1)))

    def acquire(self) -> None:
        self.lake.makedirs(parent_of(self.path))
        body = json.dumps({"host": socket.gethostname(), "pid": os.getpid(), "run_id": self.run_id,
                           "started_at": dt.datetime.now(dt.UTC).isoformat()})
        for _ in range(2):
            try:
                self.lake.create_exclusive(self.path, body.encode())
            except FileExistsError:
                info = self.holder()
                if not self._stale(info):
                    who = info or {}
                    raise LockedError(
                        f"another curation run holds {self.path} (run {who.get('run_id')}, pid {who.get('pid')} on "
                        f"{who.get('host')}, since {who.get('started_at')}); try again when it has finished"
                    ) from None
                log.warning("taking over a stale lock %s: %s", self.path, info)
                self.took_over = info
                self.lake.remove(self.path)
                continue
            return
        raise LockedError(f"could not take {self.path}: another run took it at the same moment")

    def release(self) -> None:
        info = self.holder()
        if info and info.get("run_id") == self.run_id and info.get("pid") == os.getpid():
            self.lake.remove(self.path)

    def __enter__(self) -> LakeLock:
        self.acquire()
        return self

    def __exit__(self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        self.release()
