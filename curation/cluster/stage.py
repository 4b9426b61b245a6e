"""Stage 2: ``curation cluster`` — keep the lake's clustering summary up to date and cluster it.

A run reads only the states it has not placed yet (the night's new partitions):

1. **absorb**: each new state joins the nearest micro-cluster of the summary (``micro_clusters``)
   or starts a new one (:func:`curation.cluster.summary.absorb`); the summary is exact (one
   micro-cluster per distinct state vector) until the lake outgrows the exact budget, then it is
   coarsened once to micro-clusters of radius ``resolution · τ``;
2. **cluster**: average linkage cut at τ over the micro-clusters
   (:func:`curation.cluster.summary.cluster_summary`), exact for the exact summary; a night on
   the approximate summary continues from the previous clusters instead, linking only its new
   micro-clusters with them (:func:`curation.cluster.summary.cluster_summary_incremental`);
3. **ids and tags**: cluster ids stay stable (:func:`curation.cluster.ids.assign_stable_ids`,
   weighted by states); novelty and typicality are computed per micro-cluster;
4. **commit**: the micro-clusters the night changed or created are appended to
   ``micro_cluster_versions`` (a rebuild, a coarsening or a compaction rewrites it;
   :mod:`curation.cluster.store`), ``micro_novelty`` and ``clusters`` are rewritten (their size
   follows the diversity of driving, not the lake), the new states' rows are appended to
   ``assignments`` (state → micro-cluster), one row goes to ``runs``. ``trajectory_states`` is never rewritten: every
   state's tags are the join ``curation.tagged.tagged_states`` / the ``tagged_states`` view.

A rebuild (first run, ``full=True``, another τ or distance weights, a date rebuilt or removed by
``curation states``, an interrupted run) replays every date through step 1, one date at a time, so
memory stays bounded by one date plus the summary.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import time
from dataclasses import asdict, dataclass, field
from functools import partial
from collections.abc import Callable
from typing import Any, TypeVar

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation.cluster.config import RUN_ONLY, StreamConfig
from curation.cluster.distance import DIM, N_SPREAD, DistanceWeights, state_vectors
from curation.cluster.ids import assign_stable_ids
from curation.cluster.novelty import micro_novelty
from curation.cluster.snapshot import Part, publish_snapshot, stage_snapshot
from curation.cluster.store import (StoredRows, read_micro_clusters, read_rows, run_column, summary_metadata,
                                    segment_ids, segments_to_compact, stored_after, stored_per_segment, summary_table,
                                    with_revision, write_novelty, write_versions)
from curation.cluster.index import (Background, CentroidIndex, build_in_background, indexes, load_index, save_index,
                                    summary_digest)
from curation.cluster.unique import unique_ints
from curation.cluster.summary import (MacroReport, Summary, absorb_within_budget, cluster_summary,
                                      cluster_summary_incremental, summary_typicality)
from curation.errors import ConfigError, LakeError
from curation.failpoints import failpoint
from curation.lake import Lake, new_run_id, record_run
from curation.progress import ProgressFn
from curation.runtime import release_arrow_memory
from curation.splits import DEFAULT_TEST_SHARE, test_split_mask
from curation.tables import ASSIGNMENTS, CLUSTERS, MICRO_CLUSTER_VERSIONS

log = logging.getLogger(__name__)
T = TypeVar("T")

_READ = ["state_id", "date", "states_run_id", "log_id", "fut_xy", "v", "a", "h"]
_EPOCH = dt.date(1970, 1, 1)


@dataclass
class ClusterSummary:
    """The outcome of one ``cluster`` run (what its ``runs`` row holds)."""

    run_id: str
    lake: str
    mode: str  # 'incremental' | 'rebuild' | 'nothing_new'
    reason: str
    counts: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"run_id": self.run_id, "lake": self.lake, "mode": self.mode, "reason": self.reason,
                "counts": self.counts, "timings": {k: round(v, 4) for k, v in self.timings.items()}}


def fut_array(col: pa.ChunkedArray | pa.Array, n: int, steps: int = 12) -> np.ndarray:
    """(n, steps, 2) float64 view of a list<list<double>> column such as ``fut_xy``."""
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    return np.asarray(arr.flatten().flatten(), dtype=np.float64).reshape(n, steps, 2)


# ---- what is new ---------------------------------------------------------------------------------
def inventory(lake: Lake, name: str) -> dict[dt.date, tuple[str, int]]:
    """Per date of table ``name``: (the states runs that built its rows, joined; rows). From the Delta
    log's per-file statistics when every file has them and holds one states run (no data file is
    read), else from a scan of the two columns."""
    t = lake.delta(name)
    if t is None:
        return {}
    got = _inventory_from_stats(t)
    return got if got is not None else _inventory_scan(t)


def _inventory_from_stats(t: Any) -> dict[dt.date, tuple[str, int]] | None:
    """:func:`inventory` from the files' row counts and states_run_id statistics (min, max, NULLs);
    None when a file lacks them or mixes runs."""
    need = ["partition.date", "num_records", "null_count.states_run_id", "min.states_run_id", "max.states_run_id"]
    try:
        actions = pa.table(t.get_add_actions(flatten=True))
    except Exception:  # noqa: BLE001 - statistics are an optimisation: the scan answers instead
        return None
    if not set(need) <= set(actions.column_names):
        return None
    runs: dict[dt.date, set[str]] = {}
    rows: dict[dt.date, int] = {}
    for day, n, nulls, lo, hi in zip(*(actions.column(c).to_pylist() for c in need), strict=True):
        if day is None or n is None or nulls is None:
            return None
        if n == 0:
            continue
        got = {""} if nulls else set()
        if nulls < n:
            if lo is None or lo != hi:
                return None
            got.add(lo)
        runs.setdefault(day, set()).update(got)
        rows[day] = rows.get(day, 0) + int(n)
    return {d: (",".join(sorted(runs[d])), rows[d]) for d in runs}


def _inventory_scan(t: Any) -> dict[dt.date, tuple[str, int]]:
    con = duckdb.connect(":memory:")
    try:
        con.register("t", t.to_pyarrow_dataset())
        rows = con.sql("SELECT date, string_agg(DISTINCT coalesce(states_run_id, ''), ',' ORDER BY "
                       "coalesce(states_run_id, '')) AS runs, count(*) AS n FROM t GROUP BY date").fetchall()
    finally:
        con.close()
    return {d: (r, int(n)) for d, r, n in rows}


def read_states(lake: Lake, dates: list[dt.date], weights: DistanceWeights) -> tuple[pa.Table, np.ndarray, np.ndarray]:
    """The states of ``dates`` in state_id order: (state_id / date / states_run_id / test table — test:
    the state's log is in the fixed test split at its default share, ``curation.splits`` —, days
    since 1970 (n,) int32, state vectors (n, 27))."""
    t = lake.read("trajectory_states", columns=_READ, filters=pc.field("date").isin(pa.array(dates, pa.date32())))
    t = t.take(pc.sort_indices(t.column("state_id")))
    n = t.num_rows
    z = state_vectors(fut_array(t.column("fut_xy"), n), t.column("v").to_numpy(zero_copy_only=False),
                      t.column("a").to_numpy(zero_copy_only=False), t.column("h").to_numpy(zero_copy_only=False),
                      weights)
    bad = ~np.isfinite(z).all(axis=1)
    if bad.any():
        sid = t.column("state_id")[int(np.flatnonzero(bad)[0])].as_py()
        raise LakeError(f"{int(bad.sum())} trajectory-states have non-finite values (first: {sid}); the states "
                        "stage never writes such rows — rebuild the date with `curation states`",
                        lake=str(lake.root), table="trajectory_states")
    days = np.asarray(t.column("date").combine_chunks().cast(pa.int32()), np.int32)
    test = pa.array(test_split_mask(t.column("log_id"), DEFAULT_TEST_SHARE)) if n else pa.array([], pa.bool_())
    return t.select(["state_id", "date", "states_run_id"]).append_column("test", test), days, z


# ---- the summary as a table -----------------------------------------------------------------------
@dataclass
class Persisted:
    """The summary and what each micro-cluster carries between runs."""

    summary: Summary
    cluster_id: np.ndarray   # (M,) previous cluster id, -1 for new micro-clusters
    typicality: np.ndarray   # (M,) NaN where not computed yet
    created_run: np.ndarray  # (M,) object
    n_test: np.ndarray       # (M,) states of the fixed test split (default share)
    n_labeled: np.ndarray | None = None  # (M,) labeled states, as the summary's last writer counted them
    updated_run: np.ndarray | None = None  # (M,) object: the run that last changed each row


#: key of the summary rows' commit metadata: the version of ``labels`` their ``n_labeled`` counts
LABELS_COUNTED = "curation.labels_version"


def labels_version(lake: Lake) -> str:
    """The version of ``labels``' last write, as :data:`LABELS_COUNTED` records it ("none": no
    table; a vacuum's commits do not count)."""
    last = lake.last_write("labels")
    return "none" if last is None else str(last[0])


