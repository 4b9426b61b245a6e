"""Stage 2: cluster every trajectory-state of the lake and write ``clusters`` and the cluster tags.

``run_cluster`` is what ``curation cluster`` calls. By default it is incremental: states that have
no ``cluster_id`` yet (new partitions) are added to the previous clustering, and only the
τ-components they touch are re-clustered (``cluster_incremental``). ``full=True`` rebuilds from
scratch. Either way, cluster ids are stable: a cluster that persists keeps its id
(``assign_stable_ids``), and ``clusters`` records when each was first and last seen.

A full rebuild is forced when the previous clustering cannot be extended: a different τ or
distance weights, or states that disappeared since (a date rebuilt by ``curation states``).
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation.cluster.distance import DistanceWeights, norm_of_diff, state_vectors
from curation.cluster.engine import ClusterConfig
from curation.cluster.incremental import ClusterState, assign_stable_ids, cluster_incremental
from curation.errors import ConfigError, LakeError
from curation.failpoints import failpoint
from curation.lake import Lake, new_run_id, record_run
from curation.progress import ProgressFn
from curation.tables import CLUSTERS

log = logging.getLogger(__name__)

_READ = ["state_id", "date", "fut_xy", "v", "a", "h", "cluster_id", "cluster_exact", "cluster_component"]


@dataclass
class ClusterSummary:
    run_id: str
    lake: str
    mode: str  # 'full' | 'incremental' | 'nothing_new'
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


def _last_cluster_params(lake: Lake) -> dict[str, Any] | None:
    runs = lake.read("runs", columns=["command", "status", "finished_at", "params", "counts"])
    rows = [r for r in runs.to_pylist() if r["command"] == "cluster" and r["status"] == "success"]
    if not rows:
        return None
    last = max(rows, key=lambda r: r["finished_at"])
    return {"params": json.loads(last["params"] or "{}"), "counts": json.loads(last["counts"] or "{}")}


def run_cluster(
    lake: Lake | str,
    *,
    tau: float | None = None,
    weights: DistanceWeights | None = None,
    full: bool = False,
    config: ClusterConfig | None = None,
    progress: ProgressFn | None = None,
    run_id: str | None = None,
    backend: str = "local",
) -> ClusterSummary:
    """Cluster the lake's trajectory-states; one commit to ``trajectory_states`` (the tags), one to
    ``clusters``, one row in ``runs``. ``backend='ray'`` runs the shards as Ray tasks (same result)."""
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    cfg = config or ClusterConfig()
    tau = float(cfg.tau if tau is None else tau)
    if not np.isfinite(tau) or tau <= 0:
        raise ConfigError(f"tau must be a positive number, got {tau!r}")
    weights = weights or DistanceWeights()
    run_id = run_id or new_run_id()
    started = dt.datetime.now(dt.UTC)
    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    if not lake.has_table("trajectory_states"):
        raise LakeError(f"no trajectory_states table in {lake.root}: run `curation states` first",
                        lake=str(lake.root), table="trajectory_states")

    t0 = time.perf_counter()
    table = lake.read("trajectory_states")
    n = table.num_rows
    order = np.asarray(pc.sort_indices(table.column("state_id")))  # deterministic processing order
    z_all = state_vectors(fut_array(table.column("fut_xy"), n), table.column("v").to_numpy(),
                          table.column("a").to_numpy(), table.column("h").to_numpy(), weights)
    z = z_all[order]
    prev_id = _int_or(table.column("cluster_id"), -1)[order]
    timings["read_s"] = time.perf_counter() - t0

    params = {"tau": tau, "weights": asdict(weights), "config": asdict(cfg), "backend": backend}
    last = _last_cluster_params(lake)
    clusters_prev = lake.read("clusters") if lake.has_table("clusters") else CLUSTERS.empty_table()
    max_table = int(pc.max(clusters_prev.column("cluster_id")).as_py()) if clusters_prev.num_rows else -1
    next_id = max(max_table, int(prev_id.max()) if n else -1) + 1  # never reuse an id, even of a run that died
    has_prev = prev_id >= 0
    active_ids = clusters_prev.filter(clusters_prev.column("active")).column("cluster_id").to_numpy()
    consistent = np.array_equal(np.unique(active_ids), np.unique(prev_id[has_prev]))
    mode, reason = "incremental", "new states added to the previous clustering"
    if full:
        mode, reason = "full", "requested (--full)"
    elif last is None or not has_prev.any():
        mode, reason = "full", "no previous clustering"
    elif last["params"].get("tau") != tau or last["params"].get("weights") != asdict(weights):
        mode, reason = "full", "tau or distance weights changed since the last clustering"
    elif int(has_prev.sum()) != int(last["counts"].get("states", -1)):
        mode, reason = "full", "states were removed or rebuilt since the last clustering"
    elif not consistent:
        mode, reason = "full", "the clusters table does not match the states' cluster ids (an interrupted run)"
    elif has_prev.all():
        mode, reason = "nothing_new", "every state is already clustered"

    counts: dict[str, Any] = {"states": n, "new_states": int((~has_prev).sum())}
    t0 = time.perf_counter()
    if mode == "nothing_new":
        summary = ClusterSummary(run_id, str(lake.root), mode, reason, counts | _cluster_counts(prev_id), timings)
        timings["total_s"] = time.perf_counter() - t_all
        _record(lake, run_id, started, params, summary, "success")
        return summary
    if mode == "full":
        st = ClusterState.from_scratch(z, tau, cfg, progress, backend=backend)
        ids = assign_stable_ids(prev_id, st.labels, next_id=next_id)
        exact, component = st.exact, st.component
        counts["reclustered_states"] = n
        report = st.report
    else:
        old = np.flatnonzero(has_prev)
        new = np.flatnonzero(~has_prev)
        _, labels_old = np.unique(prev_id[old], return_inverse=True)
        prev_state = ClusterState(
            z[old], labels_old.ravel().astype(np.int64), prev_id[old],
            _bool_or(table.column("cluster_exact"), False)[order][old],
            _int_or(table.column("cluster_component"), 0)[order][old], tau, cfg, next_id,
        )
        st, report = cluster_incremental(prev_state, z[new], tau, cfg, progress=progress, backend=backend)
        pos = np.concatenate([old, new])  # cluster_incremental orders previous states first
        ids = np.empty(n, np.int64)
        exact = np.empty(n, bool)
        component = np.empty(n, np.int64)
        ids[pos], exact[pos], component[pos] = st.ids, st.exact, st.component
        counts["reclustered_states"] = int(report.get("reclustered_prev_states", 0)) + len(new)
        if report.get("rebuilt"):
            reason = (f"new states touch components holding ≥ {report['touched_share']:.0%} of the clustered states: "
                      "all re-clustered (equal to --full)")
        else:
            reason = (f"new states touch {report.get('touched_components', 0)} component(s), "
                      f"{report.get('touched_share', 0.0):.0%} of the clustered states; the rest kept")
    timings["cluster_s"] = time.perf_counter() - t0
    counts |= _cluster_counts(ids)
    counts["exact_states"] = int(exact.sum())
    counts["ids_kept"] = int(((prev_id >= 0) & (ids == prev_id)).sum())
    counts["engine"] = _jsonable(report)

    # back to table order, write the tags (one commit)
    t0 = time.perf_counter()
    inv = np.empty(n, np.int64)
    inv[order] = np.arange(n)
    ids_t, exact_t, comp_t = ids[inv], exact[inv], component[inv]
    uniq, inverse, sizes = np.unique(ids_t, return_inverse=True, return_counts=True)
    size_t = sizes[inverse.ravel()]
    tagged = table
    for name, arr in (
        ("cluster_id", pa.array(ids_t, pa.int64())),
        ("cluster_size", pa.array(size_t, pa.int64())),
        ("is_singleton", pa.array(size_t == 1, pa.bool_())),
        ("cluster_exact", pa.array(exact_t, pa.bool_())),
        ("cluster_component", pa.array(comp_t, pa.int64())),
        ("tag_run_id", pa.array([run_id] * n, pa.string())),
    ):
        tagged = tagged.set_column(tagged.schema.get_field_index(name), name, arr)
    # novelty tags (SPEC §5) in the same commit, so readers never see clusters without them
    from curation.tag import tag_table

    labels = lake.read("labels", columns=["state_id"]).column("state_id").combine_chunks()
    tagged, tag_counts = tag_table(tagged, labels, run_id, weights)
    counts["novel_states"] = tag_counts["novel_states"]
    counts["labeled_states"] = tag_counts["labeled_states"]
    timings["tags_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    lake.write("trajectory_states", tagged, mode="overwrite", description=f"cluster and novelty tags ({run_id})")
    timings["write_states_s"] = time.perf_counter() - t0
    failpoint("cluster.tags_committed")

    t0 = time.perf_counter()
    now = dt.datetime.now(dt.UTC)
    # in state_id order: centroid sums and tie-breaks (the representative) do not depend on file order
    idx = pa.array(order)
    sid_sorted = table.column("state_id").take(idx)
    labeled_sorted = np.asarray(pc.is_in(sid_sorted, labels).combine_chunks(), dtype=bool)
    clusters = cluster_table(z, ids, exact, sid_sorted, table.column("date").take(idx),
                             weights, clusters_prev, run_id, now, labeled_sorted)
    lake.write("clusters", clusters, mode="overwrite", description=f"clusters ({run_id})")
    timings["write_clusters_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_all
    summary = ClusterSummary(run_id, str(lake.root), mode, reason, counts, timings)
    _record(lake, run_id, started, params, summary, "success")
    log.info("cluster run %s (%s): %d states, %d clusters", run_id, mode, n, counts["clusters"])
    return summary


def cluster_table(
    z: np.ndarray,
    ids: np.ndarray,
    exact: np.ndarray,
    state_id: pa.ChunkedArray,
    date: pa.ChunkedArray,
    weights: DistanceWeights,
    previous: pa.Table,
    run_id: str,
    now: dt.datetime,
    labeled: np.ndarray | None = None,
) -> pa.Table:
    """One row per cluster ever seen: the active ones from ``ids``, the vanished ones kept inactive.

    z: (n, 27) state vectors, ids / exact: (n,) per state, in the same order as ``state_id``; the
    representative is the member nearest the centroid, ties going to the first in that order.
    """
    uniq, lab = np.unique(ids, return_inverse=True)
    lab = lab.ravel()
    k = len(uniq)
    cnt = np.bincount(lab, minlength=k).astype(np.float64)
    cen = np.empty((k, z.shape[1]))
    for j in range(z.shape[1]):
        cen[:, j] = np.bincount(lab, weights=z[:, j], minlength=k) / cnt
    d = np.empty(len(z))
    for s in range(0, len(z), 200_000):
        d[s : s + 200_000] = norm_of_diff(z[s : s + 200_000] - cen[lab[s : s + 200_000]])
    radius = np.bincount(lab, weights=d, minlength=k) / cnt
    by = np.lexsort((d, lab))
    first_of = by[np.r_[0, np.flatnonzero(np.diff(lab[by])) + 1]]  # member nearest the centroid
    exact_all = np.bincount(lab, weights=(~exact).astype(float), minlength=k) == 0
    days = np.asarray(date.combine_chunks().cast(pa.int32()))
    d_min = np.full(k, np.iinfo(np.int32).max)
    d_max = np.full(k, np.iinfo(np.int32).min)
    np.minimum.at(d_min, lab, days)
    np.maximum.at(d_max, lab, days)
    prev = {r["cluster_id"]: r for r in previous.select(["cluster_id", "first_seen_run", "first_seen_at"]).to_pylist()}
    fut = cen[:, :24]
    inner = pa.ListArray.from_arrays(pa.array(np.arange(0, 24 * k + 1, 2, dtype=np.int32)), pa.array(fut.reshape(-1)))
    fut_col = pa.ListArray.from_arrays(pa.array(np.arange(0, 12 * k + 1, 12, dtype=np.int32)), inner)
    first_run = [prev[c]["first_seen_run"] if c in prev else run_id for c in uniq.tolist()]
    first_at = [prev[c]["first_seen_at"] if c in prev else now for c in uniq.tolist()]
    active = pa.table(
        {
            "cluster_id": pa.array(uniq, pa.int64()),
            "active": pa.array(np.ones(k, bool)),
            "size": pa.array(cnt.astype(np.int64)),
            "n_labeled": pa.array(np.zeros(k, np.int64) if labeled is None
                                  else np.bincount(lab, weights=labeled.astype(float), minlength=k).astype(np.int64)),
            "is_singleton": pa.array(cnt == 1),
            "exact": pa.array(exact_all),
            "representative_state_id": state_id.combine_chunks().take(pa.array(first_of)),
            "centroid_fut_xy": fut_col,
            "centroid_v": pa.array(cen[:, 25] / weights.k_v if weights.k_v else np.full(k, np.nan)),
            "centroid_a": pa.array(cen[:, 24] / weights.k_a if weights.k_a else np.full(k, np.nan)),
            "centroid_h": pa.array(cen[:, 26] / weights.k_h if weights.k_h else np.full(k, np.nan)),
            "mean_radius": pa.array(radius),
            "first_seen_run": pa.array(first_run, pa.string()),
            "first_seen_at": pa.array(first_at, pa.timestamp("us", tz="UTC")),
            "last_seen_run": pa.array([run_id] * k, pa.string()),
            "last_seen_at": pa.array([now] * k, pa.timestamp("us", tz="UTC")),
            "first_date": pa.array(d_min.astype(np.int32)).cast(pa.date32()),
            "last_date": pa.array(d_max.astype(np.int32)).cast(pa.date32()),
        }
    )
    if previous.num_rows:
        gone = previous.filter(pc.invert(pc.is_in(previous.column("cluster_id"), pa.array(uniq, pa.int64()))))
        gone = gone.set_column(gone.schema.get_field_index("active"), "active", pa.array(np.zeros(gone.num_rows, bool)))
        active = pa.concat_tables([active.cast(CLUSTERS.remove_metadata()), gone.cast(CLUSTERS.remove_metadata())])
    return active


def _cluster_counts(ids: np.ndarray) -> dict[str, int]:
    ids = ids[ids >= 0]
    if ids.size == 0:
        return {"clusters": 0, "singletons": 0, "largest_cluster": 0}
    _, c = np.unique(ids, return_counts=True)
    return {"clusters": int(len(c)), "singletons": int((c == 1).sum()), "largest_cluster": int(c.max()),
            "clustered_states": int(c.sum())}


def _int_or(col: pa.ChunkedArray, fill: int) -> np.ndarray:
    return np.asarray(pc.fill_null(col, fill).combine_chunks(), dtype=np.int64)


def _bool_or(col: pa.ChunkedArray, fill: bool) -> np.ndarray:
    return np.asarray(pc.fill_null(col, fill).combine_chunks(), dtype=bool)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return round(float(obj), 6)
    if isinstance(obj, float):
        return round(obj, 6)
    if isinstance(obj, np.ndarray):
        return None
    return obj


def _record(lake: Lake, run_id: str, started: dt.datetime, params: dict[str, Any], s: ClusterSummary,
            status: str) -> None:
    record_run(lake, run_id, "cluster", status, started, params=params | {"mode": s.mode, "reason": s.reason},
               counts=s.counts, timings=s.timings)
