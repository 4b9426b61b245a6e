"""The streaming writer shared by the track importers (tracks files, nuScenes agents, Argoverse 2).

An importer describes its input as DuckDB queries (:class:`Query`) that yield rows with the
drive-log columns (SPEC §1) under their contract names, plus optional extra columns. This module
turns them into drive-log files in bounded memory, whatever the size and order of the input:

1. **Spread** (one pass over the input): each query's result is fetched in record batches
   (``to_arrow_reader``; DuckDB itself reads CSV / Parquet / JSON in a streaming way, with a
   memory limit) and each row goes to one of ``B`` bucket files by a hash of its ``log_id``, so
   every log ends up whole in one bucket. ``B`` is chosen from the input size so that a bucket is
   small (tens of MB), and every row gets its sequence number in the input (``_seq``).
2. **Per bucket** (one bucket in memory at a time): rows sorted by (log_id, timestamp_us, _seq);
   the states stage's own row checks (``sql/states/typed_rows.sql``, the same SQL, the same
   reasons and the same timestamp range) set bad rows aside; a repeated (log, timestamp) keeps the
   first row of the input (``duplicate_timestamp``, as ``curation states`` does); ``yaw`` is
   derived from the motion where the input has none; the rows are written per date partition
   (the UTC date of the log's first row, or the date the importer gives, so a log is never split)
   as ``drive_logs/date=D/<prefix><name>-<bucket>.parquet``.
3. **Bookkeeping**: the rows set aside go to the ``quarantine`` table (stage ``import:<prefix><name>``,
   one row per (input, log, reason) with the count), replacing what an earlier import of the same
   name put there; files of an earlier import of the same name that this one did not rewrite are
   deleted (a re-import replaces, never duplicates); the import record
   ``<lake>/imports/<prefix><name>.json`` lists the files; one row goes to ``runs`` (command ``import``).

Dataset splits an importer knows (nuScenes prediction challenge, Argoverse 2 train/val) are
written to ``<lake>/splits/<name>.parquet`` (``log_id``, ``split``, ``role``) by
:func:`write_splits`; ``curation experiment`` reads them through :func:`read_splits`.
"""

from __future__ import annotations

import datetime as dt
import logging
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from curation import sqlfiles
from curation.lake import Lake, new_run_id, record_run
from curation.progress import ProgressFn, null_progress
from curation.states.config import StatesConfig

from ._common import (
    DriveLogWriter,
    ImporterError,
    ImportSummary,
    Timer,
    _prune_empty,
    now_iso,
    read_record,
    safe_name,
    write_record,
)

log = logging.getLogger(__name__)

__all__ = ["Query", "StreamOptions", "write_tracks", "derive_yaw", "write_splits", "read_splits", "ROLES"]

CONTRACT = {"log_id": pa.string(), "timestamp_us": pa.int64(), "x": pa.float64(), "y": pa.float64(),
            "yaw": pa.float64()}
OPTIONAL = {"vehicle_id": pa.string(), "speed": pa.float64(), "accel": pa.float64(), "yaw_rate": pa.float64()}
#: internal columns a query may return: _date (partition date of the log), _src (input name of the row)
INTERNAL = ("_date", "_src", "_seq", "_bucket")
#: the experiment's use of a split: train (selection pool), validation (the validation schedule), test
ROLES = ("train", "validation", "test")
BATCH_ROWS = 1 << 16
#: below this displacement between the samples around a row (metres), the motion says nothing about heading
MIN_MOVE_M = 0.05


@dataclass(frozen=True)
class Query:
    """One DuckDB query of an importer's input. ``label`` names the input in quarantine rows and
    errors (unless the query returns a ``_src`` column); ``size_bytes`` sizes the buckets."""

    sql: str
    params: Sequence[Any] = ()
    label: str = ""
    size_bytes: int = 0


