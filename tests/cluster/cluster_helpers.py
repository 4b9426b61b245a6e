import numpy as np


def canonical(labels):
    """Relabel a partition by order of first appearance (partition identity, not label values)."""
    labels = np.asarray(labels)
    _, first, inv = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    return rank[inv.ravel()]


def same_partition(a, b):
    return np.array_equal(canonical(a), canonical(b))