def labels_counted(lake: Lake) -> bool:
    """Whether ``micro_clusters.n_labeled`` counts the labels as they are now: its writer recorded
    the version of ``labels`` it counted, and ``labels`` is still at that version."""
    return summary_metadata(lake).get(LABELS_COUNTED) == labels_version(lake)


def load_summary(lake: Lake, radius: float, rows: StoredRows | None = None, reserve: int = 0) -> Persisted:
    """The summary and what its micro-clusters carry, from the stored rows (``rows``, else read:
    :func:`curation.cluster.store.read_rows`). ``reserve``: rows of room after the sums for the
    micro-clusters a night adds (:func:`~curation.cluster.summary.absorb` fills them in place
    instead of copying the sums into larger arrays). Every column is copied, never a view: a view
    would keep a memory-mapped snapshot (1.2 GB at 2.6M micro-clusters) mapped and resident."""
    r = read_rows(lake) if rows is None else rows
    m = r.m
    days = {c: r.array(c, np.int32, 0) for c in ("first_date", "last_date")}
    s = Summary(radius, r.array("weight", np.float64), r.matrix("linear", DIM, reserve),
                r.matrix("square", N_SPREAD, reserve), r.array("radius_max", np.float64, 0.0), days["first_date"],
                days["last_date"], r.strings("representative_state_id"), room=reserve > 0)
    kept = all("n_test" in p.column_names and p.column("n_test").null_count == 0 for p in r.parts)
    n_test = r.array("n_test", np.int64) if kept else test_states_per_micro(lake, m)
    out = Persisted(s, r.array("cluster_id", np.int64), r.array("typicality", np.float64, np.nan),
                    r.objects("created_run", few=True), n_test, r.array("n_labeled", np.int64, 0),
                    r.objects("updated_run", few=True))
    # the read's scratch (decoding) goes back: Arrow's own pool keeps freed pages otherwise, about
    # as much again as the summary (2 GB at 2.7M micro-clusters); on the system allocator (the
    # command's, curation.runtime) it is free memory of the heap already
    release_arrow_memory()
    return out


def test_states_per_micro(lake: Lake, m: int) -> np.ndarray:
    """(M,) states of the fixed test split per micro-cluster, from the states' logs and
    ``assignments``: for a summary written before ``micro_clusters`` kept the count (read once, then kept)."""
    log.info("micro_clusters has no n_test column yet: counting the test split's states once")
    st = lake.read("trajectory_states", columns=["state_id", "log_id"])
    test_ids = st.column("state_id").filter(pa.array(test_split_mask(st.column("log_id"), DEFAULT_TEST_SHARE)))
    del st
    mid = lake.read("assignments", columns=["micro_id"], filters=pc.field("state_id").isin(test_ids)
                    ).column("micro_id").to_numpy()
    return np.bincount(mid[mid < m], minlength=m).astype(np.int64)


def _list_column(a: np.ndarray) -> pa.ListArray:
    m, w = a.shape
    return pa.ListArray.from_arrays(pa.array(np.arange(0, m * w + 1, w, dtype=np.int32)),
                                    pa.array(np.ascontiguousarray(a).reshape(-1)))


def _dates(days: np.ndarray) -> pa.Array:
    return pa.array(days.astype(np.int32)).cast(pa.date32())


