"""How the clustering summary is stored, and read back as one row per micro-cluster.

A night changes few rows of the summary and the novelty of most. Measured at 2.6M micro-clusters
(night 26 of ``benchmarks/bench_streaming.py``): the sums, weight, radius and last date change on
5.6 % of the rows (those a state joined), the cluster id on 0.24 %, but ``novelty`` on 71.5 %,
because it moves with every familiar cluster's centroid. So the summary is kept in two tables:

- ``micro_cluster_versions``: every version of a micro-cluster's row that a write left, with the
  write's ``revision`` (0, 1, 2, … over the table's life). A micro-cluster's row is its row of
  the highest revision. A night *appends* the rows it changed (states absorbed, cluster id or
  labeled count changed) and the micro-clusters it created; a rebuild, a coarsening, or a
  *compaction* overwrites the table with one row per micro-cluster. A night compacts when the
  superseded rows would reach ``compact_share`` of the micro-clusters
  (:class:`~curation.cluster.config.StreamConfig`), so the table stays within that share of the
  summary's size and a night writes what it changed.
- ``micro_novelty``: micro_id, novelty and the run that computed it; every run rewrites it (16
  bytes a row: 42 MB at 2.6M micro-clusters, against 1.2 GB for the rows).

Readers see ``micro_clusters`` (:data:`curation.tables.MICRO_CLUSTERS`): :func:`read_micro_clusters`
in Python, the ``micro_clusters`` view in ``curation sql`` (``sql/views/micro_clusters.sql``). A
lake written before this layout holds ``micro_clusters`` itself (one row per micro-cluster,
novelty included); it is read as it is, and the next summary write replaces it with the two
tables (:data:`curation.tables.RETIRED`).

The night reads the rows from the memory-mapped snapshot files that mirror the versions table
write by write (:mod:`curation.cluster.snapshot`): the rows of the last full write, each night's
appended rows and each compaction's, in order.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation.errors import LakeError
from curation.tables import MICRO_CLUSTER_VERSIONS, MICRO_CLUSTERS

from . import kernels as K
from .snapshot import Part, load_snapshot

if TYPE_CHECKING:
    from curation.lake import Lake

log = logging.getLogger("curation.cluster.store")

VERSIONS = "micro_cluster_versions"
NOVELTY = "micro_novelty"
#: the one-table layout this replaced (read once, then dropped)
RETIRED = "micro_clusters"


def summary_table(lake: Lake) -> str | None:
    """The table that holds the lake's summary rows: the versions table, else a retired
    ``micro_clusters``, else None (nothing clustered yet)."""
    if lake.has_table(VERSIONS):
        return VERSIONS
    return RETIRED if lake.has_table(RETIRED) else None


def summary_metadata(lake: Lake) -> dict[str, str]:
    """The metadata of the summary rows' last write ({} when there is none)."""
    name = summary_table(lake)
    return {} if name is None else lake.commit_metadata(name)