@dataclass(frozen=True)
class StreamOptions:
    """How :func:`write_tracks` writes.

    name: the import's name (files ``<prefix><name>-<bucket>.parquet``, record
    ``imports/<prefix><name>.json``, quarantine stage ``import:<prefix><name>``); prefix: the importer's file prefix; derive_yaw: the input
    has no heading, derive it from the motion; bucket_bytes: input bytes per bucket (smaller for
    compressed inputs); memory_limit: DuckDB's memory limit while reading.
    """

    name: str
    prefix: str
    derive_yaw: bool = False
    bucket_bytes: int = 48 << 20
    memory_limit: str = "512MB"
    threads: int = 2
    states: StatesConfig = field(default_factory=StatesConfig)


# ---- heading from motion -----------------------------------------------------------------------
def derive_yaw(log_start: np.ndarray, x: np.ndarray, y: np.ndarray, min_move_m: float = MIN_MOVE_M
               ) -> tuple[np.ndarray, np.ndarray]:
    """Heading (radians, CCW from +x) of rows sorted by (log, time) from their motion.

    log_start: (n,) bool, True at the first row of each log. The heading of a row is the direction
    from the previous to the next sample of its log (one-sided at the ends); where those are less
    than ``min_move_m`` apart (a stop), the heading of the nearest earlier moving row of the log is
    held (before the first one: the first one's). Returns (yaw, known): known is False for the rows
    of a log that never moves (yaw 0 there).
    """
    n = x.size
    if n == 0:
        return np.zeros(0), np.zeros(0, bool)
    idx = np.arange(n)
    seg = np.cumsum(log_start) - 1
    starts = np.flatnonzero(log_start)
    ends = np.r_[starts[1:], n] - 1
    prev = np.maximum(idx - 1, starts[seg])
    nxt = np.minimum(idx + 1, ends[seg])
    dx, dy = x[nxt] - x[prev], y[nxt] - y[prev]
    moving = np.hypot(dx, dy) >= min_move_m
    yaw = np.arctan2(dy, dx)
    last = np.maximum.accumulate(np.where(moving, idx, -1))
    fwd_ok = last >= starts[seg]
    # next moving row (for the stop at the start of a log)
    nxt_mov = np.minimum.accumulate(np.where(moving, idx, n)[::-1])[::-1]
    bwd_ok = nxt_mov <= ends[seg]
    out = np.zeros(n)
    out[fwd_ok] = yaw[last[fwd_ok]]
    only_bwd = ~fwd_ok & bwd_ok
    out[only_bwd] = yaw[nxt_mov[only_bwd]]
    return out, fwd_ok | bwd_ok


# ---- the writer ----------------------------------------------------------------------------------
def _bucket_count(queries: Sequence[Query], bucket_bytes: int) -> int:
    total = sum(max(0, q.size_bytes) for q in queries)
    return int(min(1024, max(1, math.ceil(total / max(1, bucket_bytes)))))


def _connect(opts: StreamOptions, tmp: Path) -> duckdb.DuckDBPyConnection:
    con = duckdb.connect(":memory:")
    con.execute("SET memory_limit = ?", [opts.memory_limit])
    con.execute("SET threads = ?", [int(opts.threads)])
    con.execute("SET temp_directory = ?", [str(tmp / "duckdb")])
    con.execute("SET preserve_insertion_order = true")
    return con


