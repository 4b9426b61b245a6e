"""Selection from the clustering summary's counts: SPEC §6 without reading every state.

Algorithm 1's random draws depend only on the clusters' sizes and labeled members
(:func:`curation.select.algorithm.plan`), and which states they give only on the members of the
clusters drawn from (:func:`~curation.select.algorithm.resolve`). So when the summary's counts are
current, a selection reads

- ``micro_clusters`` (:mod:`curation.cluster.store`): each micro-cluster's cluster, states and
  states of the fixed test split;
- the labeled states per micro-cluster: ``micro_clusters.n_labeled`` when it counts the labels as
  they are now (its writer recorded the version of ``labels`` it counted,
  :func:`curation.cluster.stage.labels_counted`), less the labeled states of the test split; else
  ``labels`` joined with ``assignments``;
- the members of the drawn clusters: ``assignments`` rows of their micro-clusters and those states'
  rows of ``trajectory_states``;

and gives the same picks as the scan of every tagged state (``tests/select/test_select_counts.py``).
:func:`counts_pool` returns None, and the caller scans, when the counts cannot be trusted: no
summary, a summary without ``n_test`` counts (written before it kept them), a test share other than 0 or the default, a
date whose states the clustering has not placed as they are now, labels without a ``log_id``;
:func:`picks_from_counts` returns None when the drawn clusters' members disagree with the counts.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation.cluster.unique import unique_ints
from curation.lake import Lake
from curation.select.algorithm import Plan, SelectConfig, plan, resolve
from curation.splits import DEFAULT_TEST_SHARE, test_split_mask

log = logging.getLogger(__name__)

#: columns of the picked states (those of the scan's ``tagged_states`` read)
PICK_COLUMNS = ["state_id", "log_id", "timestamp_us", "date", "vehicle_id", "cluster_id", "is_singleton", "novelty"]


@dataclass
class CountsPool:
    """The selectable states, as counts per cluster (clusters in id order)."""

    cluster_id: np.ndarray   # (K,) clusters with a selectable state
    size: np.ndarray         # (K,) selectable states (the test split left out)
    n_labeled: np.ndarray    # (K,) labeled selectable states
    micro: pa.Table          # micro_id, cluster_id, novelty
    labels: pa.Array         # distinct labeled state ids
    test_share: float
    states: int              # every state of the lake
    test_states: int         # of them, in the test split

    def per_cluster(self) -> pa.Table:
        return pa.table({"cluster_id": self.cluster_id, "size": self.size, "n_labeled": self.n_labeled})


def counts_pool(lake: Lake, test_share: float) -> CountsPool | None:
    """The per-cluster counts of the selectable states, or None when they cannot be trusted (module doc)."""
    from curation.cluster.stage import inventory, labels_counted
    from curation.cluster.store import read_micro_clusters, summary_table

    name = summary_table(lake)
    if test_share not in (0.0, DEFAULT_TEST_SHARE) or name is None:
        return None
    mc_table = lake.delta(name)
    if mc_table is None or "n_test" not in mc_table.schema().to_arrow().names:
        return None
    states = inventory(lake, "trajectory_states")
    if not states or states != inventory(lake, "assignments"):
        return None
    counted = labels_counted(lake)        # before reading labels: a later write makes it stale, never wrong
    mc = read_micro_clusters(lake, ["micro_id", "cluster_id", "weight", "n_test", "novelty", "n_labeled"])
    if mc.column("n_test").null_count:
        return None
    n_states = sum(n for _, n in states.values())
    if int(pc.sum(mc.column("weight")).as_py() or 0) != n_states:
        return None
    lab = lake.read("labels", columns=["state_id", "log_id"])
    if lab.column("log_id").null_count:
        return None
    mid = mc.column("micro_id").to_numpy()
    lut = np.full(int(mid.max()) + 1 if len(mid) else 0, -1, np.int64)
    lut[mid] = np.arange(len(mid))
    per_micro_lab = np.zeros(len(mid), np.int64)
    if lab.num_rows:
        keep = ~test_split_mask(lab.column("log_id"), test_share) if test_share > 0 else np.ones(lab.num_rows, bool)
        if counted and mc.column("n_labeled").null_count == 0:
            # the summary counts every labeled state: less those of the test split (none, as a rule)
            per_micro_lab = mc.column("n_labeled").to_numpy().astype(np.int64)
            if not keep.all():
                per_micro_lab = per_micro_lab - _labeled_per_row(lake, lab.column("state_id").filter(pa.array(~keep)),
                                                                 lut, len(mid))
        else:
            per_micro_lab = _labeled_per_row(lake, lab.column("state_id").filter(pa.array(keep)), lut, len(mid))
    sel = mc.column("weight").to_numpy() - (mc.column("n_test").to_numpy() if test_share > 0 else 0)
    uniq, inv = unique_ints(mc.column("cluster_id").to_numpy(), return_inverse=True)
    size = np.bincount(inv.ravel(), weights=sel, minlength=len(uniq)).astype(np.int64)
    n_lab = np.bincount(inv.ravel(), weights=per_micro_lab, minlength=len(uniq)).astype(np.int64)
    keep_c = size > 0
    return CountsPool(uniq[keep_c], size[keep_c], n_lab[keep_c], mc.select(["micro_id", "cluster_id", "novelty"]),
                      pc.unique(lab.column("state_id").combine_chunks()), test_share, n_states, n_states - int(size.sum()))


def _labeled_per_row(lake: Lake, state_ids: pa.ChunkedArray | pa.Array, lut: np.ndarray, m: int) -> np.ndarray:
    """(m,) of ``state_ids``, how many lie in each row of ``micro_clusters`` (``lut``: micro_id ->
    row), from ``assignments``: a scan of the lake's states."""
    got = lake.read("assignments", columns=["micro_id"], filters=pc.field("state_id").isin(state_ids))
    hit = got.column("micro_id").to_numpy()
    return np.bincount(lut[hit[hit < len(lut)]], minlength=m).astype(np.int64)


