"""Fixed-radius neighbour pairs under d (numba): grid on the top-3 principal components
(|projection difference| <= ||dz||_2 <= d, so no pair is missed), exact d with early exit."""
from __future__ import annotations

import numba as nb
import numpy as np

_opts = dict(nogil=True, cache=True)


@nb.njit(inline="always", **_opts)
def _d_cut(P, i, j, thr):
    s = abs(P[i, 24] - P[j, 24]) + abs(P[i, 25] - P[j, 25]) + abs(P[i, 26] - P[j, 26])
    for k in range(11, -1, -1):   # far points first: they differ most -> earlier exit
        dx = P[i, 2 * k] - P[j, 2 * k]
        dy = P[i, 2 * k + 1] - P[j, 2 * k + 1]
        s += np.sqrt(dx * dx + dy * dy)
        if s > thr:
            return s
    return s


@nb.njit(parallel=True, **_opts)
def _grid_pass(P, order, ukeys, ustart, cells, dims, thr_base, rad, fill, cnt_off, oi, oj, od):
    nc = len(ukeys)
    counts = np.zeros(nc, np.int64)
    for c in nb.prange(nc):
        cx = cells[order[ustart[c]], 0]
        cy = cells[order[ustart[c]], 1]
        cz = cells[order[ustart[c]], 2]
        myk = ukeys[c]
        pos = cnt_off[c] if fill else 0
        cntc = 0
        for ddx in range(-1, 2):
            for ddy in range(-1, 2):
                for ddz in range(-1, 2):
                    x = cx + ddx; y = cy + ddy; zc = cz + ddz
                    if x < 0 or y < 0 or zc < 0 or x >= dims[0] or y >= dims[1] or zc >= dims[2]:
                        continue
                    k2 = (x * dims[1] + y) * dims[2] + zc
                    if k2 < myk:
                        continue
                    # binary search k2
                    lo = 0; hi = nc
                    while lo < hi:
                        mid = (lo + hi) >> 1
                        if ukeys[mid] < k2:
                            lo = mid + 1
                        else:
                            hi = mid
                    if lo >= nc or ukeys[lo] != k2:
                        continue
                    for a in range(ustart[c], ustart[c + 1]):
                        i = order[a]
                        b0 = ustart[lo]
                        if k2 == myk:
                            b0 = a + 1
                        for b in range(b0, ustart[lo + 1]):
                            j = order[b]
                            thr = thr_base + rad[i] + rad[j]
                            dd = _d_cut(P, i, j, thr)
                            if dd <= thr:
                                if fill:
                                    oi[pos] = min(i, j); oj[pos] = max(i, j); od[pos] = dd
                                    pos += 1
                                cntc += 1
        counts[c] = cntc
    return counts


def radius_pairs_d(P: np.ndarray, thr: float, rad: np.ndarray | None = None):
    """All pairs i<j with d(P_i, P_j) <= thr + rad_i + rad_j. Returns (i, j, d)."""
    P = np.ascontiguousarray(P, dtype=np.float64)
    m = len(P)
    if rad is None:
        rad = np.zeros(m)
    if m < 2:
        e = np.zeros(0, np.int64)
        return e, e, np.zeros(0)
    r = float(thr + 2 * rad.max())
    mu = P.mean(0)
    rng = np.random.default_rng(0)
    sub = P[rng.choice(m, size=min(m, 20000), replace=False)] - mu
    _, _, Vt = np.linalg.svd(sub, full_matrices=False)
    Y = (P - mu) @ Vt[:3].T
    lo = Y.min(0)
    cells = np.floor((Y - lo) / r).astype(np.int64)
    dims = cells.max(0) + 1
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    order = np.argsort(keys, kind="stable").astype(np.int64)
    ukeys, ustart = np.unique(keys[order], return_index=True)
    ustart = np.append(ustart, m).astype(np.int64)
    ukeys = ukeys.astype(np.int64)
    e1 = np.zeros(1, np.int64); e2 = np.zeros(1)
    cnt = _grid_pass(P, order, ukeys, ustart, cells, dims.astype(np.int64), float(thr), rad, False,
                     np.zeros(len(ukeys), np.int64), e1, e1, e2)
    off = np.zeros(len(ukeys), np.int64)
    off[1:] = np.cumsum(cnt)[:-1]
    tot = int(cnt.sum())
    oi = np.empty(tot, np.int64); oj = np.empty(tot, np.int64); od = np.empty(tot)
    _grid_pass(P, order, ukeys, ustart, cells, dims.astype(np.int64), float(thr), rad, True, off, oi, oj, od)
    return oi, oj, od


@nb.njit(parallel=True, **_opts)
def _count_within(P, sample, thr, out):
    m = P.shape[0]
    for a in nb.prange(sample.shape[0]):
        i = sample[a]
        c = 0
        for j in range(m):
            if j != i and _d_cut(P, i, j, thr) <= thr:
                c += 1
        out[a] = c


def estimate_edges(P: np.ndarray, thr: float, sample: int = 1000, seed: int = 0) -> float:
    """Estimated number of pairs with d <= thr among the rows of P (uniform row sample)."""
    m = len(P)
    if m < 2:
        return 0.0
    rng = np.random.default_rng(seed)
    idx = rng.choice(m, size=min(sample, m), replace=False).astype(np.int64)
    out = np.empty(len(idx), np.int64)
    _count_within(np.ascontiguousarray(P), idx, float(thr), out)
    return float(out.mean()) * m / 2.0
