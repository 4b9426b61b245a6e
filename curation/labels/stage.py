"""The two ways labels enter the lake: a returned manifest, or an import from elsewhere."""

from __future__ import annotations

import datetime as dt
import json
import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import duckdb
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.json as pajson
import pyarrow.parquet as pq

from curation import sqlfiles
from curation.errors import CurationError
from curation.lake import Lake, Location, files, is_url, join, location, name_of, new_run_id, parent_of, record_run

log = logging.getLogger(__name__)

_EXAMPLES = 5
PathLike = str | os.PathLike[str]


class LabelsError(CurationError):
    """Labels cannot be recorded as asked (unknown manifest, ids not in it, unreadable file)."""

    def __init__(self, message: str, *, path: str | None = None, run_id: str | None = None) -> None:
        super().__init__(message)
        self.path = path
        self.run_id = run_id


@dataclass
class LabelsSummary:
    """The outcome of one ``labels add`` / ``labels import`` run.

    requested: distinct states asked for (ids, or the states the windows cover);
    added: new rows in ``labels``; already_labeled: requested states that were labeled before;
    unknown: ids (or, for windows, logs) not found, with up to five examples.
    """

    run_id: str
    lake: str
    command: str  # 'labels add' | 'labels import'
    source: str  # 'manifest' | 'import'
    path: str
    manifest_run_id: str | None = None
    mode: str = "state_ids"  # 'state_ids' | 'windows'
    requested: int = 0
    added: int = 0
    already_labeled: int = 0
    unknown: int = 0
    unknown_examples: list[str] = field(default_factory=list)
    counts: dict[str, Any] = field(default_factory=dict)
    labels_version: int | None = None
    timings: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in (
            "run_id", "lake", "command", "source", "path", "manifest_run_id", "mode", "requested", "added",
            "already_labeled", "unknown", "unknown_examples", "counts", "labels_version")}
        out["timings"] = {k: round(v, 4) for k, v in self.timings.items()}
        return out


def read_id_file(path: PathLike) -> pa.Table:
    """Read a Parquet, CSV or JSON-lines file (by extension) into a table (a local file or a URL)."""
    p = location(path)
    if not files.isfile(p):
        raise LabelsError(f"no such file: {p}", path=str(p))
    ext = Path(name_of(p)).suffix.lower()
    try:
        src: Any = pa.BufferReader(files.read_bytes(p)) if is_url(p) else p
        if ext in (".parquet", ".pq"):
            return pq.read_table(src)
        if ext in (".csv", ".tsv"):
            opts = pacsv.ParseOptions(delimiter="\t" if ext == ".tsv" else ",")
            return pacsv.read_csv(src, parse_options=opts,
                                  convert_options=pacsv.ConvertOptions(column_types={"state_id": pa.string(),
                                                                                     "log_id": pa.string()}))
        if ext in (".jsonl", ".ndjson", ".json"):
            return pajson.read_json(src)
    except (pa.ArrowInvalid, OSError) as exc:
        raise LabelsError(f"cannot read {p}: {str(exc).splitlines()[0]}", path=str(p)) from exc
    raise LabelsError(f"unsupported file type {ext!r} for {p}: use .parquet, .csv or .jsonl", path=str(p))


def add_labels(
    lake: Lake | str,
    manifest_path: PathLike,
    state_ids: Sequence[str] | PathLike | None = None,
    run_id: str | None = None,
) -> LabelsSummary:
    """Record that the manifest at ``manifest_path`` (its folder or its ``manifest.parquet``) came back
    annotated: all of it, or only ``state_ids`` (a list, or a Parquet/CSV/JSONL file with a
    ``state_id`` column). Ids that are not in the manifest are an error (nothing is written)."""
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    run_id = run_id or new_run_id()
    started = dt.datetime.now(dt.UTC)
    t0 = time.perf_counter()
    mdir, manifest = _read_manifest(lake, manifest_path)
    manifest_run_id = _manifest_run_id(lake, mdir)
    rows = manifest.select(["state_id", "log_id", "timestamp_us"])
    given = None
    if state_ids is not None:
        given = _ids_from(state_ids)
        inside = pc.is_in(given, value_set=rows.column("state_id").combine_chunks())
        outside = given.filter(pc.invert(inside))
        if len(outside):
            raise LabelsError(
                f"{len(outside)} of {len(given)} returned state ids are not in manifest {mdir} "
                f"(e.g. {', '.join(outside.slice(0, _EXAMPLES).to_pylist())}); nothing was recorded",
                path=str(mdir), run_id=manifest_run_id)
        rows = rows.filter(pc.is_in(rows.column("state_id"), value_set=given))
    summary = LabelsSummary(run_id, str(lake.root), "labels add", "manifest", str(mdir), manifest_run_id,
                            counts={"manifest_states": manifest.num_rows,
                                    "partial": given is not None and rows.num_rows < manifest.num_rows})
    dates = manifest.column("date") if "date" in manifest.column_names else None
    rows = _known_states(lake, rows, summary, mdir, manifest_run_id, dates)
    _commit(lake, summary, rows, started, t0)
    return summary


