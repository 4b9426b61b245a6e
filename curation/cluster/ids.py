"""Stable cluster ids: a cluster that persists from one run to the next keeps its id."""

from __future__ import annotations

import numpy as np

from .kernels import first_index_nb, pair_weights_nb
from .unique import unique_ints


def assign_stable_ids(prev_ids: np.ndarray, new_labels: np.ndarray, next_id: int | None = None,
                      weights: np.ndarray | None = None) -> np.ndarray:
    """(n,) stable ids of the n elements (states or micro-clusters) of a new clustering.

    prev_ids: (n,) previous cluster id of each element, -1 for new ones; new_labels: (n,) labels of
    the new clustering; weights: (n,) states per element (default 1). Each new cluster takes the
    previous id holding most of its weight (ties: the smallest previous id, then the cluster met
    first), each previous id going to at most one cluster (the one where it holds most); clusters
    left over get fresh ids from ``next_id`` in order of their first element."""
    prev = np.asarray(prev_ids, dtype=np.int64)
    lab = np.asarray(new_labels, dtype=np.int64)
    n = len(lab)
    if n == 0:
        return np.zeros(0, np.int64)
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    _, lab = unique_ints(lab, return_inverse=True)
    lab = lab.ravel()
    k = int(lab.max()) + 1
    first = first_index_nb(lab, k)
    if next_id is None:
        next_id = int(prev.max()) + 1 if (prev >= 0).any() else 0
    out_c = np.full(k, -1, np.int64)
    has = prev >= 0
    if has.any():
        # (new cluster, previous id) pairs and the weight of each; the order below decides, not theirs
        pids, pdense = unique_ints(prev[has], return_inverse=True)
        cl, pd, cnt = pair_weights_nb(np.ascontiguousarray(lab[has]), k, np.asarray(pdense.ravel(), np.int64),
                                      len(pids), np.ascontiguousarray(w[has]))
        pid = pids[pd]
        order = np.lexsort((first[cl], pid, -cnt))
        used_prev: set[int] = set()
        for t in order:
            c, p = cl[t], pid[t]
            if out_c[c] >= 0 or p in used_prev:
                continue
            out_c[c] = p
            used_prev.add(int(p))
    fresh = np.flatnonzero(out_c < 0)
    fresh = fresh[np.argsort(first[fresh], kind="stable")]
    out_c[fresh] = np.arange(next_id, next_id + len(fresh))
    return np.asarray(out_c[lab], np.int64)
