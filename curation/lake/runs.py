"""Run records: run ids that sort in creation order, and one ``runs`` row per stage run."""

from __future__ import annotations

import datetime as dt
import json
import threading
import uuid
from typing import TYPE_CHECKING, Any

import pyarrow as pa

from curation import __version__, tables

if TYPE_CHECKING:
    from curation.lake.lake import Lake

_last_run_time: list[dt.datetime] = []
_run_id_lock = threading.Lock()


def new_run_id(now: dt.datetime | None = None) -> str:
    """A unique run id that sorts in creation order: ``YYYYMMDDTHHMMSS.ffffffZ-<8 hex>`` (UTC).

    The stages compare run ids as strings to find the newest run (e.g. whether states were built
    after the last selection), so the time has microseconds, and within one process a later call
    always gets a later time. (Ids of whole seconds let two runs in the same second sort by their
    random suffix: a nightly run could then skip its selection.)"""
    now = (now or dt.datetime.now(dt.UTC)).astimezone(dt.UTC)
    with _run_id_lock:
        if _last_run_time and now <= _last_run_time[0]:
            now = _last_run_time[0] + dt.timedelta(microseconds=1)
        _last_run_time[:] = [now]
    return now.strftime("%Y%m%dT%H%M%S.%fZ") + "-" + uuid.uuid4().hex[:8]


def record_run(
    lake: Lake,
    run_id: str,
    command: str,
    status: str,
    started: dt.datetime,
    *,
    params: Any = None,
    counts: Any = None,
    timings: dict[str, float] | None = None,
    partitions: list[dict[str, Any]] | None = None,
    error: str | None = None,
) -> None:
    """Append one row to ``runs`` (one commit): what a stage did, with its parameters and counts."""
    row = {
        "run_id": [run_id],
        "command": [command],
        "status": [status],
        "started_at": [started],
        "finished_at": [dt.datetime.now(dt.UTC)],
        "params": [dumps(params or {})],
        "partitions": [partitions or []],
        "counts": [dumps(counts or {})],
        "timings": [dumps({k: round(v, 4) for k, v in (timings or {}).items()})],
        "error": [error],
        "curation_version": [__version__],
    }
    lake.write("runs", pa.table(row, schema=tables.RUNS.remove_metadata()), mode="append")


def dumps(obj: Any) -> str:
    """Compact, deterministic JSON for the run record."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)
