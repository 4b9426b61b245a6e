"""Stage 3: novelty tags relative to the labeled pool (SPEC §5).

For every trajectory-state, given its flat cluster and the ``labels`` table:

- ``is_novel``: member of a *novel cluster* (a non-singleton cluster with no labeled member) or a
  *novel singleton* (a singleton that is not labeled);
- ``novelty``: 0 for members of familiar clusters; otherwise the SPEC §3 distance from the state to
  the centroid of the nearest familiar cluster (exact: the states of a cluster scan the familiar
  centroids by their distance from the cluster's own centroid, and the triangle inequality stops
  the scan). NULL while nothing is labeled (no familiar cluster exists);
- ``typicality`` (Hacohen et al.): 1 / mean d to the K nearest other states (K = 20). The neighbours
  are found by an L2 search in a PCA projection and ranked by the exact d; the agreement with exact
  K-nearest neighbours is measured in ``docs/benchmarks/tagging.md``.

``compute_tags`` is pure (arrays in, arrays out); ``run_tag`` reads the lake, computes, and rewrites
only the date partitions whose tags changed, in one Delta commit. Typicality depends on the states
alone, not on labels, so it is computed with the clusters (``curation cluster``) and ``run_tag``
(after labels changed) leaves it as it is unless asked.
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from scipy.spatial import cKDTree

from curation.cluster.distance import DistanceWeights, pair_distances, state_vectors
from curation.errors import LakeError
from curation.lake import Lake, new_run_id, record_run

log = logging.getLogger(__name__)

TYPICALITY_K = 20


@dataclass
class Tags:
    is_novel: np.ndarray  # (n,) bool
    novelty: np.ndarray  # (n,) float64, NaN where undefined (no familiar cluster)
    familiar_clusters: int
    novel_clusters: int
    novel_singletons: int


def cluster_centroids(z: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unique ids (k,), centroids (k, 27), inverse (n,)) of states z (n, 27) grouped by ids."""
    uniq, inv = np.unique(ids, return_inverse=True)
    inv = inv.ravel()
    cnt = np.bincount(inv, minlength=len(uniq)).astype(np.float64)
    cen = np.empty((len(uniq), z.shape[1]))
    for j in range(z.shape[1]):
        cen[:, j] = np.bincount(inv, weights=z[:, j], minlength=len(uniq)) / cnt
    return uniq, cen, inv


def nearest_familiar_distance(z: np.ndarray, inv: np.ndarray, centroids: np.ndarray, familiar: np.ndarray,
                              rows: np.ndarray) -> np.ndarray:
    """Exact min over the familiar clusters' centroids of the SPEC §3 distance, for the states
    ``rows`` (indices into z (n, 27)); inv: (n,) cluster index of each state, centroids: (k, 27),
    familiar: (k,) bool. The states of one cluster share a candidate scan ordered by the distance
    from their own centroid (the triangle inequality bounds the rest; d is a norm)."""
    from curation.cluster._kernels import nearest_by_group_nb

    out = np.full(len(z), np.nan)
    if rows.size == 0 or not familiar.any():
        return out[rows]
    order = rows[np.argsort(inv[rows], kind="stable")]
    groups, starts = np.unique(inv[order], return_index=True)
    starts = np.append(starts, order.size).astype(np.int64)
    nearest_by_group_nb(np.ascontiguousarray(z, dtype=np.float64), order.astype(np.int64), starts,
                        np.ascontiguousarray(centroids[groups], dtype=np.float64),
                        np.ascontiguousarray(centroids[familiar], dtype=np.float64), out)
    return out[rows]


def compute_tags(z: np.ndarray, cluster_ids: np.ndarray, labeled: np.ndarray) -> Tags:
    """Novelty tags (SPEC §5). z: (n, 27) state vectors; cluster_ids: (n,); labeled: (n,) bool."""
    uniq, cen, inv = cluster_centroids(z, cluster_ids)
    size = np.bincount(inv, minlength=len(uniq))
    n_lab = np.bincount(inv, weights=labeled.astype(np.float64), minlength=len(uniq))
    familiar = n_lab > 0
    novel_cluster = (~familiar) & (size > 1)
    is_novel = novel_cluster[inv] | ((size[inv] == 1) & ~labeled)
    novelty = np.zeros(len(z))
    todo = ~familiar[inv]
    if familiar.any():
        novelty[todo] = nearest_familiar_distance(z, inv, cen, familiar, np.flatnonzero(todo))
    else:
        novelty[:] = np.nan
    return Tags(is_novel, novelty, int(familiar.sum()), int(novel_cluster.sum()),
                int(((size == 1) & ~familiar).sum()))