def import_labels(lake: Lake | str, path: PathLike, run_id: str | None = None) -> LabelsSummary:
    """Import labels made elsewhere from a Parquet/CSV/JSONL file of either ``state_id`` values or log
    time windows (``log_id``, ``start_us``, ``end_us``; both ends included). Unknown state ids and
    logs are counted and reported (summary and ``runs``), the known ones are recorded."""
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    run_id = run_id or new_run_id()
    started = dt.datetime.now(dt.UTC)
    t0 = time.perf_counter()
    data = read_id_file(path)
    shown = str(path) if is_url(location(path)) else str(Path(location(path)).resolve())
    summary = LabelsSummary(run_id, str(lake.root), "labels import", "import", shown)
    cols = set(data.column_names)
    if "state_id" in cols:
        given = _ids_from(data)
        states = lake.read("trajectory_states", columns=["state_id", "log_id", "timestamp_us"],
                           filters=pc.field("state_id").isin(given))
        known = pc.is_in(given, value_set=states.column("state_id").combine_chunks())
        unknown = given.filter(pc.invert(known))
        rows = states.filter(pc.is_in(states.column("state_id"), value_set=given))
        summary.unknown, summary.unknown_examples = len(unknown), unknown.slice(0, _EXAMPLES).to_pylist()
        summary.counts["ids_in_file"] = len(given)
    elif {"log_id", "start_us", "end_us"} <= cols:
        summary.mode = "windows"
        states = lake.read("trajectory_states", columns=["state_id", "log_id", "timestamp_us"])
        rows = _states_in_windows(data, states, summary, path)
    else:
        raise LabelsError(f"{path} has columns {sorted(cols)}: expected 'state_id', or 'log_id', 'start_us' "
                          "and 'end_us'", path=str(path))
    if summary.unknown:
        log.warning("labels import %s: %d unknown %s (e.g. %s)", run_id, summary.unknown,
                    "logs" if summary.mode == "windows" else "state ids", ", ".join(summary.unknown_examples))
    _commit(lake, summary, rows, started, t0)
    return summary


def _states_in_windows(data: pa.Table, states: pa.Table, summary: LabelsSummary, path: PathLike) -> pa.Table:
    try:
        windows = data.select(["log_id", "start_us", "end_us"]).cast(
            pa.schema([("log_id", pa.string()), ("start_us", pa.int64()), ("end_us", pa.int64())]))
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
        raise LabelsError(f"{path}: log_id must be text and start_us / end_us integers (µs): {exc}",
                          path=str(path)) from exc
    bad = pc.or_kleene(pc.or_kleene(pc.is_null(windows.column("start_us")), pc.is_null(windows.column("end_us"))),
                       pc.greater(windows.column("start_us"), windows.column("end_us")))
    bad = pc.fill_null(pc.or_kleene(bad, pc.is_null(windows.column("log_id"))), True)
    summary.counts["windows"] = windows.num_rows
    summary.counts["invalid_windows"] = int(pc.sum(bad).as_py() or 0)
    windows = windows.filter(pc.invert(bad))
    logs = windows.column("log_id").combine_chunks().unique()
    unknown = logs.filter(pc.invert(pc.is_in(logs, value_set=states.column("log_id").combine_chunks())))
    summary.unknown, summary.unknown_examples = len(unknown), sorted(unknown.to_pylist())[:_EXAMPLES]
    con = duckdb.connect(":memory:")
    try:
        con.register("states", states)
        con.register("windows", windows)
        rows = con.sql(sqlfiles.load("select/labels_from_windows")).to_arrow_table()
        covered = con.execute("SELECT count(*) FROM windows AS w WHERE NOT EXISTS (SELECT 1 FROM states AS s "
                          "WHERE s.log_id = w.log_id AND s.timestamp_us BETWEEN w.start_us AND w.end_us)").fetchone()
    finally:
        con.close()
    summary.counts["windows_without_states"] = int(covered[0]) if covered else 0
    return rows


