"""Fixed-radius neighbour pairs under d (numba).

d is a sum of norms over blocks (12 future points of 2 coordinates, 3 scalars), so for any
direction u, |<u, dz>| <= max_k ||u_k|| * d (Hölder, the dual of that block norm). Scaling each
principal direction by 1 / max_k ||u_k|| therefore gives coordinates Y with |ΔY| <= d for every
pair: a grid on the first three (no pair is missed) and the max over six (a cheap rejection)
before d itself is computed with an early exit. For smooth paths a principal direction spreads
over the 12 points, so the scaled bound is ~sqrt(12) times tighter than the L2 norm's."""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numba as nb
import numpy as np

from .arrays import AnyArray, BoolArray, FloatArray, IntArray, Pairs


@nb.njit(inline="always", nogil=True, cache=True)
def _d_cut(P: FloatArray, i: int, j: int, thr: float) -> float:
    s: float = abs(P[i, 24] - P[j, 24]) + abs(P[i, 25] - P[j, 25]) + abs(P[i, 26] - P[j, 26])
    for k in range(11, -1, -1):   # far points first: they differ most -> earlier exit
        dx = P[i, 2 * k] - P[j, 2 * k]
        dy = P[i, 2 * k + 1] - P[j, 2 * k + 1]
        s += np.sqrt(dx * dx + dy * dy)
        if s > thr:
            return s
    return s


@nb.njit(inline="always", nogil=True, cache=True)
def _d_ref_cut(P: FloatArray, i: int, j: int, thr: float) -> float:
    """d with an early exit, summed in the order of ``kernels.dist`` (the reference's matrix): when
    it does not exit, the value is bit for bit the reference's."""
    s: float = 0.0
    for k in range(12):
        dx = P[i, 2 * k] - P[j, 2 * k]
        dy = P[i, 2 * k + 1] - P[j, 2 * k + 1]
        s += np.sqrt(dx * dx + dy * dy)
        if s > thr:
            return s
    s += abs(P[i, 24] - P[j, 24]) + abs(P[i, 25] - P[j, 25]) + abs(P[i, 26] - P[j, 26])
    return s


