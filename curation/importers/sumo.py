"""SUMO floating-car data (``sumo --fcd-output``) → drive logs, one log per vehicle trip.

Input: the FCD XML (``<fcd-export><timestep time=".."><vehicle id x y angle speed .../>``), plain
or gzip-compressed, streamed with ``iterparse`` (elements cleared as they are read, so the file
is never held in memory), or the CSV that SUMO's ``tools/xml/xml2csv.py`` makes of it
(``timestep_time;vehicle_id;vehicle_x;vehicle_y;vehicle_angle;vehicle_speed;...``; ``;`` or
``,`` separated; bare names ``time,id,x,y,angle,speed`` are accepted too).

Mapping: x, y are the network's projected metres (do not use ``--fcd-output.geo``); SUMO's
``angle`` is degrees clockwise from north, so yaw = radians(90 − angle) wrapped to (−π, π]
(270° → +π); speed m/s; accel from the ``acceleration`` attribute (``--fcd-output.acceleration``)
when present; yaw_rate is not written (derived downstream). timestamp_us = start_us +
round(time · 1e6). ``log_id`` = prefix + vehicle id; a vehicle whose timesteps have a gap longer
than ``gap_s`` starts a new log ``<id>-1``, ``<id>-2``, … (SUMO reuses ids of vehicles that left).
``vehicle_id`` = prefix + vehicle id is written as a column (not a partition folder: simulations
have thousands of vehicles and numeric ids). Persons and containers are skipped and counted.

Memory follows the largest bucket, not the file: parsed rows are held in compact columns for ``CHUNK_ROWS``
rows at a time, then spilled by vehicle to bucket files (Arrow IPC, in a temporary folder), about
one bucket per ``BUCKET_BYTES`` of input (at most ``MAX_BUCKETS``), so that every vehicle's rows
are whole in one bucket. Each bucket in turn is split into logs in memory and written, per date
partition, to a run file sorted by (log_id, timestamp_us); each date partition's file is then
written by merging the buckets' runs log by log, one row group (2^20 rows) at a time: one Parquet
file per date partition, ``<lake>/drive_logs/date=D/sumo-<prefix><stem>.parquet``. The temporary
folder needs about 60–70 bytes of disk a row.
"""

from __future__ import annotations

import csv
import datetime as dt
import gzip
import io
import math
import os
import shutil
import tempfile
import xml.etree.ElementTree as ET
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Iterator
from typing import IO, Any

import numpy as np
import pyarrow as pa

from curation.lake import Lake, location
from curation.progress import ProgressFn, null_progress

from ._common import (
    ROW_GROUP_ROWS,
    DriveLogWriter,
    ImporterError,
    ImportSummary,
    Timer,
    drive_table,
    now_iso,
    recorded_import,
    safe_name,
    utc_date,
    wrap_angle,
    write_record,
)

__all__ = ["import_sumo", "sumo_yaw", "DEFAULT_START", "DEFAULT_GAP_S", "FILE_PREFIX"]

DEFAULT_START = dt.datetime(2024, 1, 1, tzinfo=dt.UTC)
DEFAULT_GAP_S = 5.0
FILE_PREFIX = "sumo-"
_PROGRESS_EVERY = 200_000
#: rows parsed before they are spilled to the bucket files on disk
CHUNK_ROWS = 1 << 19
#: (uncompressed) input bytes per bucket: one bucket's rows are split into logs in memory
BUCKET_BYTES = 32 << 20
MAX_BUCKETS = 256
_GZIP_RATIO = 8  # a guess of the uncompressed size of a .gz FCD file, for the bucket count
_BATCH_ROWS = 1 << 16

_CSV_ALIASES = {
    "time": ("timestep_time", "time", "timestep"),
    "id": ("vehicle_id", "id"),
    "x": ("vehicle_x", "x"),
    "y": ("vehicle_y", "y"),
    "angle": ("vehicle_angle", "angle"),
    "speed": ("vehicle_speed", "speed"),
    "accel": ("vehicle_acceleration", "acceleration", "accel"),
}


def sumo_yaw(angle_deg: Any) -> Any:
    """SUMO angle (degrees, clockwise from north) → yaw (radians, CCW from +x, in (−π, π])."""
    return wrap_angle(np.radians(90.0 - np.asarray(angle_deg, dtype=np.float64)))


