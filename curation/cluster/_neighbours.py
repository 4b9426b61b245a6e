"""Fixed-radius neighbour pairs under d (numba).

d is a sum of norms over blocks (12 future points of 2 coordinates, 3 scalars), so for any
direction u, |<u, dz>| <= max_k ||u_k|| * d (Hölder, the dual of that block norm). Scaling each
principal direction by 1 / max_k ||u_k|| therefore gives coordinates Y with |ΔY| <= d for every
pair: a grid on the first three (no pair is missed) and the max over six (a cheap rejection)
before d itself is computed with an early exit. For smooth paths a principal direction spreads
over the 12 points, so the scaled bound is ~sqrt(12) times tighter than the L2 norm's."""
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


@nb.njit(inline="always", **_opts)
def _lower(ys, lo, hi, v):
    """First index in [lo, hi) with ys[index] >= v (ys sorted on that range)."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if ys[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@nb.njit(parallel=True, **_opts)
def _grid_pass(P, Y, ys, order, ukeys, ustart, cells, dims, thr_base, rad, radmax, fill, c_lo, c_hi, cnt_off,
               oi, oj, od):
    """Pairs of the cells c_lo..c_hi-1 with their neighbour cells of equal or higher key.

    Within a cell the points are sorted by their first principal coordinate ``Y[:, 0]``, so the
    candidates of a point form one window found by binary search (a sweep); the 3-coordinate
    projection distance (<= the L2 norm <= d) rejects most of the rest before d is computed."""
    nc = c_hi - c_lo
    counts = np.zeros(nc, np.int64)
    for cc in nb.prange(nc):
        c = c_lo + cc
        cx = cells[order[ustart[c]], 0]
        cy = cells[order[ustart[c]], 1]
        cz = cells[order[ustart[c]], 2]
        myk = ukeys[c]
        pos = cnt_off[cc] if fill else 0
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
                    lo = _lower(ukeys, 0, len(ukeys), k2)
                    if lo >= len(ukeys) or ukeys[lo] != k2:
                        continue
                    e0 = ustart[lo]
                    e1 = ustart[lo + 1]
                    for a in range(ustart[c], ustart[c + 1]):
                        i = order[a]
                        hi_thr = thr_base + rad[i] + radmax
                        ya = Y[i, 0]
                        b0 = a + 1 if k2 == myk else _lower(ys, e0, e1, ya - hi_thr)
                        for b in range(b0, e1):
                            d0 = ys[b] - ya
                            if d0 > hi_thr:
                                break
                            j = order[b]
                            thr = thr_base + rad[i] + rad[j]
                            if abs(d0) > thr:
                                continue
                            far = False
                            for t in range(1, Y.shape[1]):
                                if abs(Y[j, t] - Y[i, t]) > thr:
                                    far = True
                                    break
                            if far:
                                continue
                            dd = _d_cut(P, i, j, thr)
                            if dd <= thr:
                                if fill:
                                    oi[pos] = min(i, j); oj[pos] = max(i, j); od[pos] = dd
                                    pos += 1
                                cntc += 1
        counts[cc] = cntc
    return counts


def bounding_directions(V: np.ndarray) -> np.ndarray:
    """Rows of V scaled so that |<u, a - b>| <= d(a, b) (block norm of each row <= 1)."""
    V = np.atleast_2d(np.asarray(V, dtype=np.float64))
    blocks = np.concatenate([np.sqrt(V[:, 0:24:2] ** 2 + V[:, 1:24:2] ** 2), np.abs(V[:, 24:27])], axis=1)
    return V / np.maximum(blocks.max(1, keepdims=True), 1e-300)


class Grid:
    """The grid of a point set on its first three bounding principal coordinates (cells of side
    thr + 2 max(rad)), points sorted by cell and,
    within a cell, by the first principal coordinate (``ys``, in that order)."""

    def __init__(self, P: np.ndarray, thr: float, rad: np.ndarray | None = None) -> None:
        self.P = P = np.ascontiguousarray(P, dtype=np.float64)
        m = len(P)
        self.rad = np.zeros(m) if rad is None else np.ascontiguousarray(rad, dtype=np.float64)
        self.thr = float(thr)
        r = float(thr + 2 * self.rad.max()) if m else float(thr)
        mu = P.mean(0)
        rng = np.random.default_rng(0)
        sub = P[rng.choice(m, size=min(m, 20000), replace=False)] - mu
        _, _, Vt = np.linalg.svd(sub, full_matrices=False)
        Y = np.ascontiguousarray((P - mu) @ bounding_directions(Vt[:6]).T)
        if Y.shape[1] < 3:
            Y = np.hstack([Y, np.zeros((m, 3 - Y.shape[1]))])
        lo = Y[:, :3].min(0)
        cells = np.floor((Y[:, :3] - lo) / r).astype(np.int64)
        dims = cells.max(0) + 1
        keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
        order = np.lexsort((Y[:, 0], keys)).astype(np.int64)
        ukeys, ustart = np.unique(keys[order], return_index=True)
        self.Y, self.cells, self.dims = Y, cells, dims.astype(np.int64)
        self.order = order
        self.ys = np.ascontiguousarray(Y[order, 0])
        self.ukeys = ukeys.astype(np.int64)
        self.ustart = np.append(ustart, m).astype(np.int64)

    @property
    def ncells(self) -> int:
        return len(self.ukeys)

    def pairs(self, c_lo: int = 0, c_hi: int | None = None):
        """(i, j, d) of the pairs found from cells c_lo..c_hi-1, in a fixed order."""
        c_hi = self.ncells if c_hi is None else c_hi
        args = (self.P, self.Y, self.ys, self.order, self.ukeys, self.ustart, self.cells, self.dims, self.thr,
                self.rad, float(self.rad.max()))
        e1 = np.zeros(1, np.int64); e2 = np.zeros(1)
        cnt = _grid_pass(*args, False, c_lo, c_hi, np.zeros(c_hi - c_lo, np.int64), e1, e1, e2)
        off = np.zeros(c_hi - c_lo, np.int64)
        off[1:] = np.cumsum(cnt)[:-1]
        tot = int(cnt.sum())
        oi = np.empty(tot, np.int64); oj = np.empty(tot, np.int64); od = np.empty(tot)
        _grid_pass(*args, True, c_lo, c_hi, off, oi, oj, od)
        return oi, oj, od

    def split(self, pieces: int) -> list[tuple[int, int]]:
        """Contiguous cell ranges of about equal work (points x points of the cell's stencil)."""
        sizes = np.diff(self.ustart).astype(np.float64)
        work = np.cumsum(sizes * sizes + sizes)
        cuts = np.searchsorted(work, work[-1] * np.arange(1, pieces) / pieces)
        bounds = np.unique(np.concatenate([[0], cuts, [self.ncells]]))
        return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def radius_pairs_d(P: np.ndarray, thr: float, rad: np.ndarray | None = None):
    """All pairs i<j with d(P_i, P_j) <= thr + rad_i + rad_j. Returns (i, j, d)."""
    if len(P) < 2:
        e = np.zeros(0, np.int64)
        return e, e, np.zeros(0)
    return Grid(P, thr, rad).pairs()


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
