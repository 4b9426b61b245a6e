"""Reference: exact UPGMA (fastcluster) on the full condensed matrix, cut with fcluster."""
from __future__ import annotations

import logging

import numpy as np

from .arrays import IntArray
from .distance import condensed

log = logging.getLogger(__name__)

DEFAULT_MEMORY_LIMIT = 12 << 30  # bytes


class ExactTooLarge(MemoryError):
    pass


def exact_memory_bytes(n: int) -> int:
    """Peak bytes of the reference: the condensed float64 matrix (fastcluster with
    preserve_input=False works in place) plus O(n) work arrays."""
    return 8 * n * (n - 1) // 2 + 64 * n


def exact_labels(z: np.ndarray, tau: float = 10.0, memory_limit: int = DEFAULT_MEMORY_LIMIT) -> IntArray:
    """Flat clusters of exact average linkage cut at cophenetic distance tau.

    Labels are 0..k-1 (scipy's fcluster labels minus one)."""
    import fastcluster
    from scipy.cluster.hierarchy import fcluster

    z = np.asarray(z, dtype=np.float64)
    n = len(z)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if n == 1:
        return np.zeros(1, dtype=np.int64)
    need = exact_memory_bytes(n)
    if need > memory_limit:
        raise ExactTooLarge(
            f"exact UPGMA on n={n} states needs ~{need / 2**30:.1f} GiB "
            f"(condensed float64 matrix), over the limit of {memory_limit / 2**30:.1f} GiB")
    D = condensed(z)
    Z = fastcluster.linkage(D, method="average", preserve_input=False)
    del D
    lab = fcluster(Z, tau, criterion="distance")
    out: IntArray = (lab - 1).astype(np.int64)
    return out
