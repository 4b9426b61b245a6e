"""Build trajectory-states from drive-log files: DuckDB scans, types and checks the rows, linear
passes over time-ordered rows do the rest (decision 0002; the SQL is in ``sql/states/``).

The pipeline never sorts the raw rows (except those of a log that arrives out of order):

1. ``typed_rows``: casts and per-row validity (bad rows are quarantined by ``checks/bad_rows``);
2. an order check in scan order finds logs whose timestamps are not one strictly increasing run;
   only those are sorted and de-duplicated (as ``clean_rows_dedup`` does; the rows set aside are
   quarantined by ``checks/duplicate_timestamps``);
3. buckets (``pose_buckets``): per (log, 500-ms bucket) the first and last sample and a
   least-squares line (its residual reveals jumps inside the bucket);
4. intervals and grid (``pose_intervals`` / ``pose_grid``): grid poses interpolated between the
   samples around each grid time, never across a gap or a jump;
5. keyframes (``trajectory_states``): 500-ms keyframes with 6 s of future and 2 s of past,
   vehicle frame.

With ``engine='kernels'`` (default) DuckDB runs ``typed_rows`` once (``pose_rows.sql``) and steps
2-5 are numba passes over the fetched columns (``_kernels``); the checks then run in SQL over the
buckets. With ``engine='sql'`` every step is the SQL of its file: the readable reference, kept in
agreement by ``tests/states/test_engines.py``.
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from curation import sqlfiles
from curation.errors import ConfigError
from curation.lake import filesystem_for, is_url, register_filesystems
from curation.progress import ProgressFn, null_progress
from curation.states import _kernels, columns
from curation.states.config import FUTURE_STEPS, GRID_STEP_US, PAST_STEPS, StatesConfig
from curation.states.discover import OPTIONAL, REQUIRED, DriveFile, FileProblem, shard_files

log = logging.getLogger(__name__)

_OPTIONAL_TYPES = {"vehicle_id": "VARCHAR", "speed": "DOUBLE", "accel": "DOUBLE", "yaw_rate": "DOUBLE"}
_QUARANTINE_COLS = ["date", "source_file", "log_id", "timestamp_us", "reason", "detail"]
#: ``kernels``: the linear passes over time-ordered rows in numba; ``sql``: all in DuckDB (reference)
ENGINES = ("kernels", "sql")


@dataclass
class BuildResult:
    """What one build produced. ``quarantine`` has the columns of ``_QUARANTINE_COLS`` + ``rows``."""

    states: pa.Table
    quarantine: pa.Table
    file_problems: list[FileProblem]
    counts: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)


def connect(threads: int | None = None) -> duckdb.DuckDBPyConnection:
    """An in-memory DuckDB connection with the shared macros loaded."""
    con = duckdb.connect(":memory:")
    if threads:
        con.execute("SET threads = ?", [int(threads)])
    for stmt in sqlfiles.statements(sqlfiles.load("macros")):
        con.execute(stmt)
    return con


def logs_in(files: Sequence[DriveFile]) -> pa.Array | None:
    """The distinct log ids of drive-log ``files`` (one column read), or None when they cannot be read."""
    if not files:
        return pa.array([], pa.string())
    con = connect()
    try:
        register_filesystems(con, [f.path for f in files])
        _set_variables(con, {"files": [f.read_path for f in files]})
        got = con.sql("SELECT DISTINCT CAST(log_id AS VARCHAR) AS log_id FROM read_parquet(getvariable('files'), "
                      "hive_partitioning = false, union_by_name = true) WHERE log_id IS NOT NULL").to_arrow_table()
        return got.column("log_id").combine_chunks()
    except duckdb.Error as exc:
        log.info("log ids of the new files not read (%s): every other state is compared", str(exc).splitlines()[0])
        return None
    finally:
        con.close()


def _set_variables(con: duckdb.DuckDBPyConnection, values: dict[str, Any]) -> None:
    for name, value in values.items():
        # SET VARIABLE takes a bound value; the name is one of ours, never user input
        con.execute(f"SET VARIABLE {name} = ?", [value])


def _drive_rows_sql(files: Sequence[DriveFile]) -> tuple[str, pa.Table, dict[str, list[Any]]]:
    """The view over the consumed files, the table of their partition values, and the DuckDB
    variables the view reads.

    Contract columns, NULL for absent optional ones, and the extra columns (plus partition keys
    other than date and vehicle_id) packed into one struct. ``vehicle_id_file`` is the files' own
    vehicle_id column (NULL where there is none), for builders that take the partition value per
    file. Partition values come from the paths as ``discover`` parsed them, looked up per row by
    the reader's ``file_index`` in list variables (no join, no file name per row), so files at
    different partition depths can be read together (identifiers quoted; no value is put into the
    text).
    """
    # contract columns present in some file; extras: key (lower case) -> (key, scan name)
    file_cols: dict[str, None] = {}
    extra_cols: dict[str, tuple[str, str]] = {}
    keys: dict[str, None] = {}
    for f in files:
        p = columns.plan(f.columns)
        for c, scan, key in zip(p.original, p.scan, p.keys, strict=True):
            if key is None:
                file_cols.setdefault(c, None)
            else:
                extra_cols.setdefault(key.lower(), (key, scan))
        for k, _ in f.partition_keys:
            if k != "date":
                keys.setdefault(k, None)
    paths = [f.path for f in files]
    rank = {p: i for i, p in enumerate(sorted(paths))}  # the order of ORDER BY filename
    meta: dict[str, list[Any]] = {"filename": paths, "date": [f.date for f in files], "file_rank": [rank[p] for p in paths]}
    for k in keys:
        meta[f"part_{k}"] = [dict(f.partition_keys).get(k) for f in files]
    partitions = pa.table(meta, schema=pa.schema(
        [("filename", pa.string()), ("date", pa.date32()), ("file_rank", pa.int32())]
        + [(f"part_{k}", pa.string()) for k in keys]))
    variables: dict[str, list[Any]] = {"file_names": paths, "file_dates": meta["date"], "file_ranks": meta["file_rank"]}
    part_var: dict[str, str] = {}
    for i, k in enumerate(keys):
        part_var[k] = f"file_part_{i}"          # variable names never contain path text
        variables[part_var[k]] = meta[f"part_{k}"]
    q = sqlfiles.quote_ident

    def per_file(var: str, cast: str = "VARCHAR") -> str:
        return f"CAST(getvariable('{var}')[r.file_index::BIGINT + 1] AS {cast})"

    cols = [f"{per_file('file_dates', 'DATE')} AS date"] + [f"r.{q(c)}" for c in REQUIRED]
    for c in OPTIONAL:
        sources = []
        if c in keys:
            sources.append(f"{per_file(part_var[c])}")
        if c in file_cols:
            sources.append(f"r.{q(c)}")
        if not sources:
            cols.append(f"NULL::{_OPTIONAL_TYPES[c]} AS {q(c)}")
        elif len(sources) == 1:
            cols.append(f"{sources[0]} AS {q(c)}")
        else:  # the partition path wins over a column of the same name
            cols.append(f"coalesce(CAST({sources[0]} AS VARCHAR), CAST({sources[1]} AS VARCHAR)) AS {q(c)}")
    # extras: the file's own columns under their scan names (never a name the reader adds), then
    # partition keys other than date and vehicle_id that no file column of that name overrides
    extras = [f"{q(key)} := r.{q(scan)}" for key, scan in extra_cols.values()]
    for k in keys:
        key = columns.extra_key(k)
        if k in OPTIONAL or k in REQUIRED or key.lower() in extra_cols:
            continue
        extra_cols[key.lower()] = (key, "")
        extras.append(f"{q(key)} := {per_file(part_var[k])}")
    cols.append(("struct_pack(" + ", ".join(extras) + ")") if extras else "NULL")
    cols[-1] += " AS extra"
    cols += [f"{per_file('file_names')} AS filename", f"{per_file('file_ranks', 'INTEGER')} AS file_rank",
             "r.file_row_number AS file_row_number", "r.file_index::INTEGER AS file_index",
             ("TRY_CAST(r.vehicle_id AS VARCHAR)" if "vehicle_id" in file_cols else "NULL::VARCHAR")
             + " AS vehicle_id_file"]
    sql = (
        "SELECT " + ", ".join(cols) + " FROM read_parquet(getvariable('files'), hive_partitioning = false,"
        " union_by_name = true, file_row_number = true) AS r"
    )
    return sql, partitions, variables


def register_drive_rows(con: duckdb.DuckDBPyConnection, files: Sequence[DriveFile]) -> pa.Table:
    """Create the ``drive_rows`` and ``typed_rows`` views of ``files`` in ``con`` (with the
    variables they read, ``files`` included); returns the partitions table."""
    sql, partitions, variables = _drive_rows_sql(files)
    _set_variables(con, {"files": [f.read_path for f in files], **variables})
    con.execute("CREATE TEMP VIEW drive_rows AS " + sql)
    con.execute("CREATE TEMP VIEW typed_rows AS " + sqlfiles.load("states/typed_rows"))
    return partitions


def _dirty_logs(h: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """Hashes of logs whose rows are not one strictly increasing run in file order.

    h, ts: (n,) uint64 log hashes and int64 timestamps of the good rows, in file order.
    """
    if h.size == 0:
        return np.empty(0, dtype=np.uint64)
    same = h[1:] == h[:-1]
    bad = h[1:][same & (np.diff(ts) <= 0)]
    starts = np.flatnonzero(~same) + 1
    run_h = h[np.r_[0, starts]]
    uniq, n_runs = np.unique(run_h, return_counts=True)
    return np.union1d(np.unique(bad), uniq[n_runs > 1]).astype(np.uint64)


class _CorruptFile(Exception):
    def __init__(self, problem: FileProblem) -> None:
        super().__init__(problem.detail)
        self.problem = problem


def _probe_files(con: duckdb.DuckDBPyConnection, files: Sequence[DriveFile], err: Exception) -> FileProblem:
    """Find the file whose data pages fail to decode (the footer was fine)."""
    msg = str(err)
    for f in files:
        if f.read_path in msg:
            return FileProblem(f.rel, f.date, "corrupt_file", msg.splitlines()[0][:500], f.num_rows)
    for f in files:
        try:
            con.execute(
                "SELECT sum(hash(log_id, timestamp_us, x, y, yaw)) FROM read_parquet(?)", [f.read_path]
            ).fetchall()
        except duckdb.Error as exc:
            return FileProblem(f.rel, f.date, "corrupt_file", str(exc).splitlines()[0][:500], f.num_rows)
    raise err


def build_states(
    files: Sequence[DriveFile],
    config: StatesConfig | None = None,
    *,
    lake_root: Path | str | None = None,
    existing_states: pa.Table | None = None,
    threads: int | None = None,
    progress: ProgressFn | None = None,
    backend: str = "local",
    engine: str = "kernels",
) -> BuildResult:
    """Build the trajectory-states of ``files`` (already footer-checked, see ``discover``).

    The files are split into groups that share no log; each group is one single-threaded pipeline,
    run in threads (``backend='local'``) or as Ray tasks (``backend='ray'``).

    engine: ``'kernels'`` (default): DuckDB scans, types and validates the rows, the linear passes
        over time-ordered rows run in numba (``_kernels``); ``'sql'``: every step in DuckDB
        (``sql/states/``, the readable reference). Both give the same states, quarantine and counts.

    existing_states: (state_id, date) of states already in the table outside the dates being
        built; a new state whose id exists under an earlier date is quarantined, not duplicated.
    Bad rows and files are returned in the result, never raised.
    """
    config = config or StatesConfig()
    progress = progress or null_progress
    if engine not in ENGINES:
        raise ConfigError(f"engine must be one of {ENGINES}, got {engine!r}")
    if backend == "ray":
        from curation.backends import ray_workers

        workers = threads or ray_workers()
    else:
        workers = threads or os.cpu_count() or 1
    shards = shard_files(list(files), workers)
    if len(shards) <= 1 and backend == "local":
        result, problems = _build_with_retries(list(files), config, existing_states, threads, progress, engine)
    else:
        # one single-threaded DuckDB pipeline per group of files: DuckDB's parallel hash aggregate
        # costs about twice the CPU of a serial one here, and the groups share no log
        from curation.backends import map_pieces

        parts = map_pieces(_build_group, shards,
                           {"config": config, "existing_states": existing_states, "engine": engine}, backend,
                           on_done=lambda i: progress(i, len(shards), "states"))
        result = _merge([p[0] for p in parts])
        problems = [fp for p in parts for fp in p[1]]
        if existing_states is not None and result.states.num_rows:
            # the groups share no log, so a state id can only repeat across groups if the same
            # log appears under two dates in files of different groups: checked again here
            result = _drop_cross_group_duplicates(result, existing_states)
    if lake_root is not None:
        prefix = _root_prefix(lake_root)
        problems = [FileProblem(p.rel, p.date, p.reason, p.detail.replace(prefix, ""), p.rows) for p in problems]
        _relativize(result, lake_root)
    result.file_problems = problems
    return result


def _build_group(group: list[DriveFile], config: StatesConfig, existing_states: pa.Table | None,
                 engine: str = "kernels") -> tuple[BuildResult, list[FileProblem]]:
    """One group of files, one single-threaded pipeline (a thread or a Ray task)."""
    return _build_with_retries(group, config, existing_states, 1, null_progress, engine)


def _build_with_retries(
    files: list[DriveFile],
    config: StatesConfig,
    existing_states: pa.Table | None,
    threads: int | None,
    progress: ProgressFn,
    engine: str = "kernels",
) -> tuple[BuildResult, list[FileProblem]]:
    problems: list[FileProblem] = []
    while True:
        try:
            return _build(files, config, existing_states, threads, progress, engine), problems
        except _CorruptFile as exc:
            problems.append(exc.problem)
            files = [f for f in files if f.rel != exc.problem.rel]
            log.warning("quarantined %s: %s", exc.problem.rel, exc.problem.detail)


def _merge(parts: list[BuildResult]) -> BuildResult:
    states = pa.concat_tables([p.states for p in parts if p.states.num_columns], promote_options="default")
    quarantine = pa.concat_tables([p.quarantine for p in parts])
    counts: dict[str, Any] = {}
    for p in parts:
        for k, v in p.counts.items():
            if isinstance(v, dict):
                d = counts.setdefault(k, {})
                for kk, vv in v.items():
                    d[kk] = d.get(kk, 0) + vv
            elif isinstance(v, (int, float)):
                counts[k] = round(counts.get(k, 0) + v, 3)
    timings: dict[str, float] = {}
    for p in parts:
        for k, v in p.timings.items():
            timings[k] = max(timings.get(k, 0.0), v)
    counts["shards"] = len(parts)
    return BuildResult(states, quarantine, [], counts, timings)


def _drop_cross_group_duplicates(result: BuildResult, existing_states: pa.Table) -> BuildResult:
    ids = result.states.column("state_id")
    if pc.count_distinct(ids).as_py() == len(ids):
        return result
    con = connect(None)
    con.register("new_states", result.states.select(["state_id", "date", "log_id", "timestamp_us"]))
    con.register("existing_table_states", existing_states.select(["state_id", "date"]))
    con.execute("CREATE TEMP VIEW existing_states AS SELECT state_id, date FROM existing_table_states "
                "UNION ALL SELECT state_id, date FROM new_states")
    dup = con.sql(sqlfiles.load("checks/states_in_other_partitions")).to_arrow_table()
    con.register("dup_states", dup.select(["log_id", "timestamp_us", "date"]))
    con.register("built_states", result.states)
    result.states = con.sql(
        "SELECT s.* FROM built_states s ANTI JOIN dup_states d "
        "ON s.log_id = d.log_id AND s.timestamp_us = d.timestamp_us AND s.date = d.date"
    ).to_arrow_table()
    result.quarantine = _concat_quarantine([result.quarantine.drop_columns(["rows"]), dup])
    rq = result.counts.setdefault("rows_quarantined", {})
    rq["state_in_other_partition"] = rq.get("state_in_other_partition", 0) + dup.num_rows
    result.counts["states"] = result.states.num_rows
    con.close()
    return result


def _root_prefix(lake_root: Path | str) -> str:
    """The lake root as file paths start with it: a resolved folder, or a URL (s3://bucket/lake)."""
    return (lake_root if isinstance(lake_root, str) and "://" in lake_root else str(Path(lake_root).resolve())) + "/"


def _relativize(result: BuildResult, lake_root: Path | str) -> None:
    q = result.quarantine
    if q.num_rows == 0:
        return
    prefix = _root_prefix(lake_root)
    src = [None if s is None else s.removeprefix(prefix) for s in q.column("source_file").to_pylist()]
    result.quarantine = q.set_column(q.schema.get_field_index("source_file"), "source_file", pa.array(src, pa.string()))


def _build(
    files: list[DriveFile],
    config: StatesConfig,
    existing_states: pa.Table | None,
    threads: int | None,
    progress: ProgressFn,
    engine: str = "kernels",
) -> BuildResult:
    """:func:`_build_files`, with the files whose column names the reader cannot scan as they are
    (``curation.states.columns``) read from renamed local copies that live as long as the build."""
    if not any(columns.plan(f.columns).renamed for f in files):
        return _build_files(files, config, existing_states, threads, progress, engine)
    with tempfile.TemporaryDirectory(prefix="curation-scan-") as tmp:
        scanned = [_scan_copy(f, Path(tmp) / f"{i}.parquet") for i, f in enumerate(files)]
        return _build_files(scanned, config, existing_states, threads, progress, engine)


def _scan_copy(f: DriveFile, target: Path) -> DriveFile:
    """``f`` itself, or (when a column name is unsafe to scan) ``f`` read from a copy at ``target``
    whose columns carry their scan names; the rows and their order are those of the file."""
    p = columns.plan(f.columns)
    if not p.renamed:
        return f
    try:
        # ParquetFile, not read_table: the dataset reader refuses a file with a column name twice
        if is_url(f.path):
            with filesystem_for(f.path).open(f.path, "rb") as src:
                table = pq.ParquetFile(src).read()
        else:
            table = pq.ParquetFile(f.path).read()
    except Exception as exc:  # noqa: BLE001 - a file whose pages do not decode is quarantined
        raise _CorruptFile(FileProblem(f.rel, f.date, "corrupt_file", f"{type(exc).__name__}: {exc}"[:500],
                                       f.num_rows)) from exc
    pq.write_table(table.rename_columns(list(p.scan)), target)
    return replace(f, scan_path=str(target))


def _build_files(
    files: list[DriveFile],
    config: StatesConfig,
    existing_states: pa.Table | None,
    threads: int | None,
    progress: ProgressFn,
    engine: str = "kernels",
) -> BuildResult:
    timings: dict[str, float] = {}
    counts: dict[str, Any] = {"files": len(files)}
    empty_q = _concat_quarantine([])  # typed like every other group's (they are concatenated)
    if not files:
        return BuildResult(pa.table({}), empty_q, [], counts | {"rows_read": 0, "states": 0}, timings)

    con = connect(threads)
    register_filesystems(con, [f.path for f in files])  # files on an object store: read through fsspec
    _set_variables(con, config.sql_variables())
    partitions = register_drive_rows(con, files)
    total_steps = 4
    progress(0, total_steps, "states")
    if engine == "sql":
        states, n_bad, dirty = _states_sql(con, files, counts, timings, progress)
    else:
        states, n_bad, dirty = _states_kernels(con, files, partitions, config, counts, timings, progress)

    # audits
    t0 = time.perf_counter()
    parts = []
    states, implausible = _drop_implausible(states, config)
    if implausible.num_rows:
        parts.append(implausible)
    if n_bad:
        parts.append(con.sql(sqlfiles.load("checks/bad_rows")).to_arrow_table())
    if dirty.size:
        parts.append(con.sql(sqlfiles.load("checks/duplicate_timestamps")).to_arrow_table())
    parts.append(con.sql(sqlfiles.load("checks/position_jumps")).to_arrow_table())
    gap = con.sql(sqlfiles.load("checks/gap_summary")).fetchall()[0]
    assert gap is not None
    counts.update(
        gaps=int(gap[0]), gap_seconds=round(float(gap[1]), 3), logs=int(gap[2]), buckets=int(gap[3]),
        optional_values_nulled=int(gap[4]),
    )
    if existing_states is not None and states.num_rows:
        con.register("new_states", states.select(["state_id", "date", "log_id", "timestamp_us"]))
        con.register("existing_table_states", existing_states.select(["state_id", "date"]))
        con.execute(
            "CREATE TEMP VIEW existing_states AS SELECT state_id, date FROM existing_table_states "
            "UNION ALL SELECT state_id, date FROM new_states"
        )
        dup = con.sql(sqlfiles.load("checks/states_in_other_partitions")).to_arrow_table()
        if dup.num_rows:
            parts.append(dup)
            con.register("dup_states", dup.select(["log_id", "timestamp_us", "date"]))
            con.register("built_states", states)
            states = con.sql(
                "SELECT s.* FROM built_states s ANTI JOIN dup_states d "
                "ON s.log_id = d.log_id AND s.timestamp_us = d.timestamp_us AND s.date = d.date "
                "ORDER BY s.date, s.log_id, s.timestamp_us"
            ).to_arrow_table()
    timings["audits_s"] = time.perf_counter() - t0
    progress(4, total_steps, "states")

    quarantine = _concat_quarantine(parts)
    counts["states"] = states.num_rows
    counts["rows_quarantined"] = _count_by_reason(quarantine, only_rows=True)
    con.close()
    return BuildResult(states, quarantine, [], counts, timings)


def _states_sql(
    con: duckdb.DuckDBPyConnection,
    files: list[DriveFile],
    counts: dict[str, Any],
    timings: dict[str, float],
    progress: ProgressFn,
) -> tuple[pa.Table, int, np.ndarray]:
    """The reference engine: every step in SQL (``sql/states/``). Returns (states, number of bad
    rows, hashes of the logs that went through de-duplication); leaves ``pose_intervals`` and,
    when there are such logs, ``dirty_logs`` in ``con`` for the checks."""
    total_steps = 4
    # 1-2. validity and order check (one pass, file order)
    t0 = time.perf_counter()
    try:
        pre = con.sql(sqlfiles.load("states/precheck")).fetchnumpy()
    except duckdb.Error as exc:
        raise _CorruptFile(_probe_files(con, files, exc)) from exc
    ok = np.asarray(pre["ok"], dtype=bool)
    h = np.asarray(pre["h"], dtype=np.uint64)
    ts = np.asarray(pre["ts"])
    counts["rows_read"] = int(ok.size)
    n_bad = int(ok.size - np.count_nonzero(ok))
    dirty = _dirty_logs(h[ok], ts[ok].astype(np.int64) if n_bad == 0 else np.asarray(ts[ok], dtype=np.int64))
    counts["logs_reordered_or_duplicated"] = int(dirty.size)
    timings["check_rows_s"] = time.perf_counter() - t0
    progress(1, total_steps, "states")

    if dirty.size:
        con.register("dirty_logs", pa.table({"h": pa.array(dirty, pa.uint64())}))
        con.execute("CREATE TEMP VIEW clean_rows AS " + sqlfiles.load("states/clean_rows_dedup"))
    else:
        con.execute("CREATE TEMP VIEW clean_rows AS " + sqlfiles.load("states/clean_rows"))

    # 3. buckets (the only other pass over the raw rows)
    t0 = time.perf_counter()
    try:
        con.execute("CREATE TEMP VIEW pose_buckets AS " + sqlfiles.load("states/pose_buckets"))
        con.execute("CREATE TEMP TABLE pose_intervals AS " + sqlfiles.load("states/pose_intervals"))
    except duckdb.Error as exc:
        raise _CorruptFile(_probe_files(con, files, exc)) from exc
    con.execute("CREATE TEMP VIEW pose_grid AS " + sqlfiles.load("states/pose_grid"))
    timings["buckets_s"] = time.perf_counter() - t0
    progress(2, total_steps, "states")

    # 4. keyframes
    t0 = time.perf_counter()
    states = pack_xy(con.sql(sqlfiles.load("states/trajectory_states")).to_arrow_table())
    timings["keyframes_s"] = time.perf_counter() - t0
    progress(3, total_steps, "states")
    return states, n_bad, dirty


def _column(table: pa.Table, name: str, dtype: Any) -> np.ndarray:
    """One fixed-width column without nulls as a numpy array (no copy when it is one chunk)."""
    col = table.column(name)
    if col.num_chunks == 1:
        return np.asarray(col.chunk(0).to_numpy(zero_copy_only=False), dtype=dtype)
    return np.asarray(col.to_numpy(), dtype=dtype)


def _states_kernels(
    con: duckdb.DuckDBPyConnection,
    files: list[DriveFile],
    partitions: pa.Table,
    config: StatesConfig,
    counts: dict[str, Any],
    timings: dict[str, float],
    progress: ProgressFn,
) -> tuple[pa.Table, int, np.ndarray]:
    """The default engine: DuckDB scans and types the rows once (``pose_rows.sql``); the order
    check, de-duplication, buckets, grid and keyframes are linear passes over the fetched columns
    (``_kernels``). Same results and same relations left in ``con`` as :func:`_states_sql`."""
    total_steps = 4
    t0 = time.perf_counter()
    absent = _absent_columns(files)
    rows = _scan_rows(con, files, partitions, absent)
    timings["scan_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    counts["rows_read"] = int(rows.ok.size)
    n_bad = int(rows.ok.size - np.count_nonzero(rows.ok))
    use, dirty = _rows_in_order(con, rows, n_bad)
    counts["logs_reordered_or_duplicated"] = int(dirty.size)
    timings["check_rows_s"] = time.perf_counter() - t0
    progress(1, total_steps, "states")

    t0 = time.perf_counter()
    buckets = _register_intervals(con, rows, use, config)
    timings["buckets_s"] = time.perf_counter() - t0
    progress(2, total_steps, "states")

    t0 = time.perf_counter()
    states = _keyframe_states(con, rows, partitions, absent, buckets)
    timings["keyframes_s"] = time.perf_counter() - t0
    progress(3, total_steps, "states")
    return states, n_bad, dirty


@dataclass
class _ScannedRows:
    """``pose_rows.sql`` fetched: one entry per raw row in scan order, numpy arrays without a copy
    where the column is one chunk; a column that no file has is filled with its constant."""

    table: pa.Table  # the fetched rows (log_id, extra, vehicle_id_file and file_row_number are read from it)
    h: np.ndarray  # uint64, identifies the log
    ts: np.ndarray
    ok: np.ndarray
    findex: np.ndarray  # int32, the file's position in the list read
    frank: np.ndarray  # int32, the file's rank by name
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    yaw_rate: np.ndarray
    nbo: np.ndarray  # int32, n_bad_optional
    day: np.ndarray  # int32, by file rank (not by row): the date of the file, as days since the epoch


def _scan_rows(con: duckdb.DuckDBPyConnection, files: list[DriveFile], partitions: pa.Table,
               absent: list[str]) -> _ScannedRows:
    sql = sqlfiles.load("states/pose_rows")
    # columns no file has are constants: not fetched per row (the optimizer drops them); row
    # numbers in 4 bytes when every file has fewer than 2^32 rows (their footers say)
    narrow = max((f.num_rows for f in files), default=0) < 2**32
    if absent or narrow:
        sql = ("SELECT *" + (f" EXCLUDE ({', '.join(absent)})" if absent else "")
               + (" REPLACE (CAST(file_row_number AS UINTEGER) AS file_row_number)" if narrow else "")
               + f" FROM ({sql})")
    try:
        # one record batch, so that the numeric columns are numpy arrays without a copy
        rows = con.sql(sql).to_arrow_table(batch_size=max(1, sum(f.num_rows for f in files)))
    except duckdb.Error as exc:
        raise _CorruptFile(_probe_files(con, files, exc)) from exc
    n_rows = rows.num_rows
    findex = _column(rows, "file_index", np.int32)
    x, y, yaw = (_column(rows, c, np.float64) for c in ("x", "y", "yaw"))
    speed, accel, yaw_rate = (np.full(n_rows, np.nan) if c in absent else _column(rows, c, np.float64)
                              for c in ("speed", "accel", "yaw_rate"))
    nbo = np.zeros(n_rows, np.int32) if "n_bad_optional" in absent else _column(rows, "n_bad_optional", np.int32)
    # day of each file, by rank (the dates of the partitions table)
    day = np.empty(partitions.num_rows, dtype=np.int32)
    day[partitions.column("file_rank").to_numpy()] = partitions.column("date").cast(pa.int32()).to_numpy()
    return _ScannedRows(
        table=rows, h=_column(rows, "h", np.uint64), ts=_column(rows, "ts", np.int64), ok=_column(rows, "ok", np.bool_),
        findex=findex, frank=partitions.column("file_rank").to_numpy().astype(np.int32)[findex],
        x=x, y=y, yaw=yaw, speed=speed, accel=accel, yaw_rate=yaw_rate, nbo=nbo, day=day,
    )


def _rows_in_order(con: duckdb.DuckDBPyConnection, rows: _ScannedRows, n_bad: int) -> tuple[np.ndarray, np.ndarray]:
    """(the indices of the rows to use, in time order within each log; the hashes of the logs that
    were sorted and de-duplicated, registered in ``con`` as ``dirty_logs`` when there are any).

    The order check: a log whose good rows are not one strictly increasing run in scan order is
    sorted and de-duplicated like clean_rows_dedup.sql (first by file name and row number)."""
    h, ts, ok, frank = rows.h, rows.ts, rows.ok, rows.frank
    run_h, bad_h = _kernels.order_runs(h, ts, ok)
    uniq, n_runs = np.unique(run_h, return_counts=True)
    dirty = np.union1d(np.unique(bad_h), uniq[n_runs > 1]).astype(np.uint64)
    if dirty.size:
        in_dirty = np.isin(h, dirty) & ok
        sel = np.flatnonzero(in_dirty)
        frn = _column(rows.table, "file_row_number", np.int64)[sel]
        sel_day = rows.day[frank[sel]]
        order = np.lexsort((frn, frank[sel], ts[sel], h[sel], sel_day))
        sel, sel_day = sel[order], sel_day[order]
        first = np.ones(sel.size, dtype=bool)
        first[1:] = (h[sel[1:]] != h[sel[:-1]]) | (ts[sel[1:]] != ts[sel[:-1]]) | (sel_day[1:] != sel_day[:-1])
        use = np.concatenate([np.flatnonzero(ok & ~in_dirty), sel[first]])
        con.register("dirty_logs", pa.table({"h": pa.array(dirty, pa.uint64())}))
    elif n_bad:
        use = np.flatnonzero(ok)
    else:
        use = np.arange(ok.size, dtype=np.int64)
    return use, dirty


class _Buckets(NamedTuple):
    """What the grid pass reads of the buckets: one entry per (date, log, 500-ms bucket)."""

    group_start: np.ndarray
    b: np.ndarray
    f_row: np.ndarray
    l_row: np.ndarray
    pb: np.ndarray
    prev_inner: np.ndarray
    interval_ok: np.ndarray


def _register_intervals(con: duckdb.DuckDBPyConnection, rows: _ScannedRows, use: np.ndarray,
                        config: StatesConfig) -> _Buckets:
    """The buckets and the intervals between them (pose_buckets.sql, pose_intervals.sql); the
    columns of ``pose_intervals`` that the checks read are registered in ``con``."""
    ts, x, y = rows.ts, rows.x, rows.y
    (group_start, b, n, f_row, l_row, rss, _vx, _vy, nbad, pb, gap_us, inner, prev_inner, boundary,
     interval_ok) = _kernels.pose_buckets(use, rows.h, rows.day, rows.frank, ts, x, y, rows.nbo, GRID_STEP_US,
                                          config.max_gap_us, float(config.jump_m), float(config.max_speed_mps))
    log_ids = rows.table.column("log_id")
    group = np.cumsum(group_start, dtype=np.int64) - 1  # (date, log) group of each bucket
    first_rows = f_row[group_start]
    l_ts, l_x, l_y = ts[l_row], x[l_row], y[l_row]

    def prev(v: np.ndarray) -> pa.Array:  # the previous bucket's value in the same log, else NULL
        return pa.array(np.r_[v[:1], v[:-1]], mask=group_start)

    con.register("pose_interval_rows", pa.table({
        "date": pa.array(rows.day[rows.frank[first_rows]][group], pa.int32()).cast(pa.date32()),
        "log_id": pa.DictionaryArray.from_arrays(pa.array(group, pa.int32()), log_ids.take(pa.array(first_rows))),
        "b": b, "n": n, "pb": pa.array(pb, mask=group_start),
        "f_ts": ts[f_row], "l_ts": l_ts, "p_ts": prev(l_ts),
        "f_x": x[f_row], "f_y": y[f_row], "p_x": prev(l_x), "p_y": prev(l_y),
        "rss": rss, "n_bad_optional": nbad, "gap_us": pa.array(gap_us, mask=group_start),
        "inner_jump": inner, "prev_inner_jump": prev_inner,
        "boundary_jump": boundary, "interval_ok": interval_ok,
    }))
    # the columns of pose_intervals.sql that the checks read
    con.execute("CREATE TEMP VIEW pose_intervals AS SELECT *, struct_pack(x := f_x, y := f_y) AS f "
                "FROM pose_interval_rows")
    return _Buckets(group_start, b, f_row, l_row, pb, prev_inner, interval_ok)


def _keyframe_states(con: duckdb.DuckDBPyConnection, rows: _ScannedRows, partitions: pa.Table, absent: list[str],
                     bk: _Buckets) -> pa.Table:
    """Grid poses and keyframes (pose_grid.sql, trajectory_states.sql) as the states table."""
    step = GRID_STEP_US
    gstart, gm, gf, brk, pose = _kernels.pose_grid(bk.group_start, bk.b, bk.f_row, bk.l_row, bk.pb, bk.prev_inner,
                                                   bk.interval_ok, rows.ts, rows.x, rows.y, rows.yaw, rows.speed,
                                                   rows.accel, rows.yaw_rate, step)
    gi, k_yaw, k_v, k_a, k_h, k_src, fut, past = _kernels.keyframes(gstart, gm, brk, pose, step, FUTURE_STEPS,
                                                                     PAST_STEPS)
    src = gf[gi]
    src_rows = pa.array(src)
    gt = gm[gi] * step
    log_ids = rows.table.column("log_id")
    return pa.table({
        "state_id": _state_ids(log_ids, src, gt),
        "date": pa.array(rows.day[rows.frank[src]], pa.int32()).cast(pa.date32()),
        "log_id": log_ids.take(src_rows),
        "vehicle_id": _vehicle_ids(None if "vehicle_id_file" in absent else rows.table.column("vehicle_id_file"),
                                   partitions, rows.findex, src),
        "timestamp_us": gt,
        "x": pose[gi, 0], "y": pose[gi, 1], "yaw": k_yaw, "v": k_v, "a": k_a, "h": k_h,
        "kinematics_source": pa.array(_kernels.SOURCES).take(pa.array(k_src)),
        "fut_xy": _nested_xy(fut, FUTURE_STEPS),
        "past_xy": _nested_xy(past, PAST_STEPS),
        "extra": _extra_json(con, rows.table.column("extra").take(src_rows)),
    })


def _drop_implausible(states: pa.Table, config: StatesConfig) -> tuple[pa.Table, pa.Table]:
    """(the states whose every number is finite and plausible, quarantine records of the others).

    The output check of the stage: ``v``, ``a``, ``h`` within the configured bounds, the pose
    within the pose bounds, and every future / past point within ``speed_max_mps`` times its
    horizon (8 s covers both). Rows with absurd values are quarantined before states are built, so
    this catches what finite differences make of absurd but smooth motion; nothing finite but
    absurd reaches the clustering (whose grids and sums assume plausible values)."""
    empty = pa.table({c: pa.array([], pa.string()) for c in _QUARANTINE_COLS})
    n = states.num_rows
    if n == 0 or "v" not in states.column_names:
        return states, empty

    def num(name: str) -> np.ndarray:
        return np.asarray(states.column(name).to_numpy(zero_copy_only=False), dtype=np.float64)

    def flat(name: str, width: int) -> np.ndarray:
        col = states.column(name).combine_chunks()
        vals = col.flatten().flatten() if len(col) else pa.array([], pa.float64())
        out = np.asarray(vals.to_numpy(zero_copy_only=False), dtype=np.float64)
        return out.reshape(n, width) if out.size == n * width else np.full((n, width), np.nan)

    bounds = {"v": config.speed_max_mps, "a": config.accel_max_mps2, "h": config.yaw_rate_max_rps,
              "x": config.xy_max_m, "y": config.xy_max_m, "yaw": config.yaw_max_rad}
    bad = np.zeros(n, dtype=bool)
    which: list[tuple[str, np.ndarray]] = []
    for name, bound in bounds.items():
        b = ~(np.abs(num(name)) <= bound)  # NaN is not <= anything
        bad |= b
        which.append((name, b))
    reach = config.speed_max_mps * 8.0
    for name, width in (("fut_xy", 2 * FUTURE_STEPS), ("past_xy", 2 * PAST_STEPS)):
        b = ~(np.abs(flat(name, width)) <= reach).all(axis=1)
        bad |= b
        which.append((name, b))
    if not bad.any():
        return states, empty
    idx = np.flatnonzero(bad)
    sub = states.take(pa.array(idx))
    v, a, h = (num(c)[idx] for c in ("v", "a", "h"))
    detail = [f"non-finite or implausible {', '.join(name for name, b in which if b[i])} "
              f"(v={vv:.6g} m/s, a={aa:.6g} m/s², h={hh:.6g} rad/s)"
              for i, vv, aa, hh in zip(idx, v, a, h, strict=True)]
    q = pa.table({
        "date": sub.column("date"),
        "source_file": pa.nulls(len(idx), pa.string()),
        "log_id": sub.column("log_id"),
        "timestamp_us": sub.column("timestamp_us"),
        "reason": pa.array(["implausible_state"] * len(idx), pa.string()),
        "detail": pa.array(detail, pa.string()),
    })
    return states.filter(pa.array(~bad)), q


def _absent_columns(files: Sequence[DriveFile]) -> list[str]:
    """The columns of ``pose_rows.sql`` that are the same constant on every row because no file
    has their source: an optional value (NULL, fetched as NaN) that no file or partition path
    provides, its count of non-finite values (0), the files' own vehicle_id (NULL)."""
    have: set[str] = set()
    for f in files:
        have.update(f.columns)
        have.update(k for k, _ in f.partition_keys)
    absent = [c for c in ("speed", "accel", "yaw_rate") if c not in have]
    if len(absent) == 3:
        absent.append("n_bad_optional")
    if "vehicle_id" not in {c for f in files for c in f.columns}:
        absent.append("vehicle_id_file")
    return absent


def _vehicle_ids(in_file: pa.ChunkedArray | None, partitions: pa.Table, findex: np.ndarray,
                 rows: np.ndarray) -> pa.Array:
    """vehicle_id of the raw rows ``rows``: the partition path's value of their file where it has
    one, else the file's own column (as ``drive_rows``; None: no file has one)."""
    own = pa.nulls(len(rows), pa.string()) if in_file is None else in_file.take(pa.array(rows))
    if "part_vehicle_id" not in partitions.column_names:
        return own
    part = partitions.column("part_vehicle_id").take(pa.array(findex[rows]))
    return pc.coalesce(part, own)


def _state_ids(log_ids: pa.ChunkedArray, rows: np.ndarray, gt: np.ndarray) -> pa.Array:
    """``log_id || '@' || CAST(gt AS VARCHAR)`` for the log ids at ``rows`` (as trajectory_states.sql)."""
    arr = log_ids.chunk(0) if log_ids.num_chunks == 1 else log_ids.combine_chunks()
    if pa.types.is_string(arr.type) and not (gt < 0).any():  # the rows are good rows: no NULL log id
        _, off_buf, data_buf = arr.buffers()
        offsets = np.frombuffer(off_buf, dtype=np.int32)[arr.offset: arr.offset + len(arr) + 1]
        data = np.frombuffer(data_buf, dtype=np.uint8) if data_buf is not None else np.zeros(0, np.uint8)
        out_off, out = _kernels.state_ids(offsets, data, rows, gt)
        if out.size < 2**31:
            return pa.StringArray.from_buffers(len(rows), pa.py_buffer(out_off.astype(np.int32)), pa.py_buffer(out))
    ids = pc.binary_join_element_wise(arr.take(pa.array(rows)), pc.cast(pa.array(gt), pa.string()), "@")
    return ids.cast(pa.string())


def _nested_xy(flat: np.ndarray, steps: int) -> pa.ListArray:
    """(n, 2·steps) → a list<list<double>> column of n (steps, 2) lists sharing the buffer."""
    n = flat.shape[0]
    values = pa.array(np.ascontiguousarray(flat).reshape(-1))
    inner = pa.ListArray.from_arrays(pa.array(np.arange(0, 2 * steps * n + 1, 2, dtype=np.int32)), values)
    return pa.ListArray.from_arrays(pa.array(np.arange(0, steps * n + 1, steps, dtype=np.int32)), inner)


def _extra_json(con: duckdb.DuckDBPyConnection, extra: pa.ChunkedArray) -> pa.Array | pa.ChunkedArray:
    """The extra columns of each state's source row as JSON text (``state_extra.sql``), written once
    per distinct value when the fields allow an exact key (few distinct values: a maneuver label)."""
    if pa.types.is_null(extra.type):
        return pa.nulls(len(extra), pa.string())
    arr = extra.combine_chunks() if isinstance(extra, pa.ChunkedArray) else extra
    found = _exact_key(arr)
    inverse = None
    if found is not None:
        rep, inverse = _distinct(*found)
        if rep.size < len(arr):
            arr = arr.take(pa.array(rep))
        else:
            inverse = None
    con.register("state_extra_rows", pa.table({"gextra": arr}))
    out = con.sql(sqlfiles.load("states/state_extra")).to_arrow_table().column("extra").combine_chunks()
    return out if inverse is None else out.take(pa.array(inverse))


def _distinct(key: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(a row of each distinct key, in increasing key order; each row's index among them) for
    keys in [0, size): by a table over the key space when it is small, else by sorting."""
    if size <= max(1 << 20, 4 * key.size):
        present = np.zeros(size, dtype=bool)
        present[key] = True
        codes = np.flatnonzero(present)
        remap = np.empty(size, dtype=np.int64)
        remap[codes] = np.arange(codes.size)
        inverse = remap[key]
        rep = np.empty(codes.size, dtype=np.int64)
        rep[inverse] = np.arange(key.size)  # any row of the key: they hold the same value
        return rep, inverse
    _, rep, inverse = np.unique(key, return_index=True, return_inverse=True)
    return rep, inverse.reshape(-1)


def _exact_key(arr: pa.Array) -> tuple[np.ndarray, int] | None:
    """((n,) int64, the size of its range): equal exactly when two struct values are equal (floats
    by their bits), or None when a field's type has no such key here or the key would not fit 63
    bits."""
    if not pa.types.is_struct(arr.type) or arr.offset:
        return None
    key = np.asarray(arr.is_valid(), dtype=np.int64)
    size = 2
    for i in range(arr.type.num_fields):
        f = arr.field(i)
        t = f.type
        if pa.types.is_floating(t) and t.bit_width == 64:
            f = pa.array(f.fill_null(0.0).to_numpy().view(np.int64), mask=np.asarray(f.is_null()))
        elif not (pa.types.is_string(t) or pa.types.is_large_string(t) or pa.types.is_integer(t)
                  or pa.types.is_boolean(t) or pa.types.is_date(t) or pa.types.is_timestamp(t)):
            return None
        enc = pc.dictionary_encode(f, null_encoding="encode")
        n_codes = len(enc.dictionary)
        if size * n_codes >= 2**62:
            return None
        key = key * n_codes + np.asarray(enc.indices.to_numpy(zero_copy_only=False), dtype=np.int64)
        size *= n_codes
    return key, size


def pack_xy(flat: pa.Table) -> pa.Table:
    """Reshape the flat ``fut_xy`` (DOUBLE[24]) and ``past_xy`` (DOUBLE[8]) arrays of the SQL into
    (n, 12, 2) and (n, 4, 2) nested list columns, chunk by chunk, sharing the value buffers."""
    out = flat
    for name, steps in (("fut_xy", FUTURE_STEPS), ("past_xy", PAST_STEPS)):
        chunks = []
        for chunk in flat.column(name).chunks:
            n = len(chunk)
            values = chunk.flatten() if chunk.offset or chunk.null_count else chunk.values
            inner = pa.ListArray.from_arrays(pa.array(np.arange(0, 2 * steps * n + 1, 2, dtype=np.int32)), values)
            chunks.append(pa.ListArray.from_arrays(pa.array(np.arange(0, steps * n + 1, steps, dtype=np.int32)), inner))
        col = pa.chunked_array(chunks, type=pa.list_(pa.list_(pa.float64())))
        out = out.set_column(out.schema.get_field_index(name), name, col)
    return out


def _concat_quarantine(parts: list[pa.Table]) -> pa.Table:
    schema = pa.schema(
        [("date", pa.date32()), ("source_file", pa.string()), ("log_id", pa.string()),
         ("timestamp_us", pa.int64()), ("reason", pa.string()), ("detail", pa.string())]
    )
    tables = [p.select(_QUARANTINE_COLS).cast(schema) for p in parts if p.num_rows]
    q = pa.concat_tables(tables) if tables else schema.empty_table()
    return q.append_column("rows", pa.array(np.ones(q.num_rows, dtype=np.int64)))


def _count_by_reason(q: pa.Table, only_rows: bool = False) -> dict[str, int]:
    if q.num_rows == 0:
        return {}
    reasons, n = np.unique(np.asarray(q.column("reason").to_pylist(), dtype=object), return_counts=True)
    return {str(r): int(c) for r, c in zip(reasons, n, strict=True)}
