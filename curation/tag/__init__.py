"""Stage 3: novelty tags relative to the labeled pool (SPEC §5), after labels change.

Tags live with the clustering summary: each micro-cluster (``micro_clusters``,
:mod:`curation.cluster.store`) carries its labeled states (``n_labeled``), its members'
``novelty`` and ``typicality``; ``clusters`` carries ``n_labeled`` per cluster; every state's tags
are the join ``curation.tagged.tagged_states`` (the ``tagged_states`` view). ``curation cluster``
computes them with the clusters; :func:`run_tag` recomputes the label-dependent ones
(``n_labeled``, ``is_novel``, ``novelty``) when only the labels changed: it rewrites
``micro_novelty`` and ``clusters`` and appends the micro-clusters whose labeled count changed.

The rules themselves (familiar and novel clusters, novelty as the d to the nearest familiar
centroid) are in :mod:`curation.cluster.novelty`, re-exported here; :func:`typicality` is the
per-state reference of the typicality the summary estimates (Hacohen et al.: 1 / mean d to the
K = 20 nearest other states).
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any

import numpy as np
import pyarrow as pa
from scipy.spatial import cKDTree

from curation.cluster.distance import pair_distances
from curation.cluster.unique import unique_ints
from curation.cluster.novelty import Tags, cluster_centroids, compute_tags, micro_novelty, nearest_familiar_distance
from curation.errors import LakeError
from curation.lake import Lake, new_run_id, record_run

__all__ = ["TYPICALITY_K", "Tags", "TagSummary", "cluster_centroids", "compute_tags", "micro_novelty",
           "nearest_familiar_distance", "run_tag", "typicality"]

log = logging.getLogger(__name__)

TYPICALITY_K = 20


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


def run_tag(lake: Lake | str, *, run_id: str | None = None, with_typicality: bool = False) -> TagSummary:
    """Recompute the label-dependent tags of every micro-cluster and cluster from ``labels`` and
    ``assignments``; when they changed, rewrite ``micro_novelty``, append the micro-clusters whose
    labeled count changed to ``micro_cluster_versions`` (or rewrite it: a compaction,
    :mod:`curation.cluster.store`) and rewrite ``clusters``, one commit each. ``with_typicality``
    also re-estimates typicality for every micro-cluster (every row is rewritten)."""
    from curation.cluster.config import StreamConfig
    from curation.cluster.index import Background, summary_digest
    from curation.cluster.snapshot import publish_snapshot, stage_snapshot
    from curation.cluster.stage import LABELS_COUNTED, labeled_per_micro, labels_version, load_summary, summary_rows
    from curation.cluster.store import (SEGMENT_ROWS, read_rows, segment_ids, segments_to_compact, stored_after,
                                        stored_per_segment, summary_metadata, summary_table, with_revision,
                                        write_novelty, write_versions)
    from curation.cluster.summary import summary_typicality

    lake = lake if isinstance(lake, Lake) else Lake(lake)
    run_id = run_id or new_run_id()
    started = dt.datetime.now(dt.UTC)
    t_all = time.perf_counter()
    if summary_table(lake) is None or not lake.has_table("assignments"):
        raise LakeError("the lake has no clusters yet: run `curation states` and `curation cluster` first",
                        lake=str(lake.root), table="micro_cluster_versions")
    t0 = time.perf_counter()
    stale = summary_metadata(lake).get(LABELS_COUNTED) != (version := labels_version(lake))
    rows = read_rows(lake)  # read once: the summary, and what the writes below extend
    p = load_summary(lake, 0.0, rows)
    s = p.summary
    n_labeled = labeled_per_micro(lake, s.m)
    novelty, counts = micro_novelty(s.linear, s.weight, p.cluster_id, n_labeled)
    moved = n_labeled != p.n_labeled
    # a retired table, or one written before it kept n_test: every row is written, in the new layout
    full = rows.retired or not all("n_test" in t.column_names and t.column("n_test").null_count == 0
                                   for t in rows.parts)
    typ = p.typicality
    if with_typicality:
        typ = summary_typicality(s)
        full = True
    # the segments the table is stored in, whatever the nightly's settings (they are the nightly's to change)
    cfg = StreamConfig()
    cfg = replace(cfg, compact_segment=int(summary_metadata(lake).get(SEGMENT_ROWS, cfg.compact_segment)))
    per_segment = None if full else stored_per_segment(lake, cfg.compact_segment)
    full = full or per_segment is None or (lake.local and rows.snapshot_files is None)
    changed = full or stale or bool(moved.any()) or not np.array_equal(rows.novelty()[0], novelty, equal_nan=True)
    timings = {"tags_s": time.perf_counter() - t0}
    counts = {"states": s.states, "micro_clusters": s.m, **counts, "rewritten": bool(changed)}
    if changed:
        t0 = time.perf_counter()
        # novelty first: a run that dies before the rows are written leaves them counting the old
        # labels, and their commit says so (readers then count the labels themselves)
        write_novelty(lake, novelty, run_id, f"novelty tags ({run_id})")
        micro = summary_rows(s, p, run_id, rows=None if full else np.flatnonzero(moved), changed=moved | with_typicality,
                             cluster_of=p.cluster_id, n_labeled=n_labeled, n_test=p.n_test, typicality=typ)
        revision = rows.revision + 1
        write = partial(write_versions, lake, revision=revision, segment_rows=cfg.compact_segment,
                        description=f"novelty tags ({run_id})", metadata={LABELS_COUNTED: version})
        staging = Background(partial(stage_snapshot, lake, with_revision(micro, revision, cfg.compact_segment)),
                             "stage-snapshot")
        written = write(micro, full=full)
        files = [staging.result()]
        if not full:   # then compact as a night does (cluster.compact_share)
            assert per_segment is not None
            after = stored_after(per_segment, np.flatnonzero(moved), s.m, cfg.compact_segment)
            compact = segments_to_compact(after, s.m, cfg.compact_segment, cfg.compact_share)
            if compact:
                micro = summary_rows(s, p, run_id, rows=segment_ids(s.m, cfg.compact_segment, compact), changed=moved,
                                     cluster_of=p.cluster_id, n_labeled=n_labeled, n_test=p.n_test, typicality=typ)
                files.append(stage_snapshot(lake, with_revision(micro, revision, cfg.compact_segment), True))
                written = write(micro, full=False, compact=compact)
        # the sums did not change, so the snapshot keeps their digest (and the saved index stays the summary's)
        publish_snapshot(lake, files, written, rows.digest or summary_digest(s.linear, s.weight),
                         None if full else rows.snapshot_files)
        del rows
        clusters = lake.read("clusters")
        cid = clusters.column("cluster_id").to_numpy()
        uniq, inv = unique_ints(p.cluster_id, return_inverse=True)
        lab = np.bincount(inv.ravel(), weights=n_labeled.astype(np.float64), minlength=len(uniq)).astype(np.int64)
        pos = np.searchsorted(uniq, cid)
        hit = (pos < len(uniq)) & (uniq[np.minimum(pos, len(uniq) - 1)] == cid)
        old = clusters.column("n_labeled").to_numpy()
        new = np.where(hit, lab[np.minimum(pos, len(uniq) - 1)], old)
        clusters = clusters.set_column(clusters.schema.get_field_index("n_labeled"), "n_labeled", pa.array(new, pa.int64()))
        lake.write("clusters", clusters, mode="overwrite", description=f"novelty tags ({run_id})")
        timings["write_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_all
    summary = TagSummary(run_id, str(lake.root), counts, timings)
    record_run(lake, run_id, "tag", "success", started, params={"typicality_k": TYPICALITY_K}, counts=counts,
               timings=timings)
    return summary