def _commit(lake: Lake, s: LabelsSummary, rows: pa.Table, started: dt.datetime, t0: float) -> None:
    """Drop duplicates and already-labeled states, write the rest as one commit, record the run."""
    rows = rows.group_by("state_id", use_threads=False).aggregate([("log_id", "min"), ("timestamp_us", "min")])
    rows = rows.rename_columns(["state_id", "log_id", "timestamp_us"]).sort_by("state_id")
    s.requested = rows.num_rows
    before = lake.read("labels", columns=["state_id"]).column("state_id")
    if len(before):
        old = pc.is_in(rows.column("state_id"), value_set=before.combine_chunks().unique())
        s.already_labeled = int(pc.sum(old).as_py() or 0)
        rows = rows.filter(pc.invert(old))
    s.added = rows.num_rows
    now = dt.datetime.now(dt.UTC)
    if rows.num_rows:
        n = rows.num_rows
        table = pa.table({
            "state_id": rows.column("state_id"),
            "log_id": rows.column("log_id"),
            "timestamp_us": rows.column("timestamp_us"),
            "labeled_at": pa.array([now] * n, pa.timestamp("us", tz="UTC")),
            "manifest_run_id": pa.array([s.manifest_run_id] * n, pa.string()),
            "source": pa.array([s.source] * n, pa.string()),
            "run_id": pa.array([s.run_id] * n, pa.string()),
        })
        s.labels_version = lake.write("labels", table, mode="append", description=f"{s.command} {s.run_id}")
    else:
        s.labels_version = lake.version("labels")
    s.timings["total_s"] = time.perf_counter() - t0
    counts = s.counts | {"requested": s.requested, "added": s.added, "already_labeled": s.already_labeled,
                         "unknown": s.unknown, "unknown_examples": s.unknown_examples}
    record_run(lake, s.run_id, s.command, "success", started,
               params={"path": s.path, "manifest_run_id": s.manifest_run_id, "mode": s.mode}, counts=counts,
               timings=s.timings)
    log.info("%s %s: %d added, %d already labeled, %d unknown", s.command, s.run_id, s.added,
             s.already_labeled, s.unknown)


def _read_manifest(lake: Lake, path: PathLike) -> tuple[Location, pa.Table]:
    p = location(path)
    if not is_url(p):
        p = Path(p).resolve()
    mdir = p if lake.isdir(p) else parent_of(p)
    f = join(mdir, "manifest.parquet")
    if not lake.isfile(f):
        raise LabelsError(f"no manifest at {p} (expected a folder written by `curation select`, or its "
                          "manifest.parquet)", path=str(p))
    return mdir, lake.read_parquet(f)


def _known_states(lake: Lake, rows: pa.Table, s: LabelsSummary, mdir: Location, manifest_run_id: str,
                  dates: pa.ChunkedArray | None = None) -> pa.Table:
    """The manifest rows whose state is in this lake. None of them: the manifest comes from another
    lake (or its states were all pruned), an error and nothing recorded. Some of them: the others
    (states pruned since the selection) are counted as unknown and warned about, not recorded."""
    if rows.num_rows == 0:
        return rows
    ids = rows.column("state_id").combine_chunks()
    where = pc.field("state_id").isin(ids)
    if dates is not None:       # the manifest's dates: the other partitions are not read
        where = where & pc.field("date").isin(pc.unique(dates))
    states = lake.read("trajectory_states", columns=["state_id"], filters=where).column("state_id").combine_chunks()
    known = pc.is_in(ids, value_set=states)
    n_known = int(pc.sum(known).as_py() or 0)
    if n_known == rows.num_rows:
        return rows
    unknown = rows.filter(pc.invert(known)).column("state_id")
    examples = ", ".join(unknown.slice(0, _EXAMPLES).to_pylist())
    if n_known == 0:
        raise LabelsError(f"none of the {rows.num_rows} states of manifest {mdir} is in the lake {lake.root} "
                          f"(e.g. {examples}): is it another lake's manifest? nothing was recorded",
                          path=str(mdir), run_id=manifest_run_id)
    s.unknown, s.unknown_examples = len(unknown), unknown.slice(0, _EXAMPLES).to_pylist()
    log.warning("labels add %s: %d of %d manifest states are not in the lake (pruned since the selection?), "
                "not recorded: e.g. %s", s.run_id, len(unknown), rows.num_rows, examples)
    return rows.filter(known)


def _manifest_run_id(lake: Lake, mdir: Location) -> str:
    summary = join(mdir, "summary.json")
    if lake.isfile(summary):
        try:
            return str(json.loads(lake.read_text(summary))["run_id"])
        except (ValueError, KeyError):
            pass
    return name_of(mdir)


def _ids_from(values: Sequence[str] | PathLike | pa.Table) -> pa.Array:
    if isinstance(values, (str, os.PathLike)):
        values = read_id_file(values)
    if isinstance(values, pa.Table):
        if "state_id" not in values.column_names:
            raise LabelsError(f"the state id file has columns {values.column_names}: expected 'state_id'")
        col = values.column("state_id").combine_chunks().cast(pa.string())
    else:
        col = pa.array(list(values), pa.string())
    return pc.drop_null(col).unique()