# ---- tags per micro-cluster ------------------------------------------------------------------------
def labeled_per_micro(lake: Lake, m: int, pending: pa.Table | None = None,
                      remap: np.ndarray | None = None) -> np.ndarray:
    """(M,) labeled states per micro-cluster: ``labels`` joined with ``assignments`` (their micro ids
    mapped through ``remap`` when the run coarsened the summary) and with the run's ``pending``
    assignments, not committed yet."""
    labels = lake.read("labels", columns=["state_id"]).column("state_id").combine_chunks().unique()
    out = np.zeros(m, np.int64)
    if len(labels) == 0:
        return out
    got = lake.read("assignments", columns=["micro_id"], filters=pc.field("state_id").isin(labels))
    ids = got.column("micro_id").to_numpy()
    if remap is not None:
        ids = remap[ids]
    if pending is not None and pending.num_rows:
        hit = pending.filter(pc.is_in(pending.column("state_id"), labels))
        ids = np.concatenate([ids, hit.column("micro_id").to_numpy()])
    return np.bincount(ids[ids < m], minlength=m).astype(np.int64)


# ---- the run --------------------------------------------------------------------------------------
def _last_cluster_run(lake: Lake) -> dict[str, Any] | None:
    runs = lake.read("runs", columns=["command", "status", "finished_at", "params", "counts"])
    rows = [r for r in runs.to_pylist() if r["command"] == "cluster" and r["status"] == "success"]
    if not rows:
        return None
    last = max(rows, key=lambda r: r["finished_at"])
    return {"params": json.loads(last["params"] or "{}"), "counts": json.loads(last["counts"] or "{}")}


def _plan(lake: Lake, cfg: StreamConfig, weights: DistanceWeights, full: bool
          ) -> tuple[str, str, list[dt.date], dict[str, Any] | None, StoredRows | None]:
    """(mode, reason, dates to absorb, previous run, the stored summary rows an incremental run
    starts from) — mode 'incremental', 'rebuild' or 'nothing_new'."""
    states = inventory(lake, "trajectory_states")
    placed = inventory(lake, "assignments")
    last = _last_cluster_run(lake)
    all_dates = sorted(states)
    if full:
        return "rebuild", "requested (--full)", all_dates, last, None
    if last is None or not placed or "summary_radius" not in last["params"]:
        return "rebuild", "no previous clustering summary", all_dates, last, None
    p = last["params"]
    if p.get("tau") != cfg.tau or p.get("weights") != asdict(weights):
        return "rebuild", "tau or distance weights changed since the last run", all_dates, last, None
    if any(p.get("config", {}).get(k) != v for k, v in cfg.to_dict().items() if k not in RUN_ONLY):
        return "rebuild", "summary settings changed since the last run", all_dates, last, None
    changed = [d for d in placed if d not in states or states[d] != placed[d]]
    if changed:
        return "rebuild", f"{len(changed)} date(s) were rebuilt or removed since the last run", all_dates, last, None
    n_placed = sum(n for _, n in placed.values())
    rows = read_rows(lake)      # read once: checked here, loaded by the run
    in_summary = int(rows.array("weight", np.int64, 0).sum())
    if not n_placed == in_summary == int(last["counts"].get("states", -1)):
        return "rebuild", "the summary does not match the assignments (an interrupted run)", all_dates, last, None
    new = [d for d in all_dates if d not in placed]
    if not new:
        return "nothing_new", "every state is already in the summary", [], last, None
    return "incremental", f"{len(new)} new date(s) absorbed into the summary", new, last, rows


def run_cluster(
    lake: Lake | str,
    *,
    tau: float | None = None,
    weights: DistanceWeights | None = None,
    full: bool = False,
    config: StreamConfig | None = None,
    progress: ProgressFn | None = None,
    run_id: str | None = None,
    backend: str = "local",
) -> ClusterSummary:
    """Bring the clustering summary up to date with the lake's states and cluster it (module doc).

    ``backend='ray'`` runs the absorption and the average linkage's components as Ray tasks
    (same result)."""
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    cfg = _with_tau(config or StreamConfig(), tau)
    weights = weights or DistanceWeights()
    run_id = run_id or new_run_id()
    started = dt.datetime.now(dt.UTC)
    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    if not lake.has_table("trajectory_states"):
        raise LakeError(f"no trajectory_states table in {lake.root}: run `curation states` first",
                        lake=str(lake.root), table="trajectory_states")
    t0 = time.perf_counter()
    mode, reason, dates, last, rows = _plan(lake, cfg, weights, full)
    timings["plan_s"] = time.perf_counter() - t0
    params: dict[str, Any] = {"tau": cfg.tau, "weights": asdict(weights), "config": cfg.to_dict(), "backend": backend}
    if mode == "nothing_new":
        assert last is not None
        params["summary_radius"] = last["params"]["summary_radius"]
        summary = ClusterSummary(run_id, str(lake.root), mode, reason, last["counts"], timings)
        timings["total_s"] = time.perf_counter() - t_all
        _record(lake, run_id, started, params, summary)
        return summary

    # 1. absorb the new dates (a rebuild: every date, one at a time, from an empty summary)
    taken = [rows] if rows is not None else None
    del rows
    ab = _absorb_dates(lake, mode, dates, last, cfg, weights, backend, progress, timings, taken)
    s = ab.summary
    # 2. average linkage cut at tau
    t0 = time.perf_counter()
    labels, macro = _link(ab, mode, cfg, backend)
    timings["cluster_s"] = time.perf_counter() - t0
    # the summary's digest, and (the local backend) its index saved for the next run, meanwhile
    saving = Background(partial(_save_index, lake, ab, backend == "local"), "save-index")
    # 3. stable ids, tags per micro-cluster
    t0 = time.perf_counter()
    tags = _tags(lake, ab, mode, labels, timings)
    timings["tags_s"] = time.perf_counter() - t0
    # 4. commit: summary, clusters, then the states' assignments
    t0 = time.perf_counter()
    _commit(lake, ab, tags, mode, macro.exact, run_id, cfg, weights, saving, timings)
    release_arrow_memory()
    timings["write_s"] = time.perf_counter() - t0

    counts = _counts(ab, tags, macro, mode, cfg)
    timings |= {f"linkage_{k}_s": v for k, v in macro.seconds.items()}
    timings["total_s"] = time.perf_counter() - t_all
    params["summary_radius"] = s.radius
    summary = ClusterSummary(run_id, str(lake.root), mode, reason, counts, timings)
    _record(lake, run_id, started, params, summary)
    log.info("cluster run %s (%s): %d states in %d micro-clusters, %d clusters (%s)", run_id, mode, s.states,
             s.m, counts["clusters"], counts["resolution"])
    return summary