@dataclass
class StoredRows:
    """The summary's rows as stored: ``parts`` in revision order (each part's micro ids distinct;
    a later part's row replaces an earlier one's), and where they came from."""

    lake: Lake
    parts: list[pa.Table]
    retired: bool = False                  # from a retired ``micro_clusters`` (novelty in its rows)
    digest: str | None = None              # of the sums, when the snapshot names it
    snapshot_files: list[Part] | None = None   # the snapshot's files, one per part
    pos: np.ndarray = field(init=False)    # (M,) row of each micro-cluster in the parts, end to end
    _ids: list[np.ndarray] = field(init=False)
    _current: list[np.ndarray] = field(init=False)   # per part, (rows,) bool: the row is its micro-cluster's current one
    # per (part, first row, rows) of a column chunk: its micro ids and the rows to take (None: all);
    # the columns of a part share their chunks, so this is worked out once, not once per column
    _plans: dict[tuple[int, int, int], tuple[np.ndarray, np.ndarray | None, bool]] = field(init=False,
                                                                                         default_factory=dict)

    def __post_init__(self) -> None:
        self._ids = [np.asarray(p.column("micro_id").to_numpy(), np.int64) for p in self.parts]
        m = max((int(i.max()) + 1 for i in self._ids if len(i)), default=0)
        pos = np.full(m, -1, np.int64)
        at = 0
        for ids in self._ids:
            if len(ids) and (ids.min() < 0 or np.bincount(ids, minlength=m).max() > 1):
                raise LakeError("the clustering summary holds a micro-cluster twice in one write",
                                lake=str(self.lake.root), table=VERSIONS)
            pos[ids] = at + np.arange(len(ids))
            at += len(ids)
        if (pos < 0).any():
            raise LakeError("micro_clusters ids are not 0..M-1", lake=str(self.lake.root), table=VERSIONS)
        self.pos = pos
        self._current, at = [], 0
        for ids in self._ids:
            self._current.append(pos[ids] == at + np.arange(len(ids)))
            at += len(ids)

    @property
    def m(self) -> int:
        return len(self.pos)

    @property
    def stored(self) -> int:
        """Rows stored, the superseded ones included."""
        return sum(p.num_rows for p in self.parts)

    @property
    def revision(self) -> int:
        """The highest revision stored (-1: none, or a retired table)."""
        if self.retired or not self.parts:
            return -1
        return max(int(pc.max(p.column("revision")).as_py()) for p in self.parts if p.num_rows)

    def _chunks(self, name: str) -> list[tuple[np.ndarray, pa.Array, np.ndarray | None, bool]]:
        """(micro ids, values, rows to take, whether the ids are consecutive) of column ``name``,
        chunk by chunk, in revision order. The rows to take are None (all of them) for a chunk of
        consecutive ids (copied as one slice; a later chunk overwrites its superseded rows), else
        the chunk's current rows."""
        out = []
        for p, (ids, current, part) in enumerate(zip(self._ids, self._current, self.parts, strict=True)):
            at = 0
            for chunk in part.column(name).chunks:
                n = len(chunk)
                plan = self._plans.get((p, at, n))
                if plan is None:
                    cid, cur = ids[at:at + n], current[at:at + n]
                    run = _consecutive(cid)
                    plan = self._plans[(p, at, n)] = (cid, None if run or bool(cur.all()) else cur, run)
                out.append((plan[0], chunk, plan[1], plan[2]))
                at += n
        return out

    def array(self, name: str, dtype: Any, fill: Any = None) -> np.ndarray:
        """(M,) column ``name`` of the current rows, copied (never a view of a memory-mapped file)."""
        out = np.empty(self.m, dtype)
        for ids, chunk, take, run in self._chunks(name):
            col = chunk.cast(pa.int32()) if pa.types.is_date(chunk.type) else chunk
            col = col.fill_null(fill) if fill is not None else col
            values = np.asarray(col.to_numpy(zero_copy_only=False), dtype)
            _put(out, ids, values, run) if take is None else _put(out, ids[take], values[take])
        return out

    def objects(self, name: str, few: bool = False) -> np.ndarray:
        """(M,) object array of string column ``name`` (None for NULL). A column of ``few`` distinct
        values (run ids) goes through its dictionary: no Python string per row."""
        out = np.empty(self.m, object)
        for ids, chunk, take, run in self._chunks(name):
            if take is not None:
                ids, chunk, run = ids[take], chunk.filter(pa.array(take)), False
            if few and not pa.types.is_dictionary(chunk.type):
                chunk = pc.dictionary_encode(chunk)
            if pa.types.is_dictionary(chunk.type):
                values = np.asarray([*chunk.dictionary.to_pylist(), None], object)
                _put(out, ids, values[np.asarray(chunk.indices.fill_null(len(chunk.dictionary)).to_numpy(), np.int64)],
                     run)
            else:
                _put(out, ids, np.asarray(chunk.to_numpy(zero_copy_only=False), object), run)
        return out

    def strings(self, name: str) -> pa.Array:
        """(M,) string column ``name`` of the current rows, in micro-id order, as one Arrow array
        (copied out of the parts: never a view of a memory-mapped file)."""
        ids, values = [], []
        for pid, current, part in zip(self._ids, self._current, self.parts, strict=True):
            col = part.column(name)
            if not current.all():
                col, pid = col.filter(pa.array(current)), pid[current]
            ids.append(pid)
            values.extend(c.cast(pa.string()) for c in col.chunks)
        if not values:
            return pa.array([], pa.string())
        order = np.concatenate(ids)
        # copied: concat_arrays of one chunk would hand back that chunk, a view of the file
        out = pa.concat_arrays(values) if len(values) > 1 else pa.concat_arrays([values[0], pa.array([], pa.string())])
        if _consecutive(order) and int(order[0]) == 0:
            return out
        where = np.empty(len(order), np.int64)
        where[order] = np.arange(len(order))
        return out.take(pa.array(where))

    def matrix(self, name: str, width: int, reserve: int = 0) -> np.ndarray:
        """(M, width) list column ``name``, copied chunk by chunk into an array with ``reserve``
        rows of room after it (the view of its first M rows is returned)."""
        buf = np.empty((self.m + max(int(reserve), 0), width))
        for ids, chunk, take, run in self._chunks(name):
            values = np.asarray(chunk.flatten(), np.float64)
            if chunk.null_count or len(values) != len(chunk) * width:
                raise LakeError(f"micro_clusters.{name} must hold {width} values in every row",
                                lake=str(self.lake.root), table=VERSIONS)
            values = values.reshape(len(chunk), width)
            # the current rows straight from the file into place (no copy of them in between)
            _put(buf, ids, values, run) if take is None else K.put_rows_nb(buf, ids, values, take)
        return buf[: self.m]

    def novelty(self, runs: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """((M,) novelty, NaN where none; with ``runs``, (M,) object: the run that computed it)."""
        if self.retired:
            return self.array("novelty", np.float64, np.nan), self.objects("updated_run", few=True) if runs else None
        nov = np.full(self.m, np.nan)
        t = self.lake.read(NOVELTY, columns=["micro_id", "novelty", "run_id"] if runs else ["micro_id", "novelty"])
        ids = t.column("micro_id").to_numpy()
        keep = ids < self.m          # rows of a write that did not complete are not the summary's
        nov[ids[keep]] = np.asarray(t.column("novelty").fill_null(np.nan).to_numpy(), np.float64)[keep]
        if not runs:
            return nov, None
        who = np.full(self.m, None, object)
        d = pc.dictionary_encode(t.column("run_id").combine_chunks())
        names = np.asarray([*d.dictionary.to_pylist(), None], object)
        who[ids[keep]] = names[np.asarray(d.indices.fill_null(len(d.dictionary)).to_numpy(), np.int64)][keep]
        return nov, who

    def current(self, columns: list[str] | None = None) -> pa.Table:
        """The current rows in micro_id order: ``micro_clusters``' columns (or those ``columns``)."""
        have = set(self.parts[0].column_names) | {"novelty"} if self.parts else set(MICRO_CLUSTERS.names)
        cols = list(columns or [c for c in MICRO_CLUSTERS.names if c in have])   # a retired table may lack some
        stored = [c for c in cols if c != "novelty" or self.retired]
        if len(self.parts) == 1 and np.array_equal(self.pos, np.arange(self.m)):
            t = self.parts[0].select(stored)
        else:
            t = pa.concat_tables([_plain(p.select(stored)) for p in self.parts]).take(self.pos) if self.parts \
                else MICRO_CLUSTERS.empty_table().select(stored)
        t = _plain(t)
        if "novelty" in cols and not self.retired:
            t = t.append_column("novelty", pa.array(self.novelty()[0], pa.float64(), from_pandas=True))
        return t.select(cols)


def _plain(t: pa.Table) -> pa.Table:
    """``t`` with its dictionary-encoded columns (the snapshot's run ids) as plain strings."""
    for i, f in enumerate(t.schema):
        if pa.types.is_dictionary(f.type):
            t = t.set_column(i, pa.field(f.name, f.type.value_type, f.nullable), t.column(i).cast(f.type.value_type))
    return t


def _consecutive(ids: np.ndarray) -> bool:
    """Whether ``ids`` are consecutive ascending integers (the rows of a full write or a compaction)."""
    n = len(ids)
    return bool(n) and int(ids[-1]) - int(ids[0]) == n - 1 and (n < 3 or bool(np.all(np.diff(ids) == 1)))


def _put(out: np.ndarray, ids: np.ndarray, values: np.ndarray, run: bool | None = None) -> None:
    """out[ids] = values; a run of consecutive ids (``run``; None: checked here) as one slice copy."""
    if _consecutive(ids) if run is None else run:
        out[int(ids[0]): int(ids[0]) + len(ids)] = values
    elif len(ids):
        out[ids] = values


def _by_revision(t: pa.Table) -> list[pa.Table]:
    """The rows of the versions table, one part per revision in order."""
    if t.num_rows == 0:
        return []
    rev = t.column("revision").to_numpy()
    if rev.min() == rev.max():
        return [t]
    order = np.argsort(rev, kind="stable")
    t = t.take(pa.array(order))
    cuts = np.r_[0, np.flatnonzero(np.diff(rev[order])) + 1, len(order)]
    return [t.slice(int(a), int(b - a)) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]


def read_rows(lake: Lake) -> StoredRows:
    """The summary's rows: from the snapshot when it is current, else the versions table (else a
    retired ``micro_clusters``; no rows when nothing was clustered)."""
    snap = load_snapshot(lake)
    if snap is not None:
        return StoredRows(lake, snap.parts, digest=snap.digest, snapshot_files=snap.files)
    name = summary_table(lake)
    if name is None:
        return StoredRows(lake, [])
    if name == RETIRED:
        return StoredRows(lake, [lake.read(RETIRED)], retired=True)
    return StoredRows(lake, _by_revision(lake.read(VERSIONS)))


def read_micro_clusters(lake: Lake, columns: list[str] | None = None) -> pa.Table:
    """``micro_clusters`` (those ``columns``): one row per micro-cluster, in micro_id order."""
    return read_rows(lake).current(columns)


def run_column(value: str, n: int) -> pa.Array:
    """(n,) string column of one value (a run id), without a Python string per row."""
    return pa.DictionaryArray.from_arrays(pa.array(np.zeros(n, np.int32)), pa.array([value], pa.string())) \
        .cast(pa.string())


#: the commit metadata key that names the segment size the versions table was written with
SEGMENT_ROWS = "curation.segment_rows"


def with_revision(rows: pa.Table, revision: int, segment_rows: int) -> pa.Table:
    """``rows`` (``micro_cluster_versions``' columns but ``revision`` and ``segment``) as the rows
    of revision ``revision``, in segments of ``segment_rows`` micro ids."""
    ids = rows.column("micro_id").to_numpy()
    return rows.append_column("revision", pa.array(np.full(rows.num_rows, revision, np.int64))) \
        .append_column("segment", pa.array((ids // segment_rows).astype(np.int32))) \
        .select(MICRO_CLUSTER_VERSIONS.names)


def stored_per_segment(lake: Lake, segment_rows: int) -> np.ndarray | None:
    """(K,) rows the versions table holds per segment, superseded ones included, from its Delta log;
    None when it is not stored in segments of ``segment_rows`` (a rebuild or an earlier layout:
    the next write is a full one)."""
    t = lake.delta(VERSIONS)
    if t is None or t.metadata().partition_columns != ["segment"] \
            or summary_metadata(lake).get(SEGMENT_ROWS) != str(segment_rows):
        return None
    try:
        actions = pa.table(t.get_add_actions(flatten=True))
        seg = actions.column("partition.segment").to_numpy(zero_copy_only=False)
        n = actions.column("num_records").to_numpy(zero_copy_only=False)
        if len(n) and (pc.is_null(actions.column("num_records")).to_numpy(zero_copy_only=False).any()):
            raise ValueError("a file without its row count")
    except Exception:  # noqa: BLE001 — a file without statistics: count the partition column itself
        seg = lake.read(VERSIONS, columns=["segment"]).column("segment").to_numpy()
        n = np.ones(len(seg), np.int64)
    seg = np.asarray(seg, np.int64)
    return np.bincount(seg, weights=np.asarray(n, np.float64), minlength=int(seg.max()) + 1 if len(seg) else 0
                       ).astype(np.int64)


def stored_after(stored: np.ndarray, appended: np.ndarray, m: int, segment_rows: int) -> np.ndarray:
    """(K,) rows per segment once the rows of micro ids ``appended`` are appended to the ``stored``
    ones, for a summary of ``m`` micro-clusters."""
    out = np.zeros(max(len(stored), -(-m // segment_rows)), np.int64)
    out[: len(stored)] = stored
    return out + np.bincount(np.asarray(appended, np.int64) // segment_rows, minlength=len(out))


def segments_to_compact(stored: np.ndarray, m: int, segment_rows: int, share: float) -> list[int]:
    """The segments to rewrite after a write left ``stored[j]`` rows in segment j of a summary of
    ``m`` micro-clusters: the one with the most superseded rows, when they reach ``share / 2`` of
    its micro-clusters, then the next ones while the superseded rows exceed ``share`` of ``m``."""
    k = max(len(stored), -(-m // segment_rows))
    live = np.clip(m - np.arange(k) * segment_rows, 0, segment_rows)
    sup = np.zeros(k, np.int64)
    sup[: len(stored)] = stored
    sup -= live
    total = int(sup.sum())
    out: list[int] = []
    for j in np.argsort(-sup, kind="stable"):
        if sup[j] <= 0 or (total <= share * m and (out or sup[j] < share / 2 * max(int(live[j]), 1))):
            break
        out.append(int(j))
        total -= int(sup[j])
    return sorted(out)


def segment_ids(m: int, segment_rows: int, segments: list[int]) -> np.ndarray:
    """The micro ids of ``segments`` in a summary of ``m`` micro-clusters, in order."""
    return np.concatenate([np.arange(j * segment_rows, min((j + 1) * segment_rows, m)) for j in segments]
                          or [np.zeros(0, np.int64)]).astype(np.int64)


def write_versions(lake: Lake, rows: pa.Table, *, full: bool, revision: int, segment_rows: int, description: str,
                   metadata: dict[str, str] | None = None, compact: list[int] | None = None) -> int:
    """Write ``rows`` (``micro_cluster_versions``' columns but ``revision`` and ``segment``) as
    revision ``revision``: appended, or (``full``) replacing every row, or (``compact``) replacing
    the rows of those segments (``rows`` then holds every micro-cluster of them); returns the
    Delta version. After a full write a retired ``micro_clusters`` is dropped: its rows live on here."""
    meta = {**(metadata or {}), SEGMENT_ROWS: str(segment_rows)}
    mode, predicate = ("overwrite", None) if full else ("append", None)
    if compact:
        mode, predicate = "overwrite", f"segment IN ({', '.join(str(int(j)) for j in compact)})"
    version = lake.write(VERSIONS, with_revision(rows, revision, segment_rows), mode=mode, predicate=predicate,
                         description=description, metadata=meta)
    if full and lake.has_table(RETIRED):
        log.info("the summary now lives in %s and %s: dropping the retired %s", VERSIONS, NOVELTY, RETIRED)
        lake.drop(RETIRED)
    return version


def write_novelty(lake: Lake, novelty: np.ndarray, run_id: str, description: str) -> int:
    """Replace ``micro_novelty`` with ``novelty`` ((M,), NaN: none) computed by ``run_id``."""
    m = len(novelty)
    return lake.write(NOVELTY, pa.table({
        "micro_id": pa.array(np.arange(m, dtype=np.int64)),
        "novelty": pa.array(novelty, pa.float64(), from_pandas=True),
        "run_id": run_column(run_id, m),
    }), mode="overwrite", description=description)
