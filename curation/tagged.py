"""Every trajectory-state with its tags: the one way stages and reports read tags.

Tags (SPEC §5, §7) are a property of the lake's clustering, not of a state's row, so they are not
stored in ``trajectory_states``: the clustering stage keeps, per state, its micro-cluster
(``assignments``), per micro-cluster its cluster, novelty and typicality (``micro_clusters``:
:mod:`curation.cluster.store`), and per cluster its size and labeled members (``clusters``). A
night appends the new states' assignments and the micro-clusters it changed, and rewrites novelty
and clusters; history is never rewritten. Readers go through
:func:`tagged_states` (Python) or the ``tagged_states`` view (``curation sql``).

Tag columns: ``cluster_id``, ``cluster_size``, ``is_singleton``, ``is_novel`` (its cluster has no
labeled member, SPEC §5), ``novelty``, ``typicality``, ``micro_id``, ``cluster_exact`` and
``tag_run_id`` (the clustering run the tags are from). They are NULL for states the clustering has
not placed yet.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation.lake import Lake
from curation.tables import TRAJECTORY_STATES

TAG_COLUMNS = ("cluster_id", "cluster_size", "is_singleton", "is_novel", "novelty", "typicality", "micro_id",
               "cluster_exact", "tag_run_id")
_TYPES = {"cluster_id": pa.int64(), "cluster_size": pa.int64(), "is_singleton": pa.bool_(), "is_novel": pa.bool_(),
          "novelty": pa.float64(), "typicality": pa.float64(), "micro_id": pa.int64(), "cluster_exact": pa.bool_(),
          "tag_run_id": pa.string()}


def micro_tags(lake: Lake) -> pa.Table:
    """One row per micro-cluster with the tags its states get (columns of :data:`TAG_COLUMNS`)."""
    from curation.cluster.store import read_rows

    rows = read_rows(lake)
    mc = rows.current(["micro_id", "cluster_id", "typicality"])
    novelty, tag_runs = rows.novelty(runs=True)
    cl = lake.read("clusters", columns=["cluster_id", "active", "size", "n_labeled", "exact"])
    cl = cl.filter(cl.column("active"))
    cid = mc.column("cluster_id").to_numpy()
    ids = cl.column("cluster_id").to_numpy()
    order = np.argsort(ids)
    pos = order[np.searchsorted(ids, cid, sorter=order)] if len(ids) else np.zeros(len(cid), np.int64)
    size = cl.column("size").to_numpy()[pos] if len(ids) else np.zeros(0, np.int64)
    n_lab = np.asarray(pc.fill_null(cl.column("n_labeled"), 0).to_numpy(), np.int64)[pos] if len(ids) else size
    exact = np.asarray(cl.column("exact").to_numpy(zero_copy_only=False), bool)[pos] if len(ids) else size > 0
    return pa.table({
        "micro_id": mc.column("micro_id"), "cluster_id": mc.column("cluster_id"),
        "cluster_size": pa.array(size, pa.int64()), "is_singleton": pa.array(size == 1),
        "is_novel": pa.array(n_lab == 0), "novelty": pa.array(novelty, pa.float64(), from_pandas=True),
        "typicality": mc.column("typicality"), "cluster_exact": pa.array(exact),
        "tag_run_id": pa.array(tag_runs, pa.string()),
    })


def micro_ids(state_ids: pa.ChunkedArray | pa.Array, assignments: pa.Table) -> np.ndarray:
    """(n,) the micro-cluster of each state in ``state_ids`` (-1 where it has no assignment), from
    ``assignments`` (state_id, micro_id; one row per state). A hash join in DuckDB, on every core:
    about 3× faster than Arrow's single-threaded ``index_in`` on 12M states."""
    import duckdb

    n = len(state_ids)
    out = np.full(n, -1, np.int64)
    if n == 0 or assignments.num_rows == 0:
        return out
    st = pa.table({"state_id": state_ids, "rn": pa.array(np.arange(n, dtype=np.int64))})
    asg = assignments.select(["state_id", "micro_id"])
    con = duckdb.connect(":memory:")
    try:
        con.register("st", st)
        con.register("asg", asg)
        got = con.sql("SELECT st.rn, asg.micro_id FROM st JOIN asg USING (state_id)").to_arrow_table()
    finally:
        con.close()
    rn = got.column("rn").to_numpy()
    if len(rn) and np.bincount(rn, minlength=n).max() > 1:   # a state assigned twice: its first row counts
        pos = pc.index_in(state_ids, value_set=asg.column("state_id").combine_chunks())
        hit = np.asarray(pc.fill_null(pos, -1).to_numpy(zero_copy_only=False), np.int64)
        out[hit >= 0] = asg.column("micro_id").to_numpy()[hit[hit >= 0]]
        return out
    out[rn] = got.column("micro_id").to_numpy()
    return out


def tagged_states(lake: Lake | str, columns: Sequence[str] | None = None, filters: Any = None) -> pa.Table:
    """The trajectory-states with their tag columns (all columns, or ``columns``, which may name
    state columns and tag columns). ``filters`` is a pyarrow expression over the state columns
    (e.g. a date filter)."""
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    wanted = list(columns) if columns is not None else [*TRAJECTORY_STATES.names, *TAG_COLUMNS]
    unknown = [c for c in wanted if c not in TRAJECTORY_STATES.names and c not in TAG_COLUMNS]
    if unknown:
        raise KeyError(f"unknown column(s) {unknown}: state columns are {TRAJECTORY_STATES.names}, "
                       f"tag columns {list(TAG_COLUMNS)}")
    state_cols = [c for c in wanted if c in TRAJECTORY_STATES.names]
    tag_cols = [c for c in wanted if c in TAG_COLUMNS]
    states = lake.read("trajectory_states", columns=list(dict.fromkeys(["state_id", "date", *state_cols])), filters=filters)
    if not tag_cols:
        return states.select(wanted)
    n = states.num_rows
    micro = np.full(n, -1, np.int64)
    if n and lake.has_table("assignments"):
        flt = pc.field("date").isin(pc.unique(states.column("date"))) if filters is not None else None
        micro = micro_ids(states.column("state_id"),
                          lake.read("assignments", columns=["state_id", "micro_id"], filters=flt))
    tags = micro_tags(lake) if (micro >= 0).any() else None
    out = states
    valid = micro >= 0
    if tags is not None:
        lut = np.full(max(int(pc.max(tags.column("micro_id")).as_py() or 0) + 1, int(micro.max()) + 1), -1, np.int64)
        lut[tags.column("micro_id").to_numpy()] = np.arange(tags.num_rows)
        row = np.where(valid, lut[np.maximum(micro, 0)], -1)
        valid = row >= 0
    for c in tag_cols:
        if tags is None or not valid.any():
            arr = pa.nulls(n, _TYPES[c])
        else:
            arr = tags.column(c).combine_chunks().take(pa.array(np.where(valid, row, 0)))
            arr = pc.if_else(pa.array(valid), arr, pa.scalar(None, _TYPES[c]))
        out = out.append_column(c, arr.cast(_TYPES[c]))
    return out.select(wanted)