def _with_tau(cfg: StreamConfig, tau: float | None) -> StreamConfig:
    """``cfg`` with ``tau`` (validated) when given."""
    if tau is None:
        return cfg
    if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not np.isfinite(tau) or tau <= 0:
        raise ConfigError(f"tau must be a positive number, got {tau!r}")
    return StreamConfig(**{**cfg.to_dict(), "tau": float(tau)})


@dataclass
class _Absorbed:
    """Step 1's outcome: the updated summary and what the later steps need from before it."""

    summary: Summary
    prev: Persisted                  # what the micro-clusters carried (remapped if coarsened)
    m_before: int                    # micro-clusters before this run (0 for a rebuild)
    pending: pa.Table                # the new states' assignments: state_id, date, states_run_id, test, micro_id
    counts: dict[str, int]
    history_remap: np.ndarray | None  # old micro id -> new, when this run coarsened the summary
    old_clusters: pa.Table           # the clusters table before this run
    old_prev_ids: pa.Table | None    # a rebuild: state_id -> the cluster id before it
    index: Background[CentroidIndex] | None = None  # the index over ``summary``, being built
    labels_counted: str | None = None  # the version of ``labels`` the loaded summary's n_labeled counts
    stored: _Stored | None = None    # how the loaded summary was stored (None: a rebuild)


@dataclass
class _Stored:
    """How the summary a run loaded was stored (:class:`curation.cluster.store.StoredRows`, less its rows)."""

    retired: bool                    # in a retired ``micro_clusters``
    revision: int                    # the highest revision (-1: none)
    snapshot_files: list[Part] | None   # the snapshot's files, when the rows came from it


def _absorb_dates(lake: Lake, mode: str, dates: list[dt.date], last: dict[str, Any] | None, cfg: StreamConfig,
                  weights: DistanceWeights, backend: str, progress: ProgressFn | None,
                  timings: dict[str, float], stored_rows: list[StoredRows] | None = None) -> _Absorbed:
    """Step 1: read the dates' states and absorb them into the summary (a rebuild: from an empty
    summary, one date at a time, so memory stays one date plus the summary). ``stored_rows``: the
    plan's stored rows, taken out of the list (the caller keeps no reference to them): they map the
    snapshot's files, whose pages (1.4 GB at 2.6M micro-clusters) count in the process's RSS until
    the last reference goes, so they go as soon as the summary is loaded, before the absorption."""
    t0 = time.perf_counter()
    old_prev_ids: pa.Table | None
    counted: str | None = None
    stored: _Stored | None = None
    if mode == "rebuild":
        prev = Persisted(Summary.empty(0.0), np.zeros(0, np.int64), np.zeros(0), np.zeros(0, object),
                         np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, object))
        old_prev_ids = _previous_ids_by_state(lake)
        # no state was ever placed (e.g. the first run died before its assignments): nothing to keep
        old_clusters = lake.read("clusters") if lake.has_table("clusters") and old_prev_ids.num_rows \
            else CLUSTERS.empty_table()
    else:
        assert last is not None
        radius = float(last["params"]["summary_radius"])
        # an approximate summary gains at most one micro-cluster per new state: room for them
        reserve = sum(n for d, (_, n) in inventory(lake, "trajectory_states").items() if d in set(dates)) \
            if radius > 0 and mode == "incremental" else 0
        counted = summary_metadata(lake).get(LABELS_COUNTED)
        rows = stored_rows.pop() if stored_rows else read_rows(lake)
        stored = _Stored(rows.retired, rows.revision, rows.snapshot_files)
        # the snapshot names its sums' digest: their saved index is read while the summary loads
        digest = rows.digest
        saved = Background(lambda: load_index(lake, digest), "load-index") \
            if digest is not None and mode == "incremental" and backend == "local" else None
        prev = load_summary(lake, radius, rows, reserve=reserve)
        del rows
        old_clusters = lake.read("clusters")
        old_prev_ids = None
    timings["load_s"] = time.perf_counter() - t0
    s = prev.summary
    index = _saved_index(lake, s, timings, saved) if mode == "incremental" and backend == "local" else None
    # the run holds the summary in ``s`` alone: the loaded copy is freed as soon as it is absorbed into
    prev = Persisted(Summary.empty(s.radius), prev.cluster_id, prev.typicality, prev.created_run, prev.n_test,
                     prev.n_labeled, prev.updated_run)
    m_before = s.m
    placed: list[pa.Table] = []      # per date: state_id, date, states_run_id
    micro: list[np.ndarray] = []     # per date: micro-cluster of each state
    absorbed = {"states": 0, "absorbed": 0, "rejected_by_cap": 0, "new_micro_clusters": 0}
    history_remap: np.ndarray | None = None
    leaf: np.ndarray | None = None
    t_read = t_absorb = 0.0
    batches = [dates] if mode == "incremental" else [[d] for d in dates]
    for b, batch in enumerate(batches):
        t1 = time.perf_counter()
        ids_t, days, z = read_states(lake, batch, weights)
        t_read += time.perf_counter() - t1
        t1 = time.perf_counter()
        m_prev = len(prev.cluster_id)
        s_old = s
        if index is not None:     # the loaded tree's leaf order: the order the night's tree is built in
            leaf = index.rows
        s, mic, rep, remap = absorb_within_budget(s, z, days, ids_t.column("state_id").combine_chunks(),
                                                  cfg, backend, index=index)
        index = None
        for k in absorbed:
            absorbed[k] += getattr(rep, k)
        if remap is not None:     # coarsened: earlier states of this run and the persisted columns follow
            micro = [remap[x] for x in micro]
            prev = _remap_persisted(prev, s_old, remap, s.m)
            if mode == "incremental":
                history_remap = remap[:m_prev]
        placed.append(ids_t)
        micro.append(mic)
        t_absorb += time.perf_counter() - t1
        del z
        if progress is not None:
            progress(b + 1, len(batches), "absorb")
    timings["read_s"], timings["absorb_s"] = t_read, t_absorb
    new_assign = pa.concat_tables(placed) if placed else ASSIGNMENTS.empty_table().select(
        ["state_id", "date", "states_run_id"]).append_column("test", pa.array([], pa.bool_()))
    new_micro = np.concatenate(micro) if micro else np.zeros(0, np.int64)
    pending = new_assign.append_column("micro_id", pa.array(new_micro, pa.int64()))
    # the index over the summary after the night, for typicality and the next night: built while
    # the linkage runs, its points in memory in the loaded tree's leaf order, the new micro-clusters
    # after them (near the new tree's leaf order: searches twice as fast as in the summary's order;
    # the next night's load puts them in its exact leaf order)
    order = np.concatenate([leaf, np.arange(m_before, s.m)]) \
        if leaf is not None and len(leaf) == m_before and s.m >= m_before and history_remap is None else None
    building = build_in_background(s.linear, s.weight, order=order) if s.m else None
    return _Absorbed(s, prev, m_before, pending, absorbed, history_remap, old_clusters, old_prev_ids, building,
                     counted, stored)