@nb.njit(inline="always", nogil=True, cache=True)
def _lower(ys: AnyArray, lo: int, hi: int, v: float) -> int:
    """First index in [lo, hi) with ys[index] >= v (ys sorted on that range)."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if ys[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@nb.njit(inline="always", nogil=True, cache=True)
def _far(Y: FloatArray, a: int, b: int, thr: float) -> bool:
    """Whether a bounding coordinate other than the first already puts a and b beyond thr."""
    for t in range(1, Y.shape[1]):
        if abs(Y[b, t] - Y[a, t]) > thr:
            return True
    return False


@nb.njit(inline="always", nogil=True, cache=True)
def _stencil(cells: IntArray, dims: IntArray, ukeys: IntArray, ustart: IntArray, a: int, myk: int, upper_only: bool,
             st0: IntArray, st1: IntArray, same: BoolArray) -> int:
    """The occupied cells around point ``a``'s cell (of key ``myk``), as ranges of sorted positions
    st0[q]..st1[q] (``same``: the point's own cell); only the cells of key >= myk when
    ``upper_only``. Returns their number."""
    ns = 0
    cx = cells[a, 0]
    cy = cells[a, 1]
    cz = cells[a, 2]
    for ddx in range(-1, 2):
        for ddy in range(-1, 2):
            for ddz in range(-1, 2):
                x = cx + ddx; y = cy + ddy; zc = cz + ddz
                if x < 0 or y < 0 or zc < 0 or x >= dims[0] or y >= dims[1] or zc >= dims[2]:
                    continue
                k2 = (x * dims[1] + y) * dims[2] + zc
                if upper_only and k2 < myk:
                    continue
                lo = _lower(ukeys, 0, len(ukeys), k2)
                if lo >= len(ukeys) or ukeys[lo] != k2:
                    continue
                st0[ns] = ustart[lo]; st1[ns] = ustart[lo + 1]; same[ns] = k2 == myk
                ns += 1
    return ns


# a candidate window at least this long is done in vectorised passes over the transposed rows
_VEC_MIN = 24


@nb.njit(inline="always", nogil=True, cache=True)
def _window_end(ys: FloatArray, lo: int, hi: int, ya: float, lim: float) -> int:
    """First b in [lo, hi) with ys[b] - ya > lim (the sweep's stopping test; ys sorted there)."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if ys[mid] - ya > lim:
            hi = mid
        else:
            lo = mid + 1
    return lo


@nb.njit(inline="always", nogil=True, cache=True)
def _window_point(P: FloatArray, PT: FloatArray, a: int, k: int, b0: int, b1: int, acc: FloatArray) -> None:
    """acc[t] += the distance of future point k of a and of b0 + t, over the window b0..b1-1."""
    ax = P[a, 2 * k]
    ay = P[a, 2 * k + 1]
    X = PT[2 * k, b0:b1]
    Yk = PT[2 * k + 1, b0:b1]
    for t in range(b1 - b0):
        dx = ax - X[t]
        dy = ay - Yk[t]
        acc[t] += np.sqrt(dx * dx + dy * dy)


@nb.njit(nogil=True, cache=True)
def _window_d(P: FloatArray, PT: FloatArray, ref_order: bool, a: int, b0: int, b1: int, acc: FloatArray) -> None:
    """acc[t] = d(a, b0 + t) for the window b0..b1-1, in vectorised passes over the transposed rows
    ``PT``, each summed in the scalar loop's order (the same value bit for bit, when that loop does
    not exit early). The columns are sliced to the window: with b0 as an offset in the index the
    loops did not vectorise."""
    L = b1 - b0
    a0 = P[a, 24]; a1 = P[a, 25]; a2 = P[a, 26]
    S0 = PT[24, b0:b1]; S1 = PT[25, b0:b1]; S2 = PT[26, b0:b1]
    if ref_order:
        for t in range(L):
            acc[t] = 0.0
        for k in range(12):
            _window_point(P, PT, a, k, b0, b1, acc)
        for t in range(L):
            acc[t] += abs(a0 - S0[t]) + abs(a1 - S1[t]) + abs(a2 - S2[t])
    else:
        for t in range(L):
            acc[t] = abs(a0 - S0[t]) + abs(a1 - S1[t]) + abs(a2 - S2[t])
        for k in range(11, -1, -1):
            _window_point(P, PT, a, k, b0, b1, acc)


@nb.njit(inline="always", nogil=True, cache=True)
def _dense(Y: FloatArray, rad: FloatArray, thr_base: float, a: int, b0: int, b1: int) -> bool:
    """Whether most of the window's first candidates pass the bounding coordinates (then the
    window is done vectorised: in the stopped-vehicle blob they reject nothing)."""
    n = 0
    e = min(b1, b0 + 16)
    for b in range(b0, e):
        thr = thr_base + rad[a] + rad[b]
        if not (abs(Y[b, 0] - Y[a, 0]) > thr or _far(Y, a, b, thr)):
            n += 1
    return 2 * n >= e - b0


@nb.njit(nogil=True, cache=True)
def _grid_fill(P: FloatArray, PT: FloatArray, Y: FloatArray, order: IntArray, ukeys: IntArray, ustart: IntArray,
               cells: IntArray, dims: IntArray, thr_base: float, rad: FloatArray, radmax: float, a_from: int, p_hi: int,
               ref_order: bool, oi: IntArray, oj: IntArray, od: FloatArray, pos: int) -> tuple[int, int]:
    """The pass of :func:`_grid_block` from sorted position ``a_from``, writing pairs at ``pos`` of
    the output arrays. It stops before a position whose candidates might not fit; returns (pairs
    written so far, the next position to do: ``p_hi`` when done). The arrays are never replaced
    here: growing them inside the pair loop made the loop about 2-3× slower. A long candidate
    window (the stopped-vehicle blob, where the bounding coordinates reject nothing) is done by
    :func:`_window_d`: the same pairs and the same d."""
    ys = Y[:, 0]
    cap = oi.shape[0]
    st0 = np.empty(27, np.int64)      # stencil of the current cell: candidate ranges
    st1 = np.empty(27, np.int64)
    same = np.zeros(27, np.bool_)
    big = 1
    for c in range(len(ustart) - 1):
        big = max(big, ustart[c + 1] - ustart[c])
    acc = np.empty(big)
    ns = 0
    room = 0                          # candidates of any point of the current cell, at most
    c = _lower(ustart, 0, len(ustart), a_from + 1) - 1      # cell of position a_from
    cur = -1
    for a in range(a_from, p_hi):
        while ustart[c + 1] <= a:
            c += 1
        if c != cur:
            cur = c
            ns = _stencil(cells, dims, ukeys, ustart, ustart[c], ukeys[c], True, st0, st1, same)
            room = 0
            for q in range(ns):
                room += st1[q] - st0[q]
        if pos + room > cap:
            return pos, a
        hi_thr = thr_base + rad[a] + radmax
        ya = ys[a]
        for q in range(ns):
            e1 = st1[q]
            b0 = a + 1 if same[q] else _lower(ys, st0[q], e1, ya - hi_thr)
            if e1 - b0 >= _VEC_MIN:
                b1 = _window_end(ys, b0, e1, ya, hi_thr)
                if b1 - b0 >= _VEC_MIN and _dense(Y, rad, thr_base, a, b0, b1):
                    _window_d(P, PT, ref_order, a, b0, b1, acc)
                    i = order[a]
                    for t in range(b1 - b0):
                        b = b0 + t
                        dd = acc[t]
                        thr = thr_base + rad[a] + rad[b]
                        # the scalar loop's tests; d first, it rejects the most here
                        if dd <= thr and not (abs(ys[b] - ya) > thr or _far(Y, a, b, thr)):
                            j = order[b]
                            oi[pos] = min(i, j); oj[pos] = max(i, j); od[pos] = dd
                            pos += 1
                    continue
            for b in range(b0, e1):
                d0 = ys[b] - ya
                if d0 > hi_thr:
                    break
                thr = thr_base + rad[a] + rad[b]
                if abs(d0) > thr or _far(Y, a, b, thr):
                    continue
                dd = _d_ref_cut(P, a, b, thr) if ref_order else _d_cut(P, a, b, thr)
                if dd <= thr:
                    i = order[a]
                    j = order[b]
                    oi[pos] = min(i, j); oj[pos] = max(i, j); od[pos] = dd
                    pos += 1
    return pos, p_hi


@nb.njit(nogil=True, cache=True)
def _grid_block(P: FloatArray, PT: FloatArray, Y: FloatArray, order: IntArray, ukeys: IntArray, ustart: IntArray,
                cells: IntArray, dims: IntArray, thr_base: float, rad: FloatArray, radmax: float, p_lo: int, p_hi: int,
                cap: int, ref_order: bool) -> Pairs:
    """Pairs (i < j, d) of the points at sorted positions p_lo..p_hi-1 with the points after them
    in their own cell and in the neighbour cells of higher key, in one pass on one thread (the
    output grows by doubling from ``cap``). Ordered by position, then neighbour cell: any split
    of the positions into ranges gives the same pairs in the same order once concatenated.

    ``P``, ``Y``, ``cells`` and ``rad`` are in sorted order (row a = point ``order[a]``), so the
    inner loop reads memory in sequence. Within a cell the points are sorted by their first
    bounding coordinate ``Y[:, 0]``, so the candidates of a point form one window found by binary
    search (a sweep); the other bounding coordinates (each <= d) reject most of the rest before d
    is computed with an early exit. ``ref_order``: d is summed as the reference sums it (far points
    first exits sooner, but then the value differs from the reference's in the last bits)."""
    cap = max(cap, 16)
    oi = np.empty(cap, np.int64)
    oj = np.empty(cap, np.int64)
    od = np.empty(cap)
    pos = 0
    a = p_lo
    while a < p_hi:
        pos, a = _grid_fill(P, PT, Y, order, ukeys, ustart, cells, dims, thr_base, rad, radmax, a, p_hi, ref_order,
                            oi, oj, od, pos)
        if a < p_hi:      # grow: at least doubled, and room for the next point's candidates
            n2 = max(2 * oi.shape[0], pos + len(order))
            t1 = np.empty(n2, np.int64); t1[:pos] = oi[:pos]; oi = t1
            t2 = np.empty(n2, np.int64); t2[:pos] = oj[:pos]; oj = t2
            t3 = np.empty(n2); t3[:pos] = od[:pos]; od = t3
    return oi[:pos].copy(), oj[:pos].copy(), od[:pos].copy()


def bounding_directions(V: np.ndarray) -> FloatArray:
    """Rows of V scaled so that |<u, a - b>| <= d(a, b) (block norm of each row <= 1)."""
    V = np.atleast_2d(np.asarray(V, dtype=np.float64))
    blocks = np.concatenate([np.sqrt(V[:, 0:24:2] ** 2 + V[:, 1:24:2] ** 2), np.abs(V[:, 24:27])], axis=1)
    out: FloatArray = V / np.maximum(blocks.max(1, keepdims=True), 1e-300)
    return out


class Grid:
    """The grid of a point set on its first three bounding principal coordinates (cells of side
    thr + 2 max(rad)), points sorted by cell and, within a cell, by the first principal
    coordinate. The points, their coordinates, cells and radii are kept in that sorted order
    (``order[a]`` is the point at position a)."""

    def __init__(self, P: np.ndarray, thr: float, rad: np.ndarray | None = None) -> None:
        P = np.ascontiguousarray(P, dtype=np.float64)
        m = len(P)
        rad = np.zeros(m) if rad is None else np.ascontiguousarray(rad, dtype=np.float64)
        self.thr = float(thr)
        self.radmax = float(rad.max()) if m else 0.0
        r = float(thr + 2 * self.radmax)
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
        self.P = P[order]
        self.Y = Y[order]
        # the same rows transposed, for the vectorised candidate windows
        self.PT = np.ascontiguousarray(self.P.T)
        self.cells = cells[order]
        self.rad = rad[order]
        self.dims = dims.astype(np.int64)
        self.order = order
        self.ukeys = ukeys.astype(np.int64)
        self.ustart = np.append(ustart, m).astype(np.int64)
        #: no point has a radius: the pair distances are computed as the reference computes them
        #: (``reference_distances``), so they need no second pass
        self.reference_distances = self.radmax == 0.0

    @property
    def ncells(self) -> int:
        return len(self.ukeys)

    def pairs(self, p_lo: int = 0, p_hi: int | None = None) -> Pairs:
        """(i, j, d) of the pairs found from the sorted positions p_lo..p_hi-1, on one thread."""
        p_hi = len(self.order) if p_hi is None else p_hi
        return _grid_block(self.P, self.PT, self.Y, self.order, self.ukeys, self.ustart, self.cells, self.dims,
                           self.thr, self.rad, self.radmax, int(p_lo), int(p_hi), 8 * max(p_hi - p_lo, 1),
                           self.reference_distances)

    def pairs_threaded(self, threads: int | None = None) -> Pairs:
        """All pairs, the position ranges of :meth:`split` run in threads (the kernel releases the
        GIL), concatenated in order: the same arrays as :meth:`pairs`."""
        threads = threads or nb.get_num_threads()
        pieces = self.split(8 * threads) if threads > 1 else [(0, len(self.order))]
        if len(pieces) == 1:
            return self.pairs()
        with ThreadPoolExecutor(max_workers=threads) as pool:
            parts = list(pool.map(lambda pr: self.pairs(*pr), pieces))
        return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                np.concatenate([p[2] for p in parts]))

    def split(self, pieces: int) -> list[tuple[int, int]]:
        """Contiguous ranges of sorted positions of about equal work (a point's work: the points
        after it in its cell, which it is compared with), so one dense cell can be split."""
        m = len(self.order)
        cell_end = np.repeat(self.ustart[1:], np.diff(self.ustart))
        work = np.cumsum((cell_end - np.arange(m)).astype(np.float64))
        cuts = np.searchsorted(work, work[-1] * np.arange(1, pieces) / pieces)
        bounds = np.unique(np.concatenate([[0], cuts, [m]]))
        return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def radius_pairs_d(P: np.ndarray, thr: float, rad: np.ndarray | None = None) -> Pairs:
    """All pairs i<j with d(P_i, P_j) <= thr + rad_i + rad_j. Returns (i, j, d)."""
    if len(P) < 2:
        e = np.zeros(0, np.int64)
        return e, e, np.zeros(0)
    return Grid(P, thr, rad).pairs_threaded()


@nb.njit(parallel=True, nogil=True, cache=True)
def _grid_count(P: FloatArray, Y: FloatArray, ukeys: IntArray, ustart: IntArray, cells: IntArray, dims: IntArray, thr: float,
                pos: IntArray, out: IntArray) -> None:
    """For each sorted position in ``pos``: the number of other points within d <= thr, over the
    full 27-cell stencil (the same count as a comparison with every point: the bounding
    coordinates reject no pair within thr, and d is computed as :func:`_count_within` does)."""
    for q in nb.prange(len(pos)):
        st0 = np.empty(27, np.int64)
        st1 = np.empty(27, np.int64)
        same = np.zeros(27, np.bool_)
        a = pos[q]
        ns = _stencil(cells, dims, ukeys, ustart, a, -1, False, st0, st1, same)
        ya = Y[a, 0]
        cnt = 0
        for r in range(ns):
            e1 = st1[r]
            for b in range(_lower(Y[:, 0], st0[r], e1, ya - thr), e1):
                if Y[b, 0] - ya > thr:
                    break
                if b != a and not _far(Y, a, b, thr) and _d_cut(P, a, b, thr) <= thr:
                    cnt += 1
        out[q] = cnt


@nb.njit(parallel=True, nogil=True, cache=True)
def _count_within(P: FloatArray, sample: IntArray, thr: float, out: IntArray) -> None:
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
    if m <= 20 * len(idx):   # small sets: compare with every point
        _count_within(np.ascontiguousarray(P), idx, float(thr), out)
    else:                    # the same counts from a grid (7x less time at 200k points)
        g = Grid(P, thr)
        where = np.empty(m, np.int64)
        where[g.order] = np.arange(m)
        _grid_count(g.P, g.Y, g.ukeys, g.ustart, g.cells, g.dims, float(thr), where[idx], out)
    return float(out.mean()) * m / 2.0