def picks_from_counts(lake: Lake, pool: CountsPool, cfg: SelectConfig) -> tuple[pa.Table, np.ndarray, Plan] | None:
    """(the picked states (columns :data:`PICK_COLUMNS`) in selection order, their reasons, the plan),
    or None when the drawn clusters' members disagree with the counts."""
    p = plan(pool.size, pool.n_labeled, cfg)
    drawn = p.clusters()
    members = _members(lake, pool, pool.cluster_id[drawn])
    cid = members.column("cluster_id").to_numpy()
    g = np.searchsorted(pool.cluster_id, cid)
    labeled = np.asarray(pc.is_in(members.column("state_id"), value_set=pool.labels).to_numpy(zero_copy_only=False),
                         bool)
    size = np.bincount(g, minlength=len(pool.cluster_id))
    n_lab = np.bincount(g, weights=labeled, minlength=len(pool.cluster_id))
    if not (np.array_equal(size[drawn], pool.size[drawn]) and np.array_equal(n_lab[drawn], pool.n_labeled[drawn])):
        log.warning("select: the members of the drawn clusters disagree with the clustering summary's counts; "
                    "reading every state instead")
        return None
    start = np.zeros(len(pool.cluster_id), np.int64)
    end = np.zeros(len(pool.cluster_id), np.int64)
    bounds = np.r_[0, np.cumsum(size[drawn])]
    start[drawn], end[drawn] = bounds[:-1], bounds[1:]
    pos, why = resolve(p, start, end, ~labeled)
    picked = members.take(pa.array(pos, pa.int64()))
    single = pa.array(pool.size[g[pos]] == 1)
    picked = picked.append_column("is_singleton", single)
    return picked.select(PICK_COLUMNS), why, p