def _spread(con: duckdb.DuckDBPyConnection, queries: Sequence[Query], nb: int, tmp: Path,
            summary: ImportSummary, progress: ProgressFn,
            batch_fn: Callable[[pa.Table], pa.Table] | None = None) -> tuple[list[Path], pa.Schema | None, int]:
    """Pass 1: every query's rows into ``nb`` bucket files by a hash of log_id."""
    writers: dict[int, pq.ParquetWriter] = {}
    paths = [tmp / f"bucket-{b:04d}.parquet" for b in range(nb)]
    schema: pa.Schema | None = None
    seq = 0
    progress(0, len(queries), "reading")
    try:
        for qi, q in enumerate(queries):
            try:
                reader = con.sql(
                    f"SELECT *, CAST(hash(CAST(log_id AS VARCHAR)) % {int(nb)} AS INTEGER) AS _bucket "
                    f"FROM ({q.sql})", params=list(q.params)).to_arrow_reader(BATCH_ROWS)
            except duckdb.Error as exc:
                raise ImporterError(f"cannot read {q.label or 'the input'}: {str(exc).splitlines()[0]}",
                                    path=q.label or None) from exc
            while True:
                try:
                    batch = reader.read_next_batch()
                except StopIteration:
                    break
                except duckdb.Error as exc:
                    raise ImporterError(f"cannot read {q.label or 'the input'}: {str(exc).splitlines()[0]}",
                                        path=q.label or None) from exc
                if batch.num_rows == 0:
                    continue
                t = pa.Table.from_batches([batch])
                if batch_fn is not None:
                    t = batch_fn(t)
                if "_src" not in t.column_names:
                    t = t.append_column("_src", pa.array([q.label] * t.num_rows, pa.string()))
                t = t.append_column("_seq", pa.array(np.arange(seq, seq + t.num_rows, dtype=np.int64)))
                seq += t.num_rows
                if schema is None:
                    schema = t.schema
                elif t.schema != schema:
                    t = _conform(t, schema, q.label)
                b = np.asarray(t.column("_bucket").to_numpy(zero_copy_only=False), np.int64)
                order = np.argsort(b, kind="stable")
                bs = b[order]
                cuts = np.flatnonzero(np.r_[True, bs[1:] != bs[:-1]])
                t = t.take(pa.array(order))
                for i, c in enumerate(cuts):
                    e = cuts[i + 1] if i + 1 < len(cuts) else len(bs)
                    w = writers.get(int(bs[c]))
                    if w is None:
                        w = writers[int(bs[c])] = pq.ParquetWriter(paths[int(bs[c])], schema, compression="lz4")
                    w.write_table(t.slice(int(c), int(e - c)))
            progress(qi + 1, len(queries), "reading")
    finally:
        for w in writers.values():
            w.close()
    summary.notes["rows_read"] = seq
    return [p for b, p in enumerate(paths) if b in writers], schema, seq


def _conform(t: pa.Table, schema: pa.Schema, label: str) -> pa.Table:
    """Cast a batch to the first batch's schema (inputs that differ only in a column's type)."""
    if set(t.column_names) != set(schema.names):
        raise ImporterError(f"{label}: columns {sorted(t.column_names)} differ from the first input's "
                            f"{sorted(schema.names)}", path=label or None)
    try:
        return t.select(schema.names).cast(schema)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
        raise ImporterError(f"{label}: column types differ from the first input's ({exc})", path=label or None) from exc


_CHECK_VIEW = (
    "SELECT NULL::DATE AS date, log_id, timestamp_us, x, y, {yaw} AS yaw, NULL::VARCHAR AS vehicle_id,"
    " NULL::DOUBLE AS speed, NULL::DOUBLE AS accel, NULL::DOUBLE AS yaw_rate, NULL AS extra,"
    " _src AS filename, 0 AS file_rank, _pos AS file_row_number, 0 AS file_index,"
    " NULL::VARCHAR AS vehicle_id_file FROM bucket_rows"
)


def _row_reasons(con: duckdb.DuckDBPyConnection, t: pa.Table, opts: StreamOptions) -> np.ndarray:
    """(n,) object: the reason ``curation states`` would quarantine each row for (None = good), by
    running its ``typed_rows`` SQL over the rows (yaw checked only where the input has one)."""
    con.register("bucket_rows", t.select(["log_id", "timestamp_us", "x", "y", "yaw", "_src"]).append_column(
        "_pos", pa.array(np.arange(t.num_rows, dtype=np.int64))))
    try:
        yaw = "coalesce(yaw, 0.0)" if opts.derive_yaw else "yaw"
        con.execute("CREATE OR REPLACE TEMP VIEW drive_rows AS " + _CHECK_VIEW.format(yaw=yaw))
        con.execute("CREATE OR REPLACE TEMP VIEW typed_rows AS " + sqlfiles.load("states/typed_rows"))
        for k, v in opts.states.sql_variables().items():
            con.execute(f"SET VARIABLE {k} = ?", [v])
        r = con.sql("SELECT file_row_number, reason FROM typed_rows").to_arrow_table()
    finally:
        con.unregister("bucket_rows")
    out = np.empty(t.num_rows, dtype=object)
    out[np.asarray(r.column(0).to_numpy(), np.int64)] = np.asarray(r.column(1).to_pylist(), dtype=object)
    return out