def _start_us(start: dt.datetime | dt.date | str | float | int) -> int:
    """UTC epoch µs of ``start``: a datetime (naive = UTC), a date (midnight UTC), an ISO string
    (``Z`` allowed) or epoch seconds."""
    if isinstance(start, bool):
        raise ImporterError(f"start must be a datetime, ISO string or epoch seconds, not {start!r}")
    if isinstance(start, int | float):
        if not math.isfinite(start):
            raise ImporterError(f"start must be finite, got {start!r}")
        return int(round(float(start) * 1e6)) if isinstance(start, float) else int(start) * 1_000_000
    if isinstance(start, str):
        s = start.strip()
        try:
            start = dt.datetime.fromisoformat(s[:-1] + "+00:00" if s.endswith(("Z", "z")) else s)
        except ValueError as exc:
            raise ImporterError(f"start {s!r} is not an ISO date/datetime") from exc
    if isinstance(start, dt.date) and not isinstance(start, dt.datetime):
        start = dt.datetime(start.year, start.month, start.day)
    if not isinstance(start, dt.datetime):
        raise ImporterError(f"start must be a datetime, ISO string or epoch seconds, not {start!r}")
    if start.tzinfo is None:
        start = start.replace(tzinfo=dt.UTC)
    delta = start - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
    return (delta.days * 86_400 + delta.seconds) * 1_000_000 + delta.microseconds


def _parse_time(value: str | None) -> float:
    """SUMO time: seconds (``12.50``) or, with ``--human-readable-time``, ``[D:]HH:MM:SS[.ss]``."""
    if value is None:
        raise ValueError("no time")
    v = value.strip()
    if ":" not in v:
        return float(v)
    parts = [float(p) for p in v.split(":")]
    if len(parts) == 3:
        return parts[0] * 3600 + parts[1] * 60 + parts[2]
    if len(parts) == 4:
        return parts[0] * 86400 + parts[1] * 3600 + parts[2] * 60 + parts[3]
    raise ValueError(f"bad time {value!r}")


_SPILL_SCHEMA = pa.schema([("vid", pa.int32()), ("t", pa.float64()), ("x", pa.float64()), ("y", pa.float64()),
                           ("angle", pa.float64()), ("speed", pa.float64()), ("accel", pa.float64())])
_isfinite = math.isfinite