def typicality(z: np.ndarray, k: int = TYPICALITY_K, candidates: int = 2, dims: int = 6,
               chunk: int = 100_000, seed: int = 0) -> np.ndarray:
    """1 / mean SPEC §3 distance to the k nearest other states (Hacohen et al.), (n,) float64.

    Neighbour candidates: the ``candidates·k`` nearest in L2 after a PCA projection to ``dims``
    dimensions (fitted on a sample), then ranked by the exact d.
    """
    n = len(z)
    if n <= 1:
        return np.full(n, np.nan)
    k = min(k, n - 1)
    kc = min(n, candidates * k + 1)
    rng = np.random.default_rng(seed)
    sample = z[rng.choice(n, size=min(n, 50_000), replace=False)]
    mean = sample.mean(axis=0)
    _, _, vt = np.linalg.svd(sample - mean, full_matrices=False)
    proj = (z - mean) @ vt[: min(dims, vt.shape[0])].T
    tree = cKDTree(proj)
    out = np.empty(n)
    # queries in the tree's leaf order: consecutive queries walk the same nodes (1.6x faster on
    # 0.96M states than in table order; the neighbours are the same)
    order = np.asarray(tree.indices, dtype=np.int64)
    for s in range(0, n, chunk):
        q = order[s : s + chunk]
        _, idx = tree.query(proj[q], k=kc, workers=-1)
        idx = idx.reshape(len(q), kc)
        d = pair_distances(z, np.repeat(q, kc), idx.reshape(-1)).reshape(len(q), kc)
        d[idx == q[:, None]] = np.inf  # not its own neighbour
        d.sort(axis=1)
        mean_d = d[:, :k].mean(axis=1)
        out[q] = np.where(mean_d > 0, 1.0 / np.maximum(mean_d, 1e-12), np.inf)
    return out


@dataclass
class TagSummary:
    run_id: str
    lake: str
    counts: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"run_id": self.run_id, "lake": self.lake, "counts": self.counts,
                "timings": {k: round(v, 4) for k, v in self.timings.items()}}


def tag_table(table: pa.Table, labeled_ids: set[str] | pa.Array, run_id: str,
              weights: DistanceWeights | None = None, with_typicality: bool = True) -> tuple[pa.Table, dict[str, Any]]:
    """Return ``table`` (trajectory_states rows with cluster ids) with the tag columns recomputed."""
    from curation.cluster.stage import fut_array

    n = table.num_rows
    z = state_vectors(fut_array(table.column("fut_xy"), n), table.column("v").to_numpy(),
                      table.column("a").to_numpy(), table.column("h").to_numpy(), weights)
    ids = np.asarray(pc.fill_null(table.column("cluster_id"), -1).combine_chunks(), dtype=np.int64)
    if (ids < 0).any():
        raise LakeError(f"{int((ids < 0).sum())} states have no cluster yet: run `curation cluster` first",
                        table="trajectory_states")
    lab_arr = labeled_ids if isinstance(labeled_ids, pa.Array) else pa.array(sorted(labeled_ids), pa.string())
    labeled = np.asarray(pc.is_in(table.column("state_id"), lab_arr).combine_chunks(), dtype=bool)
    t = compute_tags(z, ids, labeled)
    cols: dict[str, pa.Array] = {
        "is_novel": pa.array(t.is_novel, pa.bool_()),
        "novelty": pa.array(t.novelty, pa.float64(), from_pandas=True),
        "tag_run_id": pa.array([run_id] * n, pa.string()),
    }
    if with_typicality:
        cols["typicality"] = pa.array(typicality(z), pa.float64())
    out = table
    for name, arr in cols.items():
        out = out.set_column(out.schema.get_field_index(name), name, arr)
    counts = {"states": n, "labeled_states": int(labeled.sum()), "novel_states": int(t.is_novel.sum()),
              "familiar_clusters": t.familiar_clusters, "novel_clusters": t.novel_clusters,
              "novel_singletons": t.novel_singletons}
    return out, counts


def run_tag(lake: Lake | str, *, run_id: str | None = None, with_typicality: bool = False) -> TagSummary:
    """Recompute the tags of every state; rewrite only the dates whose tags changed (one commit)."""
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    run_id = run_id or new_run_id()
    started = dt.datetime.now(dt.UTC)
    t_all = time.perf_counter()
    if not lake.has_table("trajectory_states"):
        raise LakeError("no trajectory_states table: run `curation states` and `curation cluster` first",
                        lake=str(lake.root), table="trajectory_states")
    table = lake.read("trajectory_states")
    labels = lake.read("labels", columns=["state_id"]).column("state_id").combine_chunks()
    t0 = time.perf_counter()
    tagged, counts = tag_table(table, labels, run_id, with_typicality=with_typicality)
    timings = {"tags_s": time.perf_counter() - t0}
    changed = _changed_dates(table, tagged, with_typicality)
    counts["dates_rewritten"] = len(changed)
    if changed:
        t0 = time.perf_counter()
        keep = pc.is_in(tagged.column("date"), pa.array(changed, pa.date32()))
        pred = "date IN (" + ", ".join(f"'{d.isoformat()}'" for d in changed) + ")"
        lake.write("trajectory_states", tagged.filter(keep), mode="overwrite", predicate=pred,
                   description=f"novelty tags ({run_id})")
        timings["write_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_all
    summary = TagSummary(run_id, str(lake.root), counts, timings)
    record_run(lake, run_id, "tag", "success", started, params={"typicality_k": TYPICALITY_K}, counts=counts,
               timings=timings)

    return summary


def _changed_dates(old: pa.Table, new: pa.Table, with_typicality: bool) -> list[dt.date]:
    cols = ["is_novel", "novelty"] + (["typicality"] if with_typicality else [])
    diff = np.zeros(old.num_rows, bool)
    for c in cols:
        a = old.column(c).to_numpy(zero_copy_only=False)
        b = new.column(c).to_numpy(zero_copy_only=False)
        if a.dtype == object:
            a = np.array([np.nan if v is None else v for v in a], dtype=float)
        a = a.astype(float)
        b = b.astype(float)
        same = (a == b) | (np.isnan(a) & np.isnan(b))
        diff |= ~same
    if not diff.any():
        return []
    dates = old.column("date").combine_chunks().filter(pa.array(diff))
    return sorted(set(dates.to_pylist()))