def _quarantine_rows(t: pa.Table, reasons: np.ndarray, detail: str | None = None) -> list[dict[str, Any]]:
    """One quarantine record per (input, log, reason) of the rows with a reason."""
    bad = np.flatnonzero(reasons != None)  # noqa: E711 - elementwise on an object array
    if bad.size == 0:
        return []
    sub = pa.table({"src": t.column("_src").take(bad), "log_id": t.column("log_id").take(bad),
                    "ts": t.column("timestamp_us").take(bad),
                    "reason": pa.array(reasons[bad].tolist(), pa.string())})
    g = sub.group_by(["src", "log_id", "reason"], use_threads=False).aggregate([("ts", "min"), ([], "count_all")])
    out = []
    for r in g.to_pylist():
        out.append({"source_file": r["src"], "log_id": r["log_id"], "timestamp_us": r["ts_min"],
                    "reason": r["reason"], "detail": detail, "rows": int(r["count_all"])})
    return out


def _write_bucket(con: duckdb.DuckDBPyConnection, path: Path, bucket: int, opts: StreamOptions,
                  writer: DriveLogWriter, summary: ImportSummary, quarantine: list[dict[str, Any]],
                  stats: dict[str, Any]) -> None:
    t = pq.read_table(path)
    t = t.drop_columns(["_bucket"])
    t = t.take(pc.sort_indices(t, sort_keys=[("log_id", "ascending"), ("timestamp_us", "ascending"),
                                             ("_seq", "ascending")]))
    reasons = _row_reasons(con, t, opts)
    good = reasons == None  # noqa: E711
    # a repeated (log, timestamp) among the usable rows: the first in the input is kept
    gi = np.flatnonzero(good)
    if gi.size > 1:
        lid = t.column("log_id").take(pa.array(gi))
        ts = np.asarray(t.column("timestamp_us").take(pa.array(gi)).to_numpy(zero_copy_only=False), np.int64)
        same_log = np.asarray(pc.equal(lid.slice(1), lid.slice(0, len(lid) - 1)).to_numpy(zero_copy_only=False), bool)
        dup = np.r_[False, same_log & (ts[1:] == ts[:-1])]
        reasons[gi[dup]] = "duplicate_timestamp"
        good[gi[dup]] = False
    quarantine += _quarantine_rows(t, reasons)
    for r, c in zip(*np.unique(reasons[~good].astype(str), return_counts=True), strict=True):
        summary.skip(str(r), None, int(c))
    t = t.filter(pa.array(good))
    if t.num_rows == 0:
        return
    lid = t.column("log_id").combine_chunks()
    start = np.r_[True, ~np.asarray(pc.equal(lid.slice(1), lid.slice(0, len(lid) - 1)).to_numpy(
        zero_copy_only=False), bool)]
    x = np.asarray(t.column("x").to_numpy(), np.float64)
    y = np.asarray(t.column("y").to_numpy(), np.float64)
    if opts.derive_yaw and t.column("yaw").null_count:
        # heading from the motion where the input has none (a given heading is kept)
        given = np.asarray(t.column("yaw").to_numpy(zero_copy_only=False), np.float64)
        absent = np.isnan(given)
        yaw, known = derive_yaw(start, x, y)
        stats["heading_derived_rows"] += int(absent.sum())
        seg0 = np.cumsum(start) - 1
        unknown_log = np.zeros(int(start.sum()), bool)
        np.logical_or.at(unknown_log, seg0, absent & ~known)
        stats["heading_unknown_logs"] += int(unknown_log.sum())
        t = t.set_column(t.column_names.index("yaw"), "yaw", pa.array(np.where(absent, yaw, given)))
    seg = np.cumsum(start) - 1
    first = np.flatnonzero(start)
    ts = np.asarray(t.column("timestamp_us").to_numpy(), np.int64)
    if "_date" in t.column_names and t.column("_date").null_count < t.num_rows:
        dcol = t.column("_date").combine_chunks().cast(pa.date32())
        log_dates = np.asarray(dcol.take(pa.array(first)).to_numpy(zero_copy_only=False), "datetime64[D]")
        missing = np.isnat(log_dates)
        log_dates[missing] = (ts[first][missing] // 86_400_000_000).astype("datetime64[D]")
    else:
        log_dates = (ts[first] // 86_400_000_000).astype("datetime64[D]")
    row_dates = log_dates[seg]
    extras = [c for c in t.column_names if c not in CONTRACT and c not in OPTIONAL and c not in INTERNAL]
    optional = [c for c in OPTIONAL if c in t.column_names and t.column(c).null_count < t.num_rows]
    keep = list(CONTRACT) + optional + extras
    out = t.select(keep)
    out = out.cast(pa.schema([pa.field(c, CONTRACT.get(c) or OPTIONAL.get(c) or out.schema.field(c).type)
                              for c in keep]))
    for d in np.unique(log_dates):
        sel = np.flatnonzero(row_dates == d)
        day = dt.date.fromisoformat(str(d))
        part = out.take(pa.array(sel))
        p = writer.write(day, f"{opts.prefix}{opts.name}-{bucket:04d}.parquet", part)
        summary.files.append(str(p))
        stats["dates"].add(day.isoformat())
        stats["logs_by_date"][day.isoformat()] = stats["logs_by_date"].get(day.isoformat(), 0) + int(
            np.sum(log_dates == d))
        summary.rows += part.num_rows
    summary.logs += int(first.size)


def write_tracks(
    lake: str | os.PathLike[str] | Lake,
    queries: Sequence[Query],
    opts: StreamOptions,
    *,
    source: str,
    params: Mapping[str, Any],
    notes: Mapping[str, Any] | None = None,
    record_extra: Mapping[str, Any] | None = None,
    after_write: Callable[[Lake, ImportSummary], None] | None = None,
    batch_fn: Callable[[pa.Table], pa.Table] | None = None,
    summary: ImportSummary | None = None,
    file_problems: Sequence[Mapping[str, Any]] = (),
    progress: ProgressFn | None = None,
) -> ImportSummary:
    """Run ``queries`` through the three steps of the module docstring and return the summary.

    ``params`` go to the ``runs`` row; ``notes`` into the summary; ``record_extra`` into the import
    record; ``after_write(lake, summary)`` runs after the files are in place (e.g. the splits);
    ``batch_fn`` converts each fetched batch (e.g. lat/lon → metres); ``summary``: one to continue
    (with what the importer already skipped, e.g. files without the mapped columns);
    ``file_problems``: whole inputs set aside ({source_file, reason, detail}), quarantined too.
    A failure is recorded in ``runs`` (status ``failed``) and re-raised.
    """
    store = lake if isinstance(lake, Lake) else Lake(lake)
    progress = progress or null_progress
    timer = Timer()
    run_id = new_run_id()
    started = dt.datetime.now(dt.UTC)
    name = safe_name(opts.name)
    opts = StreamOptions(name, opts.prefix, opts.derive_yaw, opts.bucket_bytes, opts.memory_limit, opts.threads,
                         opts.states)
    if summary is None:
        summary = ImportSummary(source=source, lake=store.url)
    summary.lake = store.url
    summary.notes.update(notes or {})
    run_params = {"source": source, "name": name, **params}
    try:
        _write_all(store, queries, opts, summary, run_id, progress, record_extra or {}, run_params, batch_fn,
                   file_problems)
        if after_write is not None:
            after_write(store, summary)
    except BaseException as exc:
        try:
            record_run(store, run_id, "import", "failed", started, params=run_params,
                       error=f"{type(exc).__name__}: {exc}")
        except Exception:  # noqa: BLE001 - never mask the import's own error with a bookkeeping one
            log.exception("could not record the failed import %s", run_id)
        raise
    summary.seconds = timer()
    counts = {"rows_read": summary.notes.get("rows_read", 0), "rows": summary.rows, "logs": summary.logs,
              "files": len(summary.files), "rows_quarantined": dict(sorted(summary.skipped.items())),
              "files_removed": len(summary.removed)}
    for k in ("heading_derived_rows", "heading_unknown_logs"):
        if k in summary.notes:
            counts[k] = summary.notes[k]
    record_run(store, run_id, "import", "success", started, params=run_params, counts=counts,
               timings={"total_s": summary.seconds})
    summary.notes["run_id"] = run_id
    log.info("import %s (%s): %d rows in %d logs, %d files, %.1f s", name, source, summary.rows, summary.logs,
             len(summary.files), summary.seconds)
    return summary


def _write_all(store: Lake, queries: Sequence[Query], opts: StreamOptions, summary: ImportSummary, run_id: str,
               progress: ProgressFn, record_extra: Mapping[str, Any], run_params: Mapping[str, Any],
               batch_fn: Callable[[pa.Table], pa.Table] | None = None,
               file_problems: Sequence[Mapping[str, Any]] = ()) -> None:
    if not queries:
        raise ImporterError("nothing to import: no input files")
    nb = _bucket_count(queries, opts.bucket_bytes)
    writer = DriveLogWriter(store, opts.prefix)
    quarantine: list[dict[str, Any]] = [
        {"source_file": p["source_file"], "log_id": None, "timestamp_us": None, "reason": p["reason"],
         "detail": p.get("detail"), "rows": int(p.get("rows", 0))} for p in file_problems]
    stats: dict[str, Any] = {"dates": set(), "logs_by_date": {}, "heading_derived_rows": 0,
                             "heading_unknown_logs": 0}
    tmp = Path(tempfile.mkdtemp(prefix="curation-import-"))
    try:
        con = _connect(opts, tmp)
        try:
            buckets, schema, _ = _spread(con, queries, nb, tmp, summary, progress, batch_fn)
            if schema is not None:
                missing = [c for c in CONTRACT if c not in schema.names]
                if missing:
                    raise ImporterError(f"the import's queries lack the columns {missing}")
            progress(0, len(buckets), "writing")
            for i, p in enumerate(buckets):
                _write_bucket(con, p, int(p.stem.split("-")[1]), opts, writer, summary, quarantine, stats)
                p.unlink()
                progress(i + 1, len(buckets), "writing")
        finally:
            con.close()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if opts.derive_yaw:
        summary.notes["heading"] = ("derived from the motion (direction from the previous to the next sample; "
                                    "held through stops)")
        summary.notes["heading_derived_rows"] = stats["heading_derived_rows"]
        summary.notes["heading_unknown_logs"] = stats["heading_unknown_logs"]
    summary.files.sort()
    summary.dates = sorted(stats["dates"])
    # files of an earlier import of this name that this one did not rewrite
    old = read_record(store, _key(opts)) or {}
    written = {store.relative(p) for p in writer.written}
    for rel in old.get("files", []) if isinstance(old.get("files"), list) else []:
        if rel in written or not str(rel).startswith("drive_logs/"):
            continue
        loc = store.path(*str(rel).split("/"))
        if store.exists(loc):
            store.remove(loc)
            summary.removed.append(str(loc))
            if store.local:  # an object store has no empty folders to prune
                _prune_empty(Path(loc).parent, Path(store.path("drive_logs")))  # type: ignore[arg-type]
    summary.removed += [str(p) for p in writer.remove_stale()]
    _write_quarantine(store, _key(opts), run_id, quarantine)
    record = {"source": summary.source, "name": opts.name, "imported_at": now_iso(), "params": dict(run_params),
              "rows": summary.rows, "logs": summary.logs, "files": sorted(written), "dates": summary.dates,
              "logs_by_date": dict(sorted(stats["logs_by_date"].items())),
              "skipped": dict(sorted(summary.skipped.items())), "run_id": run_id, **record_extra}
    summary.record = str(write_record(store, _key(opts), record))


def _key(opts: StreamOptions) -> str:
    """The import's key: its record ``imports/<key>.json`` and quarantine stage ``import:<key>``."""
    return f"{opts.prefix}{opts.name}"


def _write_quarantine(store: Lake, name: str, run_id: str, rows: list[dict[str, Any]]) -> None:
    stage = f"import:{name}"
    n = len(rows)
    t = pa.table({
        "run_id": pa.array([run_id] * n, pa.string()), "stage": pa.array([stage] * n, pa.string()),
        "date": pa.nulls(n, pa.date32()),
        "source_file": pa.array([r["source_file"] for r in rows], pa.string()),
        "log_id": pa.array([r["log_id"] for r in rows], pa.string()),
        "timestamp_us": pa.array([r["timestamp_us"] for r in rows], pa.int64()),
        "reason": pa.array([r["reason"] for r in rows], pa.string()),
        "detail": pa.array([r["detail"] for r in rows], pa.string()),
        "rows": pa.array([r["rows"] for r in rows], pa.int64()),
    })
    exists = store.has_table("quarantine")
    if not exists and n == 0:
        return
    # the stage name is safe_name()d: letters, digits, '.', '_', '-' only
    store.write("quarantine", t, mode="overwrite" if exists else "append",
                predicate=f"stage = '{stage}'" if exists else None)


# ---- dataset splits ------------------------------------------------------------------------------
SPLITS_SCHEMA = pa.schema([("log_id", pa.string()), ("split", pa.string()), ("role", pa.string()),
                           ("source", pa.string())])


def write_splits(store: Lake, name: str, log_ids: Iterable[str], splits: Iterable[str | None],
                 roles: Mapping[str, str], source: str) -> str | None:
    """Write ``<lake>/splits/<name>.parquet``: one row per log with its dataset split and the role
    (:data:`ROLES`) the experiment gives it (``roles``: split → role; splits without one are kept
    with role NULL). Replaces the file of an earlier import of the same name; no file (and an old
    one removed) when no log has a split."""
    ids, sp = list(log_ids), list(splits)
    p = store.path("splits", f"{safe_name(name)}.parquet")
    keep = [i for i, s in enumerate(sp) if s is not None]
    if not keep:
        if store.exists(p):
            store.remove(p)
        return None
    bad = {r for r in roles.values() if r not in ROLES}
    if bad:
        raise ValueError(f"unknown split roles {sorted(bad)}; expected {ROLES}")
    t = pa.table({"log_id": pa.array([ids[i] for i in keep], pa.string()),
                  "split": pa.array([sp[i] for i in keep], pa.string()),
                  "role": pa.array([roles.get(str(sp[i])) for i in keep], pa.string()),
                  "source": pa.array([source] * len(keep), pa.string())}, schema=SPLITS_SCHEMA)
    if store.local:
        Path(p).parent.mkdir(parents=True, exist_ok=True)  # type: ignore[arg-type]
        tmp = Path(p).parent / f".{Path(p).name}.{os.getpid()}.tmp"  # type: ignore[arg-type]
        pq.write_table(t, tmp)
        os.replace(tmp, p)
    else:
        store.write_parquet(p, t)
    return str(p)


def read_splits(store: Lake) -> pa.Table | None:
    """Every split file of the lake (``<lake>/splits/*.parquet``) as one table, or None when there
    is none. A log listed twice keeps its first row (files in name order)."""
    d = store.path("splits")
    if not store.isdir(d):
        return None
    if store.local:
        names = sorted(str(p) for p in Path(d).glob("*.parquet"))  # type: ignore[arg-type]
    else:
        names = sorted(u for u in store.find(d) if str(u).endswith(".parquet"))
    if not names:
        return None
    parts = [store.read_parquet(n).select(SPLITS_SCHEMA.names).cast(SPLITS_SCHEMA) for n in names]
    t = pa.concat_tables(parts)
    _, first = np.unique(np.asarray(t.column("log_id").to_pylist(), dtype=object), return_index=True)
    return t.take(pa.array(np.sort(first)))