def _bucket_count(size: int, gzipped: bool) -> int:
    """Buckets for an input of ``size`` bytes: about BUCKET_BYTES of (uncompressed) input each."""
    est = size * (_GZIP_RATIO if gzipped else 1)
    return max(1, min(MAX_BUCKETS, -(-est // BUCKET_BYTES)))


class _Spool:
    """Rows as they are parsed: compact typed arrays for at most ``chunk_rows`` rows, then spilled
    to ``buckets`` Arrow IPC files in ``folder`` by vehicle (vehicle number modulo ``buckets``), so
    every vehicle's rows end up in one bucket file, in input order."""

    def __init__(self, folder: Path, buckets: int, chunk_rows: int) -> None:
        self.folder, self.buckets, self.chunk_rows = folder, buckets, max(1, chunk_rows)
        self.names: dict[str, int] = {}
        self.has_speed = False
        self.has_accel = False
        self.rows = 0  # rows added, spilled ones included
        self.t_min, self.t_max = math.inf, -math.inf
        self._writers: dict[int, tuple[Any, Any]] = {}  # bucket → (file, IPC writer)
        self._new_chunk()

    def _new_chunk(self) -> None:
        self.vid, self.t, self.x, self.y = array("i"), array("d"), array("d"), array("d")
        self.angle, self.speed, self.accel = array("d"), array("d"), array("d")
        self._flush_at = self.rows + self.chunk_rows

    def add(self, t: float, vid: str, x: str | None, y: str | None, angle: str | None,
            speed: str | None, accel: str | None) -> bool:
        """Append one row; False (nothing appended) when a required value is missing or bad."""
        try:
            fx, fy, fa = float(x), float(y), float(angle)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            return False
        if not (_isfinite(fx) and _isfinite(fy) and _isfinite(fa) and _isfinite(t)):
            return False
        fs, fc = _opt_float(speed), _opt_float(accel)
        self.has_speed |= speed not in (None, "")
        self.has_accel |= accel not in (None, "")
        self.vid.append(self.names.setdefault(vid, len(self.names)))
        self.t.append(t)
        self.x.append(fx)
        self.y.append(fy)
        self.angle.append(fa)
        self.speed.append(fs)
        self.accel.append(fc)
        self.rows += 1
        if self.rows >= self._flush_at:
            self.flush()
        return True

    def __len__(self) -> int:
        return self.rows

    def flush(self) -> None:
        """Spill the rows held to the bucket files."""
        if not self.t:
            return
        cols = {name: np.frombuffer(getattr(self, name), dtype=np.int32 if name == "vid" else np.float64)
                for name in _SPILL_SCHEMA.names}
        self._new_chunk()
        self.t_min = min(self.t_min, float(cols["t"].min()))
        self.t_max = max(self.t_max, float(cols["t"].max()))
        bucket = cols["vid"] % self.buckets
        order = np.argsort(bucket, kind="stable")  # input order kept within a bucket
        ends = np.searchsorted(bucket[order], np.arange(1, self.buckets + 1))
        begin = 0
        for b, end in enumerate(ends.tolist()):
            if end > begin:
                sel = order[begin:end]
                batch = pa.record_batch([pa.array(cols[n][sel]) for n in _SPILL_SCHEMA.names], schema=_SPILL_SCHEMA)
                self._writer(b).write_batch(batch)
            begin = end

    def _writer(self, b: int) -> Any:
        if b not in self._writers:
            f = pa.OSFile(str(self.folder / f"bucket-{b}.arrows"), "wb")
            self._writers[b] = (f, pa.ipc.new_stream(f, _SPILL_SCHEMA))
        return self._writers[b][1]

    def close(self) -> list[tuple[int, Path]]:
        """Close the bucket files; returns (bucket, file) of those with rows."""
        for f, w in self._writers.values():
            w.close()
            f.close()
        done = sorted(self._writers)
        self._writers = {}
        return [(b, self.folder / f"bucket-{b}.arrows") for b in done]


def _opt_float(v: str | None) -> float:
    if v is None or v == "":
        return math.nan
    try:
        f = float(v)
    except ValueError:
        return math.nan
    return f if math.isfinite(f) else math.nan


# ---- reading -------------------------------------------------------------------------------------
def _open(path: Path) -> tuple[IO[bytes], IO[bytes]]:
    """(stream to parse, underlying file for progress)."""
    raw = open(path, "rb")  # noqa: SIM115 - closed by the caller
    magic = raw.read(2)
    raw.seek(0)
    if magic == b"\x1f\x8b":
        return gzip.GzipFile(fileobj=raw), raw
    return raw, raw


def _sniff_xml(stream: IO[bytes]) -> bool:
    head = stream.peek(512)[:512] if hasattr(stream, "peek") else b""
    text = head.lstrip(b"\xef\xbb\xbf").lstrip()
    return text.startswith(b"<")


def _read_xml(stream: IO[bytes], raw: IO[bytes], size: int, cols: _Spool, summary: ImportSummary,
              progress: ProgressFn) -> None:
    t: float | None = None
    t_bad = False
    root = None
    n = 0
    try:
        for event, el in ET.iterparse(stream, events=("start", "end")):
            if event == "start":
                if root is None:
                    root = el
                    if el.tag != "fcd-export":
                        raise ImporterError(f"not SUMO FCD output: root element <{el.tag}>, expected <fcd-export>")
                elif el.tag == "timestep":
                    try:
                        t, t_bad = _parse_time(el.get("time")), False
                    except ValueError:
                        t, t_bad = None, True
                continue
            tag = el.tag
            if tag == "vehicle":
                if t is None or t_bad:
                    summary.skip("bad_row", "vehicle outside a timestep or with a bad time")
                elif not el.get("id") or not cols.add(t, el.get("id", ""), el.get("x"), el.get("y"),
                                                      el.get("angle"), el.get("speed"), el.get("acceleration")):
                    summary.skip("bad_row", f"time {t}: {dict(el.attrib)}"[:200])
                el.clear()
                n += 1
                if n % _PROGRESS_EVERY == 0:
                    progress(raw.tell(), size, "sumo fcd")
            elif tag == "timestep":
                el.clear()
                if root is not None:
                    root.clear()  # drop the finished timesteps from the tree
                t = None
            elif tag in ("person", "container"):
                summary.skip(f"{tag}_rows")
                el.clear()
    except ET.ParseError as exc:
        if len(cols) == 0:
            raise ImporterError(f"cannot parse SUMO FCD XML: {exc}") from exc
        # a simulation that was killed leaves the file without its closing tags: keep what was read
        summary.skip("xml_parse_error", str(exc))


def _read_csv(stream: IO[bytes], raw: IO[bytes], size: int, cols: _Spool, summary: ImportSummary,
              progress: ProgressFn) -> None:
    text = io.TextIOWrapper(stream, encoding="utf-8-sig", newline="")
    header_line = text.readline()
    if not header_line.strip():
        raise ImporterError("empty CSV file: no header line")
    delim = ";" if header_line.count(";") >= header_line.count(",") and ";" in header_line else ","
    header = [h.strip() for h in next(csv.reader([header_line], delimiter=delim))]
    pos: dict[str, int | None] = {}
    for key, aliases in _CSV_ALIASES.items():
        pos[key] = next((header.index(a) for a in aliases if a in header), None)
    missing = [_CSV_ALIASES[k][0] for k in ("time", "id", "x", "y", "angle") if pos[k] is None]
    if missing:
        raise ImporterError(f"SUMO FCD CSV lacks column(s) {missing}; header is {header}")
    it, ix, ixx, iy, ia = pos["id"], pos["time"], pos["x"], pos["y"], pos["angle"]
    isp, iac = pos["speed"], pos["accel"]
    width = len(header)
    n = 0
    for lineno, row in enumerate(csv.reader(text, delimiter=delim), start=2):
        if len(row) < width:
            row = row + [""] * (width - len(row))
        vid = row[it].strip()  # type: ignore[index]
        if not vid:
            if all(not c.strip() for c in row):
                continue
            # timestep-only rows (no vehicle) and person / container rows
            if any(c.strip() for i, c in enumerate(row) if i != ix):
                summary.skip("non_vehicle_rows")
            continue
        try:
            t = _parse_time(row[ix])  # type: ignore[index]
        except ValueError:
            summary.skip("bad_row", f"line {lineno}")
            continue
        if not cols.add(t, vid, row[ixx], row[iy], row[ia],  # type: ignore[index]
                        row[isp] if isp is not None else None, row[iac] if iac is not None else None):
            summary.skip("bad_row", f"line {lineno}")
        n += 1
        if n % _PROGRESS_EVERY == 0:
            progress(raw.tell(), size, "sumo fcd")


# ---- splitting into logs -------------------------------------------------------------------------
def _segments(vid: np.ndarray, t: np.ndarray, gap_s: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Sort rows by (vehicle, time), drop duplicate times; returns (order, segment number of each
    kept row within its vehicle, duplicates dropped)."""
    order = np.lexsort((t, vid))
    v, tt = vid[order], t[order]
    dup = np.r_[False, (v[1:] == v[:-1]) & (tt[1:] == tt[:-1])]
    order, v, tt = order[~dup], v[~dup], tt[~dup]
    same_v = np.r_[False, v[1:] == v[:-1]]
    new_seg = ~same_v | np.r_[False, np.diff(tt) > gap_s]
    seg_global = np.cumsum(new_seg) - 1
    first_seg_of_vehicle = np.maximum.accumulate(np.where(~same_v, seg_global, 0))
    return order, seg_global - first_seg_of_vehicle, int(dup.sum())


def import_sumo(
    fcd_path: str | os.PathLike[str],
    lake: str | os.PathLike[str],
    start: dt.datetime | dt.date | str | float | int = DEFAULT_START,
    date: dt.date | str | None = None,
    vehicle_prefix: str = "",
    progress: ProgressFn | None = None,
    *,
    gap_s: float = DEFAULT_GAP_S,
) -> ImportSummary:
    """Import one SUMO FCD file (XML, XML.gz or xml2csv CSV) into ``lake``.

    start: wall-clock time of simulation time 0 (datetime, naive = UTC; date; ISO string; or
    epoch seconds); default 2024-01-01T00:00:00Z. date: put every log in this ``date=``
    partition (default: the UTC date of each log's first row). vehicle_prefix: prepended to
    vehicle ids in ``log_id`` / ``vehicle_id`` (use one per simulation run so log ids stay unique
    across the lake). gap_s: a longer gap between a vehicle's timesteps starts a new log.

    Writes ``<lake>/drive_logs/date=D/sumo-<prefix><stem>.parquet`` and the record
    ``<lake>/imports/sumo_<prefix><stem>.json``; importing the same file again replaces them
    (and removes files of the same name left in other date partitions by an earlier import).
    """
    params = {"fcd": str(fcd_path), "start": str(start), "date": str(date) if date else None,
              "vehicle_prefix": vehicle_prefix, "gap_s": gap_s}
    return recorded_import(lake, "sumo", params, lambda: _import_sumo(fcd_path, lake, start, date, vehicle_prefix,
                                                                       progress, gap_s=gap_s))


@dataclass
class _LogContext:
    """What splitting a bucket into logs needs besides the bucket."""

    names: list[str]  # vehicle number → prefixed vehicle id
    start_us: int
    fixed_day: dt.date | None
    gap_s: float
    has_speed: bool
    has_accel: bool
    vehicles: set[str] = field(init=False)
    vehicle_ids: pa.Array = field(init=False)

    def __post_init__(self) -> None:
        self.vehicles = set(self.names)
        self.vehicle_ids = pa.array(self.names, pa.string())


@dataclass
class _Runs:
    """The buckets' logs, per date partition (day ordinal): the run files (one per bucket, rows
    sorted by (log_id, timestamp_us)) and the logs in them as (log_id, bucket, rows)."""

    files: dict[int, dict[int, Path]] = field(default_factory=dict)
    logs: dict[int, list[tuple[str, int, int]]] = field(default_factory=dict)
    schema: pa.Schema | None = None
    rows: int = 0
    split_logs: int = 0
    duplicates: int = 0


def _import_sumo(
    fcd_path: str | os.PathLike[str],
    lake: str | os.PathLike[str],
    start: dt.datetime | dt.date | str | float | int = DEFAULT_START,
    date: dt.date | str | None = None,
    vehicle_prefix: str = "",
    progress: ProgressFn | None = None,
    *,
    gap_s: float = DEFAULT_GAP_S,
) -> ImportSummary:
    timer = Timer()
    progress = progress or null_progress
    path = Path(fcd_path).expanduser()
    if not path.is_file():
        raise ImporterError(f"SUMO FCD file {path} not found", path=path)
    if not (gap_s > 0 and math.isfinite(gap_s)):
        raise ImporterError(f"gap_s must be a positive number of seconds, got {gap_s!r}")
    start_us = _start_us(start)
    fixed_day = _fixed_day(date)
    summary = ImportSummary(source="sumo", lake=Lake(lake).url)
    size = path.stat().st_size
    stem = path.name
    for suffix in (".gz", ".xml", ".csv"):
        stem = stem.removesuffix(suffix)
    key = safe_name(f"{vehicle_prefix}{stem}")
    file_name = f"{FILE_PREFIX}{key}.parquet"
    tmp = Path(tempfile.mkdtemp(prefix="curation-sumo-"))
    try:
        spool, is_xml = _read_input(path, size, tmp, summary, progress)
        ctx = _LogContext([f"{vehicle_prefix}{n}" for n in spool.names], start_us, fixed_day, gap_s,
                          spool.has_speed, spool.has_accel)
        runs = _Runs()
        for b, bucket_file in spool.close():
            _bucket_logs(b, bucket_file, ctx, runs)
        summary.skip("duplicate_timestep", None, runs.duplicates)
        writer = DriveLogWriter(lake, FILE_PREFIX)
        for ordinal in sorted(runs.logs):
            day = dt.date.fromordinal(ordinal)
            p = writer.write_tables(day, file_name, runs.schema,  # type: ignore[arg-type]
                                    _merged(runs.files[ordinal], runs.logs[ordinal], runs.schema))  # type: ignore[arg-type]
            summary.files.append(str(p))
            summary.dates.append(day.isoformat())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    summary.rows = runs.rows
    summary.logs = sum(len(v) for v in runs.logs.values())
    summary.notes["vehicles"] = len(ctx.names)
    summary.notes["split_logs"] = runs.split_logs
    summary.notes["sim_time_s"] = [spool.t_min, spool.t_max]
    # files of the same name elsewhere are stale (e.g. imported before with another start / date)
    summary.removed = [str(p) for p in writer.remove_stale([file_name])]
    summary.files.sort()
    summary.dates.sort()
    summary.notes.update(format="xml" if is_xml else "csv", start_us=start_us, gap_s=float(gap_s),
                         columns=runs.schema.names)  # type: ignore[union-attr]
    record = {
        "source": "sumo", "fcd": str(path.resolve()), "fcd_bytes": size, "imported_at": now_iso(),
        "start_us": start_us, "date": fixed_day.isoformat() if fixed_day else None,
        "vehicle_prefix": vehicle_prefix, "gap_s": float(gap_s), "rows": summary.rows, "logs": summary.logs,
        "files": [writer.store.relative(location(f)) for f in summary.files],
        "dates": summary.dates, "skipped": dict(sorted(summary.skipped.items())),
        "notes": summary.notes,
    }
    summary.record = str(write_record(lake, f"sumo_{key}", record))
    summary.seconds = timer()
    return summary


def _fixed_day(date: dt.date | str | None) -> dt.date | None:
    if date is None:
        return None
    try:
        return date if isinstance(date, dt.date) else dt.date.fromisoformat(str(date))
    except ValueError as exc:
        raise ImporterError(f"date {date!r} is not YYYY-MM-DD") from exc


def _read_input(path: Path, size: int, tmp: Path, summary: ImportSummary,
                progress: ProgressFn) -> tuple[_Spool, bool]:
    """Parse the FCD file into a spool of bucket files in ``tmp``; returns (spool, is XML)."""
    progress(0, size, "sumo fcd")
    stream, raw = _open(path)
    spool = _Spool(tmp, _bucket_count(size, stream is not raw), CHUNK_ROWS)
    try:
        buffered = stream if hasattr(stream, "peek") else io.BufferedReader(stream)  # type: ignore[arg-type]
        try:
            is_xml = _sniff_xml(buffered)  # type: ignore[arg-type]
        except (OSError, EOFError) as exc:
            raise ImporterError(f"cannot read {path}: {exc}", path=path) from exc
        try:
            if is_xml:
                _read_xml(buffered, raw, size, spool, summary, progress)  # type: ignore[arg-type]
            else:
                _read_csv(buffered, raw, size, spool, summary, progress)  # type: ignore[arg-type]
        except ImporterError as exc:
            raise ImporterError(f"{path}: {exc}", path=path) from exc
        except (OSError, EOFError, UnicodeDecodeError) as exc:
            if len(spool) == 0:
                raise ImporterError(f"cannot read {path}: {exc}", path=path) from exc
            summary.skip("read_error", str(exc)[:200])  # e.g. a truncated .gz: keep what was read
        spool.flush()
    except BaseException:
        spool.close()
        raise
    finally:
        raw.close()
    progress(size, size, "sumo fcd")
    if len(spool) == 0:
        detail = f" (skipped: {dict(sorted(summary.skipped.items()))})" if summary.skipped else ""
        raise ImporterError(f"no vehicle rows in SUMO FCD file {path}{detail}; nothing was written", path=path)
    return spool, is_xml


def _log_name(base: str, k: int, vehicles: set[str]) -> str:
    """The log id of segment ``k`` of vehicle ``base``: ``base``, then ``base-1``, ``base-2``, …,
    with ``~`` appended while that names a vehicle."""
    if k == 0:
        return base
    cand = f"{base}-{k}"
    while cand in vehicles:  # a vehicle literally named like a split log
        cand += "~"
    return cand


def _bucket_logs(b: int, bucket_file: Path, ctx: _LogContext, runs: _Runs) -> None:
    """One bucket in memory: split its vehicles' rows into logs and write them, per date
    partition, to a run file sorted by (log_id, timestamp_us); the bucket file is deleted."""
    with pa.OSFile(str(bucket_file), "rb") as f:
        cols = pa.ipc.open_stream(f).read_all()
    bucket_file.unlink()
    vid = cols.column("vid").to_numpy()
    t = cols.column("t").to_numpy()
    order, seg, ndup = _segments(vid, t, ctx.gap_s)
    runs.duplicates += ndup
    v_sorted = vid[order]
    # one log per (vehicle, segment)
    starts = np.flatnonzero(np.r_[True, (v_sorted[1:] != v_sorted[:-1]) | (seg[1:] != seg[:-1])])
    log_names = [_log_name(ctx.names[v_sorted[a]], int(seg[a]), ctx.vehicles) for a in starts]
    lens = np.diff(np.r_[starts, len(order)])
    log_idx = np.repeat(np.arange(len(starts)), lens)
    ts = ctx.start_us + np.round(t[order] * 1e6).astype(np.int64)
    data: dict[str, Any] = {"timestamp_us": ts, "x": cols.column("x").to_numpy()[order],
                            "y": cols.column("y").to_numpy()[order],
                            "yaw": sumo_yaw(cols.column("angle").to_numpy()[order])}
    for name, present in (("speed", ctx.has_speed), ("accel", ctx.has_accel)):
        if present:
            data[name] = pa.array(cols.column(name).to_numpy()[order], from_pandas=True)
    del cols
    log_day = (np.full(len(starts), ctx.fixed_day.toordinal()) if ctx.fixed_day is not None
               else np.array([utc_date(int(ts[a])).toordinal() for a in starts]))
    row_day = log_day[log_idx]
    log_arr = pa.array(log_names, pa.string())
    for ordinal in np.unique(row_day).tolist():
        sel = np.flatnonzero(row_day == ordinal)
        part = {k: (v.take(pa.array(sel)) if isinstance(v, pa.Array) else v[sel]) for k, v in data.items()}
        part["log_id"] = log_arr.take(pa.array(log_idx[sel]))
        part["vehicle_id"] = ctx.vehicle_ids.take(pa.array(v_sorted[sel]))
        table = drive_table(part)
        runs.schema = table.schema
        run = bucket_file.with_name(f"run-{ordinal}-{b}.arrows")
        with pa.OSFile(str(run), "wb") as f, pa.ipc.new_stream(f, table.schema) as w:
            for batch in table.to_batches(max_chunksize=_BATCH_ROWS):
                w.write_batch(batch)
        runs.files.setdefault(ordinal, {})[b] = run
        in_day = np.flatnonzero(log_day == ordinal).tolist()
        runs.logs.setdefault(ordinal, []).extend((log_names[i], b, int(lens[i])) for i in in_day)
    runs.rows += len(order)
    runs.split_logs += int(np.sum(seg[starts] > 0))


class _RunReader:
    """Reads a run file front to back, ``take(n)`` rows at a time."""

    def __init__(self, path: Path) -> None:
        self._file = pa.OSFile(str(path), "rb")
        self._reader = pa.ipc.open_stream(self._file)
        self._batch: pa.RecordBatch | None = None
        self._pos = 0

    def take(self, n: int) -> list[pa.RecordBatch]:
        out = []
        while n > 0:
            if self._batch is None or self._pos >= self._batch.num_rows:
                self._batch, self._pos = self._reader.read_next_batch(), 0
            k = min(n, self._batch.num_rows - self._pos)
            out.append(self._batch.slice(self._pos, k))
            self._pos += k
            n -= k
        return out

    def close(self) -> None:
        self._file.close()


def _merged(files: dict[int, Path], logs: list[tuple[str, int, int]], schema: pa.Schema) -> Iterator[pa.Table]:
    """The rows of one date partition sorted by (log_id, timestamp_us): the buckets' runs merged
    log by log (a log is whole in one run), as tables of ROW_GROUP_ROWS rows (the last one fewer)."""
    readers = {b: _RunReader(p) for b, p in files.items()}
    try:
        pending: list[pa.RecordBatch] = []
        n = 0
        for _log_id, b, rows in sorted(logs):
            pending += readers[b].take(rows)
            n += rows
            while n >= ROW_GROUP_ROWS:
                table = pa.Table.from_batches(pending, schema)
                yield table.slice(0, ROW_GROUP_ROWS)
                pending = table.slice(ROW_GROUP_ROWS).to_batches()
                n -= ROW_GROUP_ROWS
        if n:
            yield pa.Table.from_batches(pending, schema)
    finally:
        for r in readers.values():
            r.close()
