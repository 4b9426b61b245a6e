"""SPEC §3 distance on 27-vectors.

z = (x1, y1, ..., x12, y12, k_a*a, k_v*v, k_h*h)

d(i, j) = sum_n ||p_in - p_jn||_2 + |z_i[24:] - z_j[24:]|_1

d is a norm of z_i - z_j and d >= ||z_i - z_j||_2 (sum of L2 norms of blocks >= L2 of
the whole vector), so an L2 radius search at tau never misses a pair with d <= tau.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .arrays import FloatArray
from .layout import A_COL as A_COL, DIM as DIM, H_COL as H_COL, N_POINTS as N_POINTS  # re-exported
from .layout import N_SCALARS as N_SCALARS, N_SPREAD as N_SPREAD, V_COL as V_COL  # re-exported


@dataclass(frozen=True)
class DistanceWeights:
    k_a: float = 1.0 / 20.0
    k_v: float = 1.0 / 40.0
    k_h: float = 1.0


def state_vectors(fut_xy: ArrayLike, v: ArrayLike, a: ArrayLike, h: ArrayLike,
                  weights: DistanceWeights | None = None) -> FloatArray:
    """Build z (n, 27) float64 from future points (n, 12, 2), speed, accel, heading rate."""
    w = weights or DistanceWeights()
    fut_xy = np.asarray(fut_xy, dtype=np.float64)
    n = fut_xy.shape[0]
    if fut_xy.shape != (n, N_POINTS, 2):
        raise ValueError(f"fut_xy must have shape (n, {N_POINTS}, 2), got {fut_xy.shape}")
    z = np.empty((n, DIM), dtype=np.float64)
    z[:, : 2 * N_POINTS] = fut_xy.reshape(n, 2 * N_POINTS)
    z[:, 24] = w.k_a * np.asarray(a, dtype=np.float64)
    z[:, 25] = w.k_v * np.asarray(v, dtype=np.float64)
    z[:, 26] = w.k_h * np.asarray(h, dtype=np.float64)
    return z


def norm_of_diff(diff: np.ndarray) -> FloatArray:
    """d-norm of difference vectors (..., 27)."""
    p = diff[..., :24]
    sq = p * p
    pts = np.sqrt(sq[..., 0::2] + sq[..., 1::2]).sum(axis=-1)
    out: FloatArray = pts + np.abs(diff[..., 24:]).sum(axis=-1)
    return out


def distance_to_point(z: np.ndarray, c: np.ndarray) -> np.ndarray:
    """d(z_i, c) for all rows of z."""
    from .kernels import to_point_nb
    out = np.empty(len(z))
    to_point_nb(np.ascontiguousarray(z, dtype=np.float64), np.ascontiguousarray(c, dtype=np.float64), out)
    return out


def pairwise(z_a: np.ndarray, z_b: np.ndarray | None = None, block: int = 2048,
             out: np.ndarray | None = None) -> np.ndarray:
    """Dense d matrix (len(z_a), len(z_b)) computed in blocks of rows (bounded temp memory)."""
    z_a = np.asarray(z_a, dtype=np.float64)
    z_b = z_a if z_b is None else np.asarray(z_b, dtype=np.float64)
    na, nb = len(z_a), len(z_b)
    if out is None:
        out = np.empty((na, nb), dtype=np.float64)
    from .kernels import block_nb
    z_a = np.ascontiguousarray(z_a); z_b = np.ascontiguousarray(z_b)
    for s in range(0, na, block):
        e = min(na, s + block)
        block_nb(z_a[s:e], z_b, out[s:e])
    return out


def pair_distances(z: np.ndarray, i: np.ndarray, j: np.ndarray, block: int = 1 << 20) -> np.ndarray:
    """d(z[i_k], z[j_k]) for index arrays i, j (blocked)."""
    from .kernels import pairs_nb
    out = np.empty(len(i), dtype=np.float64)
    pairs_nb(np.ascontiguousarray(z, dtype=np.float64), np.asarray(i, np.int64), np.asarray(j, np.int64), out)
    return out


def condensed(z: np.ndarray) -> np.ndarray:
    """Condensed distance vector (scipy order) for the reference, n(n-1)/2 float64."""
    z = np.asarray(z, dtype=np.float64)
    n = len(z)
    from .kernels import condensed_nb, condensed_serial_nb
    out = np.empty(n * (n - 1) // 2, dtype=np.float64)
    if n > 1:
        # below ~1000 states (0.5M pairs) the parallel kernel's start-up costs more than it saves
        (condensed_nb if n > 1000 else condensed_serial_nb)(np.ascontiguousarray(z), out)
    return out
