"""Shared pieces of the importers: the summary, the error, angle helpers and the lake writer.

Files are written the way :mod:`curation.synth.writer` writes them: Parquet under
``<lake>/drive_logs/date=YYYY-MM-DD/[vehicle_id=<v>/]<name>.parquet``, rows sorted by
(log_id, timestamp_us), written to a hidden temporary name in the same folder and renamed into
place (readers never see half a file; discovery skips names starting with ``.``; on an object
store, where an object appears whole when written, directly under its name). A file's name is
a function of the input only, so importing the same input again replaces the same files; a file
of the same name left in another partition by an earlier import (e.g. another ``--start``) is
removed after the new files are in place.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os
import re
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from curation.errors import InputError
from curation.lake import Lake, Location, is_url, join, name_of

__all__ = [
    "ImportSummary",
    "ImporterError",
    "wrap_angle",
    "yaw_from_quaternion",
    "utc_date",
    "safe_name",
    "DriveLogWriter",
    "write_record",
    "read_record",
]

_EXAMPLES = 5  # examples kept per skip reason


class ImporterError(InputError):
    """The input cannot be imported at all (missing table, unreadable file, nothing to import).

    ``path`` names the file or folder at fault.
    """

    def __init__(self, message: str, *, path: str | os.PathLike[str] | None = None) -> None:
        super().__init__(message)
        self.path = None if path is None else str(path)


@dataclass
class ImportSummary:
    """What one importer run wrote.

    rows / logs: drive-log rows and logs written; files: the Parquet files written (absolute
    paths, sorted); dates: the date partitions touched (ISO, sorted); skipped: reason → count of
    things left out (rows, scenes, files), with up to five examples each in ``skipped_examples``;
    notes: importer-specific facts (e.g. scenes without CAN bus data); removed: stale files of an
    earlier import deleted; record: the JSON import record written under ``<lake>/imports/``.
    """

    source: str
    lake: str
    rows: int = 0
    logs: int = 0
    files: list[str] = field(default_factory=list)
    dates: list[str] = field(default_factory=list)
    skipped: dict[str, int] = field(default_factory=dict)
    skipped_examples: dict[str, list[str]] = field(default_factory=dict)
    notes: dict[str, Any] = field(default_factory=dict)
    removed: list[str] = field(default_factory=list)
    record: str | None = None
    seconds: float = 0.0

    def skip(self, reason: str, example: str | None = None, count: int = 1) -> None:
        """Count ``count`` things left out for ``reason`` (keeping a few examples)."""
        if count <= 0:
            return
        self.skipped[reason] = self.skipped.get(reason, 0) + count
        if example is not None:
            ex = self.skipped_examples.setdefault(reason, [])
            if len(ex) < _EXAMPLES:
                ex.append(example)

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "lake": self.lake,
            "rows": int(self.rows),
            "logs": int(self.logs),
            "files": list(self.files),
            "dates": list(self.dates),
            "skipped": dict(sorted(self.skipped.items())),
            "skipped_examples": {k: list(v) for k, v in sorted(self.skipped_examples.items())},
            "notes": _jsonable(self.notes),
            "removed": list(self.removed),
            "record": self.record,
            "seconds": round(float(self.seconds), 3),
        }


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | set):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    return obj


# ---- angles and times -----------------------------------------------------------------------------
def wrap_angle(a: Any) -> Any:
    """Wrap radians to (−π, π]; −π maps to +π. Works on floats and numpy arrays."""
    out = np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2.0 * np.pi)
    return float(out) if np.ndim(out) == 0 else out


def yaw_from_quaternion(w: Any, x: Any, y: Any, z: Any) -> Any:
    """Yaw (rotation about +z, CCW from +x, radians) of quaternions given as [w, x, y, z].

    atan2(2(wz + xy), 1 − 2(y² + z²)), written as atan2(2(wz + xy), w² + x² − y² − z²), which is
    the same for unit quaternions and does not depend on the norm for the others.
    """
    w, x, y, z = (np.asarray(v, dtype=np.float64) for v in (w, x, y, z))
    out = np.arctan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)
    return float(out) if np.ndim(out) == 0 else out


def utc_date(timestamp_us: int) -> dt.date:
    """The UTC calendar date of an epoch-microsecond timestamp."""
    return (dt.datetime(1970, 1, 1, tzinfo=dt.UTC) + dt.timedelta(microseconds=int(timestamp_us))).date()


_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def safe_name(value: str) -> str:
    """A file/folder-name-safe version of ``value`` (runs of other characters become ``_``)."""
    out = _UNSAFE.sub("_", str(value)).strip("._")
    return out or "unnamed"


# ---- writing -------------------------------------------------------------------------------------
_BASE = [("log_id", pa.string()), ("timestamp_us", pa.int64()), ("x", pa.float64()),
         ("y", pa.float64()), ("yaw", pa.float64())]
_OPTIONAL = [("vehicle_id", pa.string()), ("speed", pa.float64()), ("accel", pa.float64()),
             ("yaw_rate", pa.float64())]


def drive_table(columns: Mapping[str, Any]) -> pa.Table:
    """A drive-log table with the contract types: the five required columns, then whichever of
    vehicle_id / speed / accel / yaw_rate are given (absent ones are left out, not nulled), sorted
    by (log_id, timestamp_us)."""
    fields = list(_BASE) + [f for f in _OPTIONAL if f[0] in columns]
    unknown = set(columns) - {name for name, _ in fields}
    if unknown:
        raise ValueError(f"not drive-log columns: {sorted(unknown)}")
    schema = pa.schema(fields)
    arrays = []
    for name, typ in fields:
        col = columns[name]
        arrays.append(col if isinstance(col, pa.Array | pa.ChunkedArray) else pa.array(col, type=typ))
    table = pa.Table.from_arrays(arrays, schema=schema)
    return table.sort_by([("log_id", "ascending"), ("timestamp_us", "ascending")])


class DriveLogWriter:
    """Writes importer files into a lake and cleans up what an earlier import of the same input
    left elsewhere.

    ``stem_prefix``: every file this importer writes is named ``<stem_prefix><something>.parquet``;
    only such files are ever removed, and only when a file of the same name was written to another
    partition by this writer.
    """

    def __init__(self, lake: str | os.PathLike[str] | Lake, stem_prefix: str) -> None:
        if not stem_prefix:
            raise ValueError("stem_prefix must not be empty")
        self.store = lake if isinstance(lake, Lake) else Lake(lake)
        self.lake = self.store.root
        self.root = self.store.drive_logs
        self.stem_prefix = stem_prefix
        self.written: list[Any] = []  # Path, or URL on an object store
        self._existing: dict[str, list[Any]] | None = None

    def _index(self) -> dict[str, list[Any]]:
        """Files already in the lake named like ours: name → paths."""
        if self._existing is None:
            found: dict[str, list[Any]] = {}
            if not self.store.local:
                if self.store.isdir(self.root):
                    for url in self.store.find(self.root):
                        n = name_of(url)
                        if n.startswith(self.stem_prefix) and n.endswith(".parquet"):
                            found.setdefault(n, []).append(url)
            elif self.root.is_dir():  # type: ignore[union-attr]
                for dirpath, _dirs, names in os.walk(self.root):
                    for n in names:
                        if n.startswith(self.stem_prefix) and n.endswith(".parquet"):
                            found.setdefault(n, []).append(Path(dirpath) / n)
            self._existing = found
        return self._existing

    def path_for(self, date: dt.date, name: str, vehicle: str | None = None) -> Location:
        if not name.startswith(self.stem_prefix) or not name.endswith(".parquet") or "/" in name:
            raise ValueError(f"bad file name {name!r}")
        d = join(self.root, f"date={date.isoformat()}")
        if vehicle is not None:
            d = join(d, f"vehicle_id={safe_name(vehicle)}")
        return join(d, name)

    def write(self, date: dt.date, name: str, table: pa.Table, vehicle: str | None = None) -> Location:
        """Write ``table`` (already a :func:`drive_table`) atomically; returns the final path."""
        return self.write_tables(date, name, table.schema, [table], vehicle)

    def write_tables(self, date: dt.date, name: str, schema: pa.Schema, tables: Iterable[pa.Table],
                     vehicle: str | None = None) -> Location:
        """Write ``tables`` (drive-log tables of ``schema``, in file order) one after the other as
        one file, atomically, holding one table at a time; returns the final path. Each table is
        written as row groups of at most 2^20 rows."""
        self._index()  # snapshot before the first write
        path = self.path_for(date, name, vehicle)
        if is_url(path):
            with self.store.open(path, "wb") as f:  # an object appears whole when it is closed
                _write_parquet(f, schema, tables)
            self.written.append(path)
            return path
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.parent / f".{name}.{os.getpid()}.tmp"
        try:
            _write_parquet(tmp, schema, tables)
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
        self.written.append(path)
        return path

    def remove_stale(self, names: Iterable[str] | None = None) -> list[Path]:
        """Delete files named like a written one (or like ``names``) that sit in another partition.

        Call after all writes. Empty partition folders left behind are removed too.
        """
        if not self.store.local:
            written_urls = set(self.written)
            wanted = set(names) if names is not None else {name_of(p) for p in self.written}
            removed = []
            for name in sorted(wanted):
                for old in self._index().get(name, []):
                    if old in written_urls or not self.store.exists(old):
                        continue
                    self.store.remove(old)  # an object store has no empty folders to prune
                    removed.append(old)
            return removed
        written = {p.resolve() for p in self.written}
        wanted = set(names) if names is not None else {p.name for p in self.written}
        removed = []
        for name in sorted(wanted):
            for old in self._index().get(name, []):
                if old.resolve() in written or not old.exists():
                    continue
                old.unlink()
                removed.append(old)
                _prune_empty(old.parent, self.root)
        return removed


#: rows per row group of the drive-log files
ROW_GROUP_ROWS = 1 << 20


def _write_parquet(where: Any, schema: pa.Schema, tables: Iterable[pa.Table]) -> None:
    with pq.ParquetWriter(where, schema, compression="snappy") as out:
        for table in tables:
            out.write_table(table, row_group_size=ROW_GROUP_ROWS)


def _prune_empty(folder: Path, stop: Path) -> None:
    folder, stop = folder.resolve(), stop.resolve()
    while folder != stop and stop in folder.parents:
        try:
            folder.rmdir()  # only succeeds when empty
        except OSError:
            return
        folder = folder.parent


# ---- the runs record -----------------------------------------------------------------------------
def recorded_import(lake: str | os.PathLike[str] | Lake, source: str, params: Mapping[str, Any],
                    fn: Callable[[], ImportSummary]) -> ImportSummary:
    """Run the import ``fn`` and append its row to ``runs`` (command ``import``): ``success`` with
    the counts, or ``failed`` with the error (re-raised); the run id lands in ``notes['run_id']``."""
    from curation.lake import new_run_id, record_run

    store = lake if isinstance(lake, Lake) else Lake(lake)
    run_id, started = new_run_id(), dt.datetime.now(dt.UTC)
    run_params = {"source": source, **params}
    try:
        summary = fn()
    except BaseException as exc:
        try:
            record_run(store, run_id, "import", "failed", started, params=run_params,
                       error=f"{type(exc).__name__}: {exc}")
        except Exception:  # noqa: BLE001 - never mask the import's own error with a bookkeeping one
            import logging

            logging.getLogger(__name__).exception("could not record the failed import %s", run_id)
        raise
    counts = {"rows": summary.rows, "logs": summary.logs, "files": len(summary.files),
              "rows_quarantined": dict(sorted(summary.skipped.items())), "files_removed": len(summary.removed)}
    record_run(store, run_id, "import", "success", started, params=run_params, counts=counts,
               timings={"total_s": summary.seconds})
    summary.notes["run_id"] = run_id
    return summary


# ---- import records ------------------------------------------------------------------------------
def record_path(lake: str | os.PathLike[str] | Lake, name: str) -> Location:
    return (lake if isinstance(lake, Lake) else Lake(lake)).path("imports", f"{safe_name(name)}.json")


def read_record(lake: str | os.PathLike[str] | Lake, name: str) -> dict[str, Any] | None:
    """The JSON import record ``<lake>/imports/<name>.json``, or None (missing or unreadable)."""
    store = lake if isinstance(lake, Lake) else Lake(lake)
    p = record_path(store, name)
    try:
        with store.open(p, "r") as fh:
            data = json.load(fh)
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def write_record(lake: str | os.PathLike[str] | Lake, name: str, record: Mapping[str, Any]) -> Location:
    """Write ``<lake>/imports/<name>.json`` atomically (temporary name, then rename; on an object
    store directly: an object appears whole)."""
    store = lake if isinstance(lake, Lake) else Lake(lake)
    p = record_path(store, name)
    if is_url(p):
        store.write_text(p, json.dumps(_jsonable(record), indent=1, sort_keys=True, allow_nan=False) + "\n")
        return p
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.parent / f".{p.name}.{os.getpid()}.tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(_jsonable(record), fh, indent=1, sort_keys=True, allow_nan=False)
        fh.write("\n")
    os.replace(tmp, p)
    return p


def now_iso() -> str:
    return dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")


class Timer:
    def __init__(self) -> None:
        self.t0 = time.perf_counter()

    def __call__(self) -> float:
        return time.perf_counter() - self.t0


def finite(value: float) -> bool:
    return math.isfinite(value)