def _saved_index(lake: Lake, s: Summary, timings: dict[str, float],
                 saved: Background[CentroidIndex | None] | None = None) -> CentroidIndex | None:
    """The index the previous night saved, if it indexes ``s`` (curation.cluster.index): ``saved``,
    the one being read for the digest the summary's snapshot names, else the one of ``s``'s digest."""
    t0 = time.perf_counter()
    if saved is not None:
        index = saved.result()
        if index is not None and not indexes(index, s):
            log.warning("the saved centroid index does not match the summary's snapshot: building it")
            index = None
    else:
        index = load_index(lake, summary_digest(s.linear, s.weight)) if s.m else None
    timings["index_load_s"] = time.perf_counter() - t0
    log.info("centroid index: %s", "the saved one" if index is not None else "built (none saved for this summary)")
    return index


def _save_index(lake: Lake, ab: _Absorbed, save: bool) -> tuple[str, float]:
    """(the digest of the summary's sums, seconds spent saving): with ``save``, the night's index
    is saved for the next night under that digest; a failure is logged (it costs a build)."""
    digest = summary_digest(ab.summary.linear, ab.summary.weight)
    t0 = time.perf_counter()
    if save and ab.index is not None:
        try:
            save_index(lake, ab.index.result(), digest)
        except Exception as exc:  # noqa: BLE001 — the index is a cache
            log.warning("the centroid index could not be saved (%s): the next night builds it", exc)
    return digest, time.perf_counter() - t0


def _previous_cluster_of(ab: _Absorbed) -> np.ndarray:
    """(M,) each micro-cluster's cluster id before this run, -1 for new ones."""
    prev_ids = np.full(ab.summary.m, -1, np.int64)
    prev_ids[: len(ab.prev.cluster_id)] = ab.prev.cluster_id
    return prev_ids


def _link(ab: _Absorbed, mode: str, cfg: StreamConfig, backend: str) -> tuple[np.ndarray, MacroReport]:
    """Step 2: average linkage cut at tau — over the whole summary, or (an approximate summary,
    night by night) continuing from the previous clusters."""
    s = ab.summary
    prev_ids = _previous_cluster_of(ab)
    if cfg.linkage == "incremental" and mode == "incremental" and ab.history_remap is None and s.radius > 0 \
            and (prev_ids[: ab.m_before] >= 0).all():
        fresh = np.bincount(ab.pending.column("micro_id").to_numpy(), minlength=s.m)   # tonight's states
        return cluster_summary_incremental(s, prev_ids, cfg.tau, max_pairs=cfg.max_pairs,
                                           blob_min_states=cfg.blob_min_states, reopen_share=cfg.reopen_share,
                                           fresh=fresh, backend=backend)
    return cluster_summary(s, cfg.tau, max_pairs=cfg.max_pairs, backend=backend)


@dataclass
class _Tags:
    """Step 3's outcome, per micro-cluster."""

    cluster_of: np.ndarray
    n_labeled: np.ndarray
    novelty: np.ndarray
    typicality: np.ndarray
    counts: dict[str, int]
    labels_counted: str              # the version of ``labels`` that n_labeled counts


def _tags(lake: Lake, ab: _Absorbed, mode: str, labels: np.ndarray, timings: dict[str, float]) -> _Tags:
    """Step 3: stable cluster ids, labeled states, novelty and typicality per micro-cluster (their
    seconds in ``timings``: ``tags_ids_s``, ``tags_labeled_s``, ``tags_novelty_s``,
    ``tags_index_wait_s`` — the night's index, built beside the linkage — and ``tags_typicality_s``)."""
    s, prev = ab.summary, ab.prev
    t0 = time.perf_counter()
    max_old = int(pc.max(ab.old_clusters.column("cluster_id")).as_py()) if ab.old_clusters.num_rows else -1
    if ab.old_prev_ids is not None:      # a rebuild: carry ids over state by state
        cluster_of = _stable_ids_by_state(ab.old_prev_ids, ab.pending, labels, max_old + 1)
    else:
        cluster_of = assign_stable_ids(_previous_cluster_of(ab), labels, next_id=max_old + 1, weights=s.weight)
    t1 = time.perf_counter()
    n_labeled, counted = _labeled(lake, ab, mode)
    t2 = time.perf_counter()
    novelty, tag_counts = micro_novelty(s.linear, s.weight, cluster_of, n_labeled)
    t3 = time.perf_counter()
    typ = np.full(s.m, np.nan)
    typ[: len(prev.typicality)] = prev.typicality
    # typicality is estimated when a micro-cluster is created (a rebuild or coarsening: for all)
    redo = np.arange(ab.m_before, s.m) if mode == "incremental" and ab.history_remap is None else np.arange(s.m)
    index = ab.index.result() if ab.index is not None else None
    t4 = time.perf_counter()
    typ[redo] = summary_typicality(s, rows=redo, index=index)
    t5 = time.perf_counter()
    timings |= {"tags_ids_s": t1 - t0, "tags_labeled_s": t2 - t1, "tags_novelty_s": t3 - t2,
                "tags_index_wait_s": t4 - t3, "tags_typicality_s": t5 - t4}
    return _Tags(cluster_of, n_labeled, novelty, typ, tag_counts, counted)