def _members(lake: Lake, pool: CountsPool, clusters: np.ndarray) -> pa.Table:
    """The selectable states of ``clusters`` (columns :data:`PICK_COLUMNS` but is_singleton), sorted
    by (cluster_id, state_id): the canonical order of :func:`curation.select.algorithm.canonical_order`."""
    if len(clusters) == 0:
        return _MEMBERS.empty_table()
    mc = pool.micro
    inside = pc.is_in(mc.column("cluster_id"), value_set=pa.array(clusters, pa.int64()))
    micro = mc.filter(inside)
    got = _members_duckdb(lake, micro.column("micro_id"))
    a, st = got if got is not None else _members_arrow(lake, micro.column("micro_id"))
    j = a.join(st, "state_id", join_type="inner").join(micro, "micro_id", join_type="inner")
    if pool.test_share > 0 and j.num_rows:
        j = j.filter(pa.array(~test_split_mask(j.column("log_id"), pool.test_share)))
    j = j.take(pc.sort_indices(j, sort_keys=[("cluster_id", "ascending"), ("state_id", "ascending")]))
    return j.select(_MEMBERS.names).cast(_MEMBERS)


def _members_duckdb(lake: Lake, micro_ids: pa.ChunkedArray) -> tuple[pa.Table, pa.Table] | None:
    """((state_id, date, micro_id) of the states in ``micro_ids``, (state_id, log_id, timestamp_us,
    vehicle_id) of those states): DuckDB's scans of the tables' files
    (``sql/select/drawn_*.sql``), twice as fast as deltalake's pyarrow datasets on a 12M-state lake
    (docs/benchmarks/streaming.md). None when a table's files cannot be listed with their dates."""
    import duckdb

    from curation import sqlfiles

    afiles = lake.partition_files("assignments", "date")
    sfiles = lake.partition_files("trajectory_states", "date")
    if afiles is None or sfiles is None:
        return None
    con = duckdb.connect(":memory:")
    try:
        lake.register(con)
        con.register("drawn", pa.table({"micro_id": micro_ids}))
        con.register("files", afiles)
        con.execute("SET VARIABLE files = ?", [afiles.column("file").to_pylist() or [""]])
        a = con.sql(sqlfiles.load("select/drawn_assignments")).to_arrow_table() if afiles.num_rows else None
        if a is None or a.num_rows == 0:
            return _DRAWN.empty_table(), _STATES.empty_table()
        sfiles = sfiles.filter(pc.is_in(sfiles.column("value"), value_set=pc.unique(a.column("date"))))
        if sfiles.num_rows == 0:
            return a.cast(_DRAWN), _STATES.empty_table()
        con.register("members", a.select(["state_id"]))
        con.execute("SET VARIABLE files = ?", [sfiles.column("file").to_pylist()])
        st = con.sql(sqlfiles.load("select/drawn_states")).to_arrow_table()
        return a.cast(_DRAWN), st.cast(_STATES)
    finally:
        con.close()


def _members_arrow(lake: Lake, micro_ids: pa.ChunkedArray) -> tuple[pa.Table, pa.Table]:
    """:func:`_members_duckdb`'s tables, read through deltalake's pyarrow datasets."""
    a = lake.read("assignments", columns=["state_id", "date", "micro_id"], filters=pc.field("micro_id").isin(micro_ids))
    dates = pc.unique(a.column("date"))
    st = lake.read("trajectory_states", columns=["state_id", "log_id", "timestamp_us", "vehicle_id"],
                   filters=pc.field("date").isin(dates) & pc.field("state_id").isin(a.column("state_id")))
    return a.cast(_DRAWN), st.cast(_STATES)


_DRAWN = pa.schema([("state_id", pa.string()), ("date", pa.date32()), ("micro_id", pa.int64())])
_STATES = pa.schema([("state_id", pa.string()), ("log_id", pa.string()), ("timestamp_us", pa.int64()),
                     ("vehicle_id", pa.string())])
_MEMBERS = pa.schema([("state_id", pa.string()), ("log_id", pa.string()), ("timestamp_us", pa.int64()),
                      ("date", pa.date32()), ("vehicle_id", pa.string()), ("cluster_id", pa.int64()),
                      ("novelty", pa.float64())])
