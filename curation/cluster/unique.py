"""``np.unique`` for arrays of small non-negative integers (cluster ids, labels), without a sort.

The clustering step takes the unique values of an (M,) array of cluster ids several times a night;
sorting 2.6M ids costs about 0.35 s each time, while the ids themselves lie in 0..K with K a few
tens of thousands. :func:`unique_ints` then counts instead of sorting, in O(M + K), and returns
exactly what ``np.unique`` returns; any other array goes to ``np.unique``.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from . import kernels as K

#: a dense table of the values' range is used while the range is at most this many times the length
_DENSE_FACTOR = 4


def unique_ints(x: np.ndarray, *, return_index: bool = False, return_inverse: bool = False,
                return_counts: bool = False) -> Any:
    """``np.unique(x, return_index=..., return_inverse=..., return_counts=...)`` for a 1-d array
    (same values, same order, same dtypes; ``return_inverse`` has x's shape, as in NumPy 2)."""
    x = np.asarray(x)
    n = len(x) if x.ndim == 1 else 0
    dense = (x.ndim == 1 and n > 0 and np.issubdtype(x.dtype, np.integer) and x.dtype.itemsize <= 8)
    lo = hi = 0
    if dense:
        lo, hi = int(x.min()), int(x.max())
        dense = lo >= 0 and hi < _DENSE_FACTOR * n + 1024
    if not dense:
        return np.unique(x, return_index=return_index, return_inverse=return_inverse, return_counts=return_counts)
    k = hi + 1
    xi = x.astype(np.int64, copy=False)
    counts = np.bincount(xi, minlength=k)
    present = counts > 0
    uniq = np.flatnonzero(present).astype(x.dtype)
    out: list[np.ndarray] = [uniq]
    if return_index:
        out.append(K.first_index_nb(xi, k)[present])
    if return_inverse:
        rank = np.cumsum(present) - 1
        out.append(rank[xi])
    if return_counts:
        out.append(counts[present])
    return out[0] if len(out) == 1 else tuple(out)