def _labeled(lake: Lake, ab: _Absorbed, mode: str) -> tuple[np.ndarray, str]:
    """((M,) labeled states per micro-cluster after the run, the version of ``labels`` counted).
    An incremental run whose summary already counts the labels as they are now
    (:func:`labels_counted`) adds the night's labeled states to its counts; else ``labels`` is
    joined with ``assignments``, a scan of the lake's states."""
    version = labels_version(lake)       # before reading labels: a later write makes it stale, never wrong
    m = ab.summary.m
    if mode != "incremental":
        return _labeled_in(lake, ab.pending, m), version
    prev = ab.prev.n_labeled
    if ab.history_remap is None and prev is not None and ab.labels_counted == version:
        out = _labeled_in(lake, ab.pending, m)
        out[: len(prev)] += prev
        return out, version
    return labeled_per_micro(lake, m, ab.pending, ab.history_remap), version


def _commit(lake: Lake, ab: _Absorbed, tags: _Tags, mode: str, exact: bool, run_id: str, cfg: StreamConfig,
            weights: DistanceWeights, saving: Background[tuple[str, float]], timings: dict[str, float]) -> None:
    """Step 4: write the summary's rows — the night's changed and new ones appended to
    ``micro_cluster_versions``, or every row (a rebuild, a coarsening:
    :mod:`curation.cluster.store`) — then ``micro_novelty`` and ``clusters``, then append (or,
    after a rebuild or a coarsening, rewrite) ``assignments``; last, compact the segments of the
    versions table that :func:`~curation.cluster.store.segments_to_compact` names (the same rows,
    so a run stopped before it leaves a complete summary). The rows' snapshot files are written
    meanwhile and published last, under the digest ``saving`` gives (:mod:`curation.cluster.snapshot`)."""
    s, prev, st = ab.summary, ab.prev, ab.stored
    now = dt.datetime.now(dt.UTC)
    changed = _changed_rows(ab, tags)
    per_segment = None if mode == "rebuild" or st is None else stored_per_segment(lake, cfg.compact_segment)
    # a local lake whose snapshot was lost or went stale gets it back whole
    full = mode == "rebuild" or ab.history_remap is not None or st is None or st.retired or per_segment is None \
        or (lake.local and st.snapshot_files is None)
    rows = partial(summary_rows, s, prev, run_id, changed=changed, cluster_of=tags.cluster_of, n_labeled=tags.n_labeled,
                   n_test=_test_states(ab), typicality=tags.typicality)
    micro = rows(rows=None if full else np.flatnonzero(changed))
    revision = 0 if st is None else st.revision + 1
    write = partial(write_versions, lake, revision=revision, segment_rows=cfg.compact_segment,
                    description=f"clustering summary ({run_id})", metadata={LABELS_COUNTED: tags.labels_counted})
    staging = Background(partial(_timed, stage_snapshot, lake, with_revision(micro, revision, cfg.compact_segment)),
                         "stage-snapshot")
    # the clusters table is computed while the summary's commit is written (the commits keep their order)
    clustering = Background(partial(cluster_table, s, tags.cluster_of, tags.n_labeled, exact, ab.old_clusters, run_id,
                                    now, weights), "clusters-table")
    version = write(micro, full=full)
    del micro               # held by the staging thread until it is written
    written = s.m if full else int(changed.sum())
    write_novelty(lake, tags.novelty, run_id, f"novelty ({run_id})")
    lake.write("clusters", clustering.result(), mode="overwrite", description=f"clusters ({run_id})")
    failpoint("cluster.summary_committed")
    _write_assignments(lake, ab, mode, run_id)
    staged, timings["snapshot_save_s"] = staging.result()
    files = [staged]
    if not full:
        assert per_segment is not None
        after = stored_after(per_segment, np.flatnonzero(changed), s.m, cfg.compact_segment)
        compact = segments_to_compact(after, s.m, cfg.compact_segment, cfg.compact_share)
        if compact:
            t0 = time.perf_counter()
            micro = rows(rows=segment_ids(s.m, cfg.compact_segment, compact))
            written += micro.num_rows
            compacting = Background(partial(stage_snapshot, lake, with_revision(micro, revision, cfg.compact_segment),
                                            True), "stage-snapshot")
            version = write(micro, full=False, compact=compact)
            files.append(compacting.result())
            timings["compact_s"] = time.perf_counter() - t0
        timings["segments_compacted"] = float(len(compact))
    timings["summary_rows_written"] = float(written)
    t0 = time.perf_counter()
    digest, timings["index_save_s"] = saving.result()
    timings["index_save_wait_s"] = time.perf_counter() - t0
    publish_snapshot(lake, files, version, digest, None if full or st is None else st.snapshot_files)
    ab.index = None


def _write_assignments(lake: Lake, ab: _Absorbed, mode: str, run_id: str) -> None:
    """Append the run's states to ``assignments`` (a rebuild or a coarsening rewrites it)."""
    rows_a = ab.pending.append_column("run_id", run_column(run_id, ab.pending.num_rows)).select(
        ASSIGNMENTS.names).cast(ASSIGNMENTS)
    if mode == "rebuild" or ab.history_remap is not None:
        if ab.history_remap is not None:   # the summary was coarsened: earlier states move to their new micro-clusters
            rows_a = pa.concat_tables([_history_remapped(lake, ab.history_remap).select(ASSIGNMENTS.names)
                                       .cast(ASSIGNMENTS), rows_a])
        lake.write("assignments", rows_a, mode="overwrite", description=f"assignments ({run_id})")
    elif rows_a.num_rows:
        lake.write("assignments", rows_a, mode="append", description=f"assignments ({run_id})")


def _changed_rows(ab: _Absorbed, tags: _Tags) -> np.ndarray:
    """(M,) bool: the micro-clusters whose stored row this run changes: those that absorbed
    a state (sums, weight, radius, dates, test states), changed cluster or labeled count, and
    the new ones."""
    m0 = len(ab.prev.cluster_id)
    touched = np.zeros(ab.summary.m, bool)
    touched[m0:] = True
    mid = ab.pending.column("micro_id").to_numpy() if ab.pending.num_rows else np.zeros(0, np.int64)
    touched[mid] = True
    touched[:m0] |= tags.cluster_of[:m0] != ab.prev.cluster_id
    if ab.prev.n_labeled is not None and len(ab.prev.n_labeled) == m0:
        touched[:m0] |= tags.n_labeled[:m0] != ab.prev.n_labeled
    else:
        touched[:m0] = True
    old_typ = ab.prev.typicality
    touched[:m0] |= ~((tags.typicality[:m0] == old_typ) | (np.isnan(tags.typicality[:m0]) & np.isnan(old_typ)))
    return touched


