"""Novelty relative to the labeled pool (SPEC §5), from clusters and their centroids.

- a cluster is *familiar* when it holds a labeled state; a state is novel when its cluster is a
  non-singleton cluster with no labeled member (a *novel cluster*) or an unlabeled singleton;
- ``novelty`` is 0 in a familiar cluster, else the d (SPEC §3) from the state to the centroid of the
  nearest familiar cluster; NaN while nothing is labeled.

:func:`compute_tags` does this for states (the exact reference); :func:`micro_novelty` for the
micro-clusters of the clustering summary (what the lake stores), with each micro-cluster's centroid
standing for its members.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kernels import group_centroid_sum_nb, group_sum_nb, nearest_by_group_nb, nearest_of_nb, stable_order_nb
from .unique import unique_ints


@dataclass
class Tags:
    is_novel: np.ndarray  # (n,) bool
    novelty: np.ndarray  # (n,) float64, NaN where undefined (no familiar cluster)
    familiar_clusters: int
    novel_clusters: int
    novel_singletons: int


def cluster_centroids(z: np.ndarray, ids: np.ndarray, weight: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unique ids (k,), centroids (k, 27), inverse (n,)) of rows z (n, 27) grouped by ids; rows
    weighted by ``weight`` (default 1)."""
    uniq, inv = unique_ints(ids, return_inverse=True)
    inv = inv.ravel()
    w = np.ones(len(z)) if weight is None else np.asarray(weight, np.float64)
    cnt = np.bincount(inv, weights=w, minlength=len(uniq))
    cen = group_sum_nb(np.asarray(inv, np.int64), len(uniq), np.ascontiguousarray(z, np.float64), w) / cnt[:, None]
    return uniq, cen, inv


def nearest_familiar_distance(z: np.ndarray, inv: np.ndarray, centroids: np.ndarray, familiar: np.ndarray,
                              rows: np.ndarray, weight: np.ndarray | None = None) -> np.ndarray:
    """Exact min over the familiar clusters' centroids of the SPEC §3 distance, for the rows
    ``rows`` of z (n, 27) (with ``weight`` (n,): z holds sums, and row i stands for its centroid
    ``z[i] / weight[i]``); inv: (n,) cluster index of each row, centroids: (k, 27), familiar: (k,)
    bool. The rows of one cluster share a candidate scan ordered by the distance from their own
    centroid (the triangle inequality bounds the rest; d is a norm)."""
    out = np.full(len(z), np.nan)
    if rows.size == 0 or not familiar.any():
        return np.asarray(out[rows], np.float64)
    keys = np.asarray(inv[rows], np.int64)
    order = rows[stable_order_nb(keys, int(keys.max()) + 1)]
    groups, starts = unique_ints(inv[order], return_index=True)
    starts = np.append(starts, order.size).astype(np.int64)
    fcen, bcen, brad, bstart = _buckets(np.ascontiguousarray(centroids[familiar], dtype=np.float64))
    w = np.zeros(0) if weight is None else np.ascontiguousarray(weight, dtype=np.float64)
    nearest_by_group_nb(np.ascontiguousarray(z, dtype=np.float64), w, order.astype(np.int64), starts,
                        np.ascontiguousarray(centroids[groups], dtype=np.float64), fcen, bcen, brad, bstart, out)
    return np.asarray(out[rows], np.float64)


def _buckets(f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The points f (n, 27) in about √n buckets, each the points nearest one of √n of them taken
    evenly by index: (f sorted by bucket, the buckets' centres, their radii — a bound of d from a
    centre to its points, rounding allowed for — and where each bucket starts in the sorted f)."""
    n = len(f)
    k = max(1, int(np.sqrt(n)))
    centres = np.ascontiguousarray(f[np.linspace(0, n - 1, k).astype(np.int64)])
    which = np.empty(n, np.int64)
    d = np.empty(n)
    nearest_of_nb(f, centres, which, d)
    by = np.argsort(which, kind="stable")
    radius = np.zeros(k)
    np.maximum.at(radius, which, d)
    starts = np.searchsorted(which[by], np.arange(k + 1)).astype(np.int64)
    return np.ascontiguousarray(f[by]), centres, radius * (1 + 1e-9) + 1e-9, starts


def compute_tags(z: np.ndarray, cluster_ids: np.ndarray, labeled: np.ndarray) -> Tags:
    """Novelty tags of states (SPEC §5). z: (n, 27) state vectors; cluster_ids: (n,); labeled: (n,) bool."""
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


def micro_novelty(linear: np.ndarray, weight: np.ndarray, cluster_of: np.ndarray, n_labeled: np.ndarray
                  ) -> tuple[np.ndarray, dict[str, int]]:
    """(M,) novelty of each micro-cluster's members and the lake's novelty counts.

    linear (M, 27) the micro-clusters' linear sums, weight (M,) states, cluster_of (M,) cluster id,
    n_labeled (M,) labeled states. A micro-cluster's centroid (``linear / weight``) stands for its
    members: exact for the exact summary (one micro-cluster per distinct state vector), within the
    micro-cluster's ``radius_max`` of each member's own value otherwise (d is a norm). The
    centroids are formed from the sums as they are scanned: no (M, 27) copy."""
    uniq, inv = unique_ints(cluster_of, return_inverse=True)
    inv = np.asarray(inv.ravel(), np.int64)
    k = len(uniq)
    w = np.asarray(weight, np.float64)
    W = np.bincount(inv, weights=w, minlength=k)
    cen = group_centroid_sum_nb(inv, k, np.ascontiguousarray(linear, np.float64), w) / W[:, None]
    lab = np.bincount(inv, weights=np.asarray(n_labeled, np.float64), minlength=k)
    familiar = lab > 0
    out = np.zeros(len(w))
    todo = np.flatnonzero(~familiar[inv])
    if familiar.any():
        out[todo] = nearest_familiar_distance(linear, inv, cen, familiar, todo, weight=w)
    else:
        out[:] = np.nan
    counts = {"familiar_clusters": int(familiar.sum()), "novel_clusters": int((~familiar & (W > 1.5)).sum()),
              "novel_singletons": int((~familiar & (W < 1.5)).sum()),
              "novel_states": int(round(float(W[~familiar].sum()))), "labeled_states": int(np.sum(n_labeled))}
    return out, counts