def _timed(fn: Callable[..., T], *args: Any) -> tuple[T, float]:
    t0 = time.perf_counter()
    return fn(*args), time.perf_counter() - t0


def _test_states(ab: _Absorbed) -> np.ndarray:
    """(M,) states of the fixed test split per micro-cluster after the run."""
    out = np.zeros(ab.summary.m, np.int64)
    out[: len(ab.prev.n_test)] = ab.prev.n_test
    p = ab.pending
    if p.num_rows:
        mid = p.column("micro_id").to_numpy()[np.asarray(p.column("test").to_numpy(zero_copy_only=False), bool)]
        out += np.bincount(mid, minlength=ab.summary.m)
    return out


def _counts(ab: _Absorbed, tags: _Tags, macro: MacroReport, mode: str, cfg: StreamConfig) -> dict[str, Any]:
    """What the run's ``runs`` row counts."""
    s = ab.summary
    sizes = np.bincount(unique_ints(tags.cluster_of, return_inverse=True)[1], weights=s.weight)
    return {
        "states": s.states, "new_states": int(ab.pending.num_rows), "micro_clusters": s.m,
        "new_micro_clusters": s.m - ab.m_before if mode == "incremental" else s.m,
        "clusters": int(len(sizes)), "singletons": int((sizes < 1.5).sum()),
        "largest_cluster": int(round(float(sizes.max()))) if len(sizes) else 0,
        "exact": bool(macro.exact), "summary_radius": s.radius,
        "resolution": "exact" if macro.exact else (
            f"micro-clusters of radius {s.radius:.3g} (= {s.radius / cfg.tau:.3g} tau)"
            + (f", grouped to {macro.macro_radius:.3g} for this run" if macro.macro_radius else "")
            + (f"; incremental linkage: {macro.blobs:,} clusters as blobs, {macro.macro_points - macro.blobs:,} "
               f"other points, {macro.reopened:,} clusters re-opened" if macro.linkage == "incremental" else "")),
        "absorb": ab.counts, "linkage": {k: v for k, v in macro.to_dict().items() if k != "seconds"},
        **tags.counts,
    }


# ---- helpers of the run ------------------------------------------------------------------------
def _remap_persisted(prev: Persisted, old: Summary, remap: np.ndarray, m: int) -> Persisted:
    """What the micro-clusters carried, after ``coarsen``: a coarse micro-cluster takes the previous
    cluster id of its heaviest earlier member and the creating run of its first."""
    k = len(prev.cluster_id)
    cid = np.full(m, -1, np.int64)
    created = np.full(m, None, object)
    if k:
        g = remap[:k]
        by = np.lexsort((-old.weight[:k], g))
        heads = by[np.r_[0, np.flatnonzero(np.diff(g[by])) + 1]]
        cid[g[heads]] = prev.cluster_id[heads]
        first = np.full(m, k, np.int64)
        np.minimum.at(first, g, np.arange(k))
        has = first < k
        created[has] = prev.created_run[first[has]]
    n_test = np.bincount(remap[:k], weights=prev.n_test, minlength=m).astype(np.int64) if k else np.zeros(m, np.int64)
    return Persisted(prev.summary, cid, np.full(m, np.nan), created, n_test, None, np.full(m, None, object))


def _previous_ids_by_state(lake: Lake) -> pa.Table:
    """state_id -> cluster id of the lake's current clustering (before a rebuild replaces it)."""
    if not (lake.has_table("assignments") and summary_table(lake) is not None):
        return pa.table({"state_id": pa.array([], pa.string()), "prev_id": pa.array([], pa.int64())})
    a = lake.read("assignments", columns=["state_id", "micro_id"])
    mc = read_micro_clusters(lake, ["micro_id", "cluster_id"])
    lut = np.full(int(pc.max(mc.column("micro_id")).as_py() or 0) + 1 if mc.num_rows else 1, -1, np.int64)
    lut[mc.column("micro_id").to_numpy()] = mc.column("cluster_id").to_numpy()
    mid = a.column("micro_id").to_numpy()
    ok = mid < len(lut)
    prev = np.where(ok, lut[np.minimum(mid, len(lut) - 1)], -1)
    return pa.table({"state_id": a.column("state_id"), "prev_id": pa.array(prev, pa.int64())})


def _stable_ids_by_state(prev: pa.Table, pending: pa.Table, labels: np.ndarray, next_id: int) -> np.ndarray:
    """(M,) stable cluster id of each micro-cluster of a rebuilt summary, matching states to the
    clusters they were in before the rebuild."""
    j = pending.select(["state_id", "micro_id"]).join(prev, "state_id", join_type="left outer")
    mid = j.column("micro_id").to_numpy()
    prev_ids = np.asarray(pc.fill_null(j.column("prev_id"), -1).to_numpy(), np.int64)
    order = np.argsort(mid, kind="stable")       # elements in micro-cluster order: first-seen order kept
    ids = assign_stable_ids(prev_ids[order], labels[mid[order]], next_id=next_id)
    out = np.full(len(labels), -1, np.int64)
    out[mid[order]] = ids
    return out


def _labeled_in(lake: Lake, pending: pa.Table, m: int) -> np.ndarray:
    labels = lake.read("labels", columns=["state_id"]).column("state_id").combine_chunks().unique()
    hit = pending.filter(pc.is_in(pending.column("state_id"), labels))
    return np.bincount(hit.column("micro_id").to_numpy(), minlength=m).astype(np.int64)


def _history_remapped(lake: Lake, remap: np.ndarray) -> pa.Table:
    a = lake.read("assignments")
    mid = a.column("micro_id").to_numpy()
    return a.set_column(a.schema.get_field_index("micro_id"), "micro_id", pa.array(remap[mid], pa.int64()))


def summary_rows(s: Summary, prev: Persisted, run_id: str, *, rows: np.ndarray | None, changed: np.ndarray,
                 cluster_of: np.ndarray, n_labeled: np.ndarray, n_test: np.ndarray, typicality: np.ndarray) -> pa.Table:
    """The stored rows (``micro_cluster_versions``' columns but ``revision``) of micro-clusters
    ``rows`` (None: all) of summary ``s`` with the (M,) columns given; ``prev`` is what they
    carried before the run. ``changed``: (M,) bool, the rows the run changed. A new row was
    created by ``run_id``, a changed one is updated by it, an unchanged one (a full write) keeps
    the run that last changed it."""
    ids = np.arange(s.m) if rows is None else rows
    sel: slice | np.ndarray = slice(None) if rows is None else rows
    k = len(prev.created_run)
    old = ids[ids < k]                       # ids are in order: the earlier micro-clusters first
    created = np.full(len(ids), run_id, object)
    created[: len(old)] = prev.created_run[old]
    updated = np.full(len(ids), run_id, object)
    if prev.updated_run is not None and len(prev.updated_run) == k:
        kept = np.flatnonzero(~changed[old])   # the first len(old) entries of ids are ``old``
        updated[kept] = prev.updated_run[old[kept]]
        updated[kept[prev.updated_run[old[kept]] == None]] = run_id  # noqa: E711 — elementwise over objects
    return pa.table({
        "micro_id": pa.array(ids.astype(np.int64)),
        "cluster_id": pa.array(cluster_of[sel], pa.int64()),
        "weight": pa.array(np.rint(s.weight[sel]).astype(np.int64)),
        "linear": _list_column(s.linear[sel]),
        "square": _list_column(s.square[sel]),
        "radius_max": pa.array(s.rmax[sel], pa.float64()),
        "n_labeled": pa.array(n_labeled[sel], pa.int64()),
        "n_test": pa.array(n_test[sel], pa.int64()),
        "typicality": pa.array(typicality[sel], pa.float64(), from_pandas=True),
        "representative_state_id": s.representative if rows is None else s.representative.take(pa.array(rows)),
        "first_date": _dates(s.first_day[sel]),
        "last_date": _dates(s.last_day[sel]),
        "created_run": pa.array(created, pa.string()),
        "updated_run": pa.array(updated, pa.string()),
    }).cast(pa.schema([f for f in MICRO_CLUSTER_VERSIONS if f.name not in ("revision", "segment")]))


def cluster_table(s: Summary, cluster_of: np.ndarray, n_labeled: np.ndarray, exact: bool, previous: pa.Table,
                  run_id: str, now: dt.datetime, weights: DistanceWeights) -> pa.Table:
    """One row per cluster ever seen: the active ones from the summary, the vanished ones kept
    inactive. Centroids are exact (sums of the members' vectors); ``mean_radius`` is the weighted
    mean d of the micro-clusters' centroids to the cluster's (exact for the exact summary); the
    representative is the representative state of the micro-cluster nearest the centroid."""
    from curation.cluster.kernels import d_to_group_nb, group_nearest_and_days_nb

    uniq, lab = unique_ints(cluster_of, return_inverse=True)
    lab = lab.ravel()
    k = len(uniq)
    cnt = np.bincount(lab, weights=s.weight, minlength=k)
    cen = np.empty((k, DIM))
    for j in range(DIM):
        cen[:, j] = np.bincount(lab, weights=s.linear[:, j], minlength=k) / cnt
    lab = lab.astype(np.int64)
    d = np.empty(s.m)
    d_to_group_nb(np.ascontiguousarray(s.linear, np.float64), np.asarray(s.weight, np.float64), lab, cen, d)
    radius = np.bincount(lab, weights=d * s.weight, minlength=k) / cnt
    first_of = np.full(k, -1, np.int64)          # per cluster, the micro-cluster nearest its centroid
    d_min = np.full(k, np.iinfo(np.int32).max, np.int64)
    d_max = np.full(k, np.iinfo(np.int32).min, np.int64)
    group_nearest_and_days_nb(lab, d, s.first_day.astype(np.int64), s.last_day.astype(np.int64), first_of, d_min,
                              d_max)
    prev = {r["cluster_id"]: r for r in previous.select(["cluster_id", "first_seen_run", "first_seen_at"]).to_pylist()}
    fut = cen[:, :24]
    inner = pa.ListArray.from_arrays(pa.array(np.arange(0, 24 * k + 1, 2, dtype=np.int32)), pa.array(fut.reshape(-1)))
    fut_col = pa.ListArray.from_arrays(pa.array(np.arange(0, 12 * k + 1, 12, dtype=np.int32)), inner)
    ids = uniq.tolist()
    active = pa.table({
        "cluster_id": pa.array(uniq, pa.int64()),
        "active": pa.array(np.ones(k, bool)),
        "size": pa.array(np.rint(cnt).astype(np.int64)),
        "n_labeled": pa.array(np.bincount(lab, weights=n_labeled.astype(float), minlength=k).astype(np.int64)),
        "is_singleton": pa.array(cnt < 1.5),
        "exact": pa.array(np.full(k, bool(exact))),
        "representative_state_id": s.representative.take(pa.array(first_of)),
        "centroid_fut_xy": fut_col,
        "centroid_v": pa.array(cen[:, 25] / weights.k_v if weights.k_v else np.full(k, np.nan)),
        "centroid_a": pa.array(cen[:, 24] / weights.k_a if weights.k_a else np.full(k, np.nan)),
        "centroid_h": pa.array(cen[:, 26] / weights.k_h if weights.k_h else np.full(k, np.nan)),
        "mean_radius": pa.array(radius),
        "first_seen_run": pa.array([prev[c]["first_seen_run"] if c in prev else run_id for c in ids], pa.string()),
        "first_seen_at": pa.array([prev[c]["first_seen_at"] if c in prev else now for c in ids],
                                  pa.timestamp("us", tz="UTC")),
        "last_seen_run": pa.array([run_id] * k, pa.string()),
        "last_seen_at": pa.array([now] * k, pa.timestamp("us", tz="UTC")),
        "first_date": _dates(d_min),
        "last_date": _dates(d_max),
    })
    if previous.num_rows:
        gone = previous.filter(pc.invert(pc.is_in(previous.column("cluster_id"), pa.array(uniq, pa.int64()))))
        gone = gone.set_column(gone.schema.get_field_index("active"), "active", pa.array(np.zeros(gone.num_rows, bool)))
        active = pa.concat_tables([active.cast(CLUSTERS.remove_metadata()), gone.cast(CLUSTERS.remove_metadata())])
    return active


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        return round(float(obj), 6)
    return obj


def _record(lake: Lake, run_id: str, started: dt.datetime, params: dict[str, Any], s: ClusterSummary) -> None:
    record_run(lake, run_id, "cluster", "success", started, params=params | {"mode": s.mode, "reason": s.reason},
               counts=_jsonable(s.counts), timings=s.timings)
