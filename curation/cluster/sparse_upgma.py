"""Sparse weighted UPGMA cut at tau (numba), slot-based adjacency, nearest-neighbour chain.

Each tau-adjacent cluster pair owns one *slot* holding its sum of point-pair distances (exact,
or a lower bound stored as -S-1; NaN = dead). Each cluster has a row of (neighbour, slot)
entries; neighbours are resolved through union-find forwarding, so a merge never edits the
rows of its neighbours: the merged cluster reuses the slots of one side and kills the other's.

Merge order: the nearest-neighbour chain. Average linkage is reducible (the distance of a merged
cluster to a third is the size-weighted mean of its parts' distances, never below the smaller),
so merging reciprocal nearest neighbours as the chain meets them builds the same dendrogram as
always merging the globally closest pair, and the same merges at height <= tau. Pairs above tau
are not tracked (capping them keeps the linkage reducible). A chain step scans one row. The
global-order version rescanned every neighbour whose best partner had merged, which is cubic in a
dense clique such as the stopped-vehicle states. Lower bounds are resolved by brute force before a
pair is acted on, so every decision is taken on exact averages."""
from __future__ import annotations

import numba as nb
import numpy as np

from .arrays import FloatArray, Int32Array, IntArray
from .layout import DIM, N_SPREAD
from .kernels import _block_sum, _small, dist, dist_c, range_sum

#: the rows a merge loop starts from (:func:`build_rows`): pstart, pcap, plen, pn, ps
Rows = tuple[IntArray, IntArray, IntArray, Int32Array, Int32Array]
#: (root point of each point's cluster, merges, lower bounds resolved, point pairs summed for them)
SparseOut = tuple[IntArray, int, int, float]


@nb.njit(inline="always", nogil=True, cache=True)
def _find(fwd: IntArray, x: int) -> int:
    while fwd[x] != x:
        fwd[x] = fwd[fwd[x]]
        x = fwd[x]
    return x


@nb.njit(nogil=True, cache=True)
def _brute_sum(U: FloatArray, VU: FloatArray, wU: FloatArray, ss: IntArray, spread: bool, head: IntArray,
               nxt: IntArray, a: int, b: int, acc: FloatArray, T: FloatArray) -> float:
    """Sum of member-pair distances of clusters a and b: over their points (head / nxt), and
    over each point's member rows ``U[ss[i]:ss[i + 1]]`` (weights ``wU``). With ``spread``: spreads
    ``VU`` and the blob distance; else the plain distance, summed by :func:`range_sum` (``acc``,
    ``T``: its scratch)."""
    s = 0.0
    i = head[a]
    while i >= 0:
        j = head[b]
        while j >= 0:
            if spread:
                for x in range(ss[i], ss[i + 1]):
                    for y in range(ss[j], ss[j + 1]):
                        s += wU[x] * wU[y] * dist_c(U, VU, x, U, VU, y)
            else:
                s = range_sum(U, wU, ss[i], ss[i + 1], U, wU, ss[j], ss[j + 1], s, acc, T)
            j = nxt[j]
        i = nxt[i]
    return s


@nb.njit(nogil=True, cache=True)
def _gather(U: FloatArray, wU: FloatArray, ss: IntArray, head: IntArray, nxt: IntArray, a: int, G: FloatArray,
            g: FloatArray) -> tuple[FloatArray, FloatArray, int]:
    """Copy the member rows of cluster a (its points' ranges, in chain order) into G / g, grown if
    needed. Returns (G, g, rows)."""
    r = 0
    i = head[a]
    while i >= 0:
        r += ss[i + 1] - ss[i]
        i = nxt[i]
    if r > G.shape[0]:
        G = np.empty((max(r, 2 * G.shape[0]), U.shape[1]))
        g = np.empty(G.shape[0])
    q = 0
    i = head[a]
    while i >= 0:
        for x in range(ss[i], ss[i + 1]):
            for c in range(U.shape[1]):
                G[q, c] = U[x, c]
            g[q] = wU[x]
            q += 1
        i = nxt[i]
    return G, g, r


@nb.njit(nogil=True, cache=True)
def _rows_of(ss: IntArray, head: IntArray, nxt: IntArray, a: int) -> int:
    """The number of member rows of cluster a."""
    r = 0
    i = head[a]
    while i >= 0:
        r += ss[i + 1] - ss[i]
        i = nxt[i]
    return r


@nb.njit(nogil=True, cache=True)
def _gather_t(U: FloatArray, wU: FloatArray, ss: IntArray, head: IntArray, nxt: IntArray, a: int, r: int,
              TB: FloatArray, g: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Cluster a's ``r`` member rows (as :func:`_gather` orders them) transposed into TB: row q,
    coordinate c at c r + q (the layout of :func:`kernels._block_sum`); weights into g. Both grown
    if needed. Returns (TB, g)."""
    if DIM * r > TB.shape[0]:
        TB = np.empty(max(DIM * r, 2 * TB.shape[0]))
    if r > g.shape[0]:
        g = np.empty(max(r, 2 * g.shape[0]))
    q = 0
    i = head[a]
    while i >= 0:
        for x in range(ss[i], ss[i + 1]):
            for c in range(U.shape[1]):
                TB[c * r + q] = U[x, c]
            g[q] = wU[x]
            q += 1
        i = nxt[i]
    return TB, g


@nb.njit(nogil=True, cache=True)
def _nearest(x: int, prev: int, pn: Int32Array, ps: Int32Array, pstart: IntArray, plen: IntArray, fwd: IntArray,
             sval: FloatArray, size: FloatArray) -> tuple[int, float, int]:
    """x's closest neighbour by (lower-bound) average: (neighbour, key, slot). Ties go to
    ``prev``, the chain element below x, then to the smaller id. Compacts x's row."""
    bk = np.inf
    bn = -1
    bs = -1
    q = pstart[x]
    for t in range(pstart[x], pstart[x] + plen[x]):
        s = ps[t]
        v = sval[s]
        if np.isnan(v):
            continue
        Y = _find(fwd, pn[t])
        pn[q] = Y
        ps[q] = s
        q += 1
        S = v if v >= 0.0 else -v - 1.0
        L = S / (size[x] * size[Y])
        if L < bk or (L == bk and bn != prev and (Y == prev or Y < bn)):
            bk = L; bn = Y; bs = s
    plen[x] = q - pstart[x]
    return bn, bk, bs


@nb.njit(parallel=True, cache=True)
def _rows(ei: IntArray, ej: IntArray, m: int, T: int) -> Rows:
    """The adjacency rows of the edges, built on all threads: each thread counts its range of
    edges per point, then writes them at its own offsets (the order of a serial pass).
    Returns (pstart, pcap, plen, pn, ps): row x is pn/ps[pstart[x]:pstart[x] + plen[x]]
    (neighbour, slot = edge index), with capacity pcap[x]; the pool has 25 % room to grow."""
    E = len(ei)
    cnt = np.zeros((T, m), np.int64)
    for t in nb.prange(T):
        for e in range(E * t // T, E * (t + 1) // T):
            i = ei[e]; j = ej[e]
            if i != j:
                cnt[t, i] += 1
                cnt[t, j] += 1
    pstart = np.zeros(m, np.int64)
    pcap = np.ones(m, np.int64)
    plen = np.zeros(m, np.int64)
    top = 0
    for x in range(m):
        pstart[x] = top
        d = 0
        for t in range(T):
            c = cnt[t, x]
            cnt[t, x] = top + d     # this thread's first position in row x
            d += c
        plen[x] = d
        pcap[x] = max(d, 1)
        top += pcap[x]
    psz = max(16, int(top * 1.25) + 16)
    # neighbour and slot ids in 32 bits: the rows are most of the memory traffic (memory bounds
    # the edges far below 2**31: that many would need > 100 GB)
    pn = np.empty(psz, np.int32)
    ps = np.empty(psz, np.int32)
    for t in nb.prange(T):
        for e in range(E * t // T, E * (t + 1) // T):
            i = ei[e]; j = ej[e]
            if i != j:
                q = cnt[t, i]; pn[q] = j; ps[q] = e; cnt[t, i] = q + 1
                q = cnt[t, j]; pn[q] = i; ps[q] = e; cnt[t, j] = q + 1
    return pstart, pcap, plen, pn, ps


def build_rows(ei: np.ndarray, ej: np.ndarray, m: int) -> Rows:
    """The rows :func:`sparse_upgma` starts from (parallel; call it outside other threads)."""
    if len(ei) >= 2**31 - 1 or m >= 2**31 - 1:
        raise ValueError("sparse_upgma: more than 2**31 - 1 points or edges")
    threads = max(1, min(nb.get_num_threads(), len(ei) // 100_000 + 1))
    return _rows(np.asarray(ei, np.int64), np.asarray(ej, np.int64), int(m), threads)


@nb.njit(nogil=True, cache=True)
def _point_sums(w: FloatArray, ei: IntArray, ej: IntArray, ed: FloatArray) -> FloatArray:
    out = np.empty(len(ei))
    for t in range(len(ei)):
        out[t] = np.nan if ei[t] == ej[t] else w[ei[t]] * w[ej[t]] * ed[t]
    return out


def sparse_upgma(P: FloatArray, V: FloatArray, w: np.ndarray, ei: np.ndarray, ej: np.ndarray, ed: np.ndarray, tau: float,
                 rows: Rows | None = None) -> SparseOut:
    """Exact average linkage of the weighted points ``P`` (weights ``w``, spreads ``V``) cut at
    ``tau``, given every point pair with dist_c <= tau (``ei``, ``ej``, ``ed``); ``rows``: from
    :func:`build_rows` (built here if not given).

    Returns (root point of each point's cluster, merges, lower bounds resolved, point pairs
    summed to resolve them)."""
    if rows is None:
        rows = build_rows(ei, ej, len(P))
    ei = np.asarray(ei, np.int64); ej = np.asarray(ej, np.int64)
    w = np.asarray(w, np.float64)
    sums = _point_sums(w, ei, ej, np.asarray(ed, np.float64))
    ss = np.arange(len(P) + 1, dtype=np.int64)
    return _upgma(P, w, ei, ej, sums, P, V, w, ss, True, float(tau), *rows)


def sparse_upgma_members(C: FloatArray, W: np.ndarray, ei: np.ndarray, ej: np.ndarray, sums: FloatArray, U: FloatArray,
                         wU: np.ndarray, ss: np.ndarray, tau: float, rows: Rows | None = None) -> SparseOut:
    """:func:`sparse_upgma` on nodes that are groups of rows: node x holds ``U[ss[x]:ss[x + 1]]``
    (weights ``wU``; weight ``W[x]``, weighted centroid ``C[x]``), ``sums`` the exact sums of
    member-pair distances of the edges (NaN for a self edge; ``sums`` is used as the slot array
    and overwritten). Every node pair with average member distance <= tau must be an edge (the
    centroid distance bounds it below, so pairs with centroids within tau are enough). Lower
    bounds are resolved by brute force over the member rows, so the cut is exact UPGMA of the
    rows started from this grouping. Returns what :func:`sparse_upgma` does."""
    if rows is None:
        rows = build_rows(ei, ej, len(C))
    VU = np.zeros((1, N_SPREAD))
    return _upgma(C, np.asarray(W, np.float64), np.asarray(ei, np.int64), np.asarray(ej, np.int64), sums,
                  U, VU, np.asarray(wU, np.float64), np.asarray(ss, np.int64), False, float(tau), *rows)


@nb.njit(nogil=True, cache=True)
def _upgma(P: FloatArray, w: FloatArray, ei: IntArray, ej: IntArray, sval: FloatArray, U: FloatArray,  # noqa: C901 — long: the numba merge loop (nearest pair, merge, row update) stays one compiled loop
           VU: FloatArray, wU: FloatArray, ss: IntArray, spread: bool, tau: float, pstart: IntArray, pcap: IntArray,
           plen: IntArray, pn: Int32Array, ps: Int32Array) -> SparseOut:
    m = P.shape[0]
    D = P.shape[1]
    E = len(ei)
    if E == 0:
        sval = np.empty(1)
    big = 1
    for x in range(len(ss) - 1):
        big = max(big, ss[x + 1] - ss[x])
    acc = np.empty(big)
    T = np.empty(DIM * big if not spread else 1)
    # member rows of the two clusters of a resolution, gathered contiguous (plain distance only)
    GA = np.empty((16, U.shape[1]))
    gA = np.empty(16)
    GB = np.empty((16, U.shape[1]))
    gB = np.empty(16)
    ptop = pstart[m - 1] + pcap[m - 1] if m > 0 else 0
    size = w.copy()
    fwd = np.arange(m)
    done = np.zeros(m, np.bool_)          # no neighbour within tau, now or after any later merge
    head = np.arange(m)
    tail = np.arange(m)
    nxt = -np.ones(m, np.int64)
    C = P.copy()
    stamp = -np.ones(m, np.int64)
    mslot = np.zeros(m, np.int64)
    mflag = np.zeros(m, np.int64)
    tmpX = np.empty(16, np.int64)
    tmpS = np.empty(16, np.int64)
    chain = np.empty(max(m, 1), np.int64)
    # the step into each chain element: its linkage from the element below and that pair's slot
    chain_key = np.empty(max(m, 1))
    chain_slot = np.empty(max(m, 1), np.int64)
    # each cluster's nearest neighbour as last scanned: (neighbour, slot, key, neighbour's version).
    # It stays the nearest until one of the two merges (reducibility: a merged cluster is never
    # closer to a third than the nearer of its parts; a deferred part is bounded below by tau) or
    # the pair's lower bound is resolved (the key then differs); a cluster's version changes when
    # it merges.
    c_nn = -np.ones(m, np.int64)
    c_slot = np.zeros(m, np.int64)
    c_key = np.zeros(m)
    c_ver = np.zeros(m, np.int64)
    ver = np.zeros(m, np.int64)
    todo = np.empty(max(m, 1), np.int64)  # merged clusters, to start a chain from
    ntodo = 0
    n_merge = 0
    n_res = 0
    res_pairs = 0.0
    start = 0
    cl = 0
    while True:
        if cl == 0:
            # a new chain: from a merged cluster not yet done, else from the next untouched point
            while ntodo > 0 and (fwd[todo[ntodo - 1]] != todo[ntodo - 1] or done[todo[ntodo - 1]]):
                ntodo -= 1
            if ntodo > 0:
                ntodo -= 1
                chain[0] = todo[ntodo]
            else:
                while start < m and (fwd[start] != start or done[start]):
                    start += 1
                if start == m:
                    break
                chain[0] = start
            cl = 1
        a = chain[cl - 1]
        prev = chain[cl - 2] if cl >= 2 else -1
        b = -1
        key = np.inf
        slot = -1
        y = c_nn[a]
        if y >= 0 and fwd[y] == y and ver[y] == c_ver[a]:
            v = sval[c_slot[a]]
            if not np.isnan(v):
                L = (v if v >= 0.0 else -v - 1.0) / (size[a] * size[y])
                if L == c_key[a]:
                    b = y; key = L; slot = c_slot[a]
        if b < 0:
            b, key, slot = _nearest(a, prev, pn, ps, pstart, plen, fwd, sval, size)
            if b >= 0:
                c_nn[a] = b; c_slot[a] = slot; c_key[a] = key; c_ver[a] = ver[b]
        if prev >= 0 and b != prev and key >= chain_key[cl - 1]:
            # a tie with the element below (its key is a's linkage to it): ties go to it
            b = prev; key = chain_key[cl - 1]; slot = chain_slot[cl - 1]
        if b < 0 or key > tau:
            done[a] = True    # reducibility: no later merge brings a within tau
            cl -= 1
            continue
        if sval[slot] < 0.0:
            # a lower bound in front: sum the pair exactly, then look again
            if spread:
                sval[slot] = _brute_sum(U, VU, wU, ss, spread, head, nxt, a, b, acc, T)
            else:
                # both clusters' member rows gathered contiguous, the larger one transposed: one
                # vectorised block sum with the larger as the inner loop
                xa = a; xb = b
                ra = _rows_of(ss, head, nxt, xa)
                rb = _rows_of(ss, head, nxt, xb)
                if ra > rb:
                    xa, xb = xb, xa
                    ra, rb = rb, ra
                GA, gA, ra = _gather(U, wU, ss, head, nxt, xa, GA, gA)
                if rb > acc.shape[0]:
                    acc = np.empty(max(rb, 2 * acc.shape[0]))
                    T = np.empty(DIM * acc.shape[0])
                if _small(ra, rb):
                    GB, gB, rb = _gather(U, wU, ss, head, nxt, xb, GB, gB)
                    sval[slot] = range_sum(GA, gA, 0, ra, GB, gB, 0, rb, 0.0, acc, T)
                else:
                    T, gB = _gather_t(U, wU, ss, head, nxt, xb, rb, T, gB)
                    sval[slot] = _block_sum(GA, gA, 0, ra, T[:DIM * rb], 0, gB, 0, rb, 0.0, acc)
            n_res += 1
            res_pairs += size[a] * size[b]
            continue
        if b != prev:
            chain[cl] = b
            chain_key[cl] = key
            chain_slot[cl] = slot
            cl += 1
            continue
        # a and b are reciprocal nearest neighbours at an exact height <= tau: merge them
        cl -= 2
        if plen[a] >= plen[b]:
            c = a; o = b
        else:
            c = b; o = a
        n_merge += 1
        sc = size[c]; so = size[o]
        nc = sc + so
        sval[slot] = np.nan
        need = plen[c] + plen[o]
        if tmpX.shape[0] < need:
            tmpX = np.empty(2 * need, np.int64)
            tmpS = np.empty(2 * need, np.int64)
        q = 0
        for r in range(2):
            x_ = c if r == 0 else o
            for t in range(pstart[x_], pstart[x_] + plen[x_]):
                s = ps[t]
                v = sval[s]
                if np.isnan(v):
                    continue
                X = _find(fwd, pn[t])
                if X == c or X == o:
                    sval[s] = np.nan
                    continue
                if stamp[X] != n_merge:
                    stamp[X] = n_merge
                    mslot[X] = s
                    mflag[X] = 1 << r
                    tmpX[q] = X
                    q += 1
                else:
                    # X adjacent to both: add o's sum into c's slot, kill o's slot
                    s0 = mslot[X]
                    v0 = sval[s0]
                    ex = v0 >= 0.0 and v >= 0.0
                    S = (v0 if v0 >= 0.0 else -v0 - 1.0) + (v if v >= 0.0 else -v - 1.0)
                    sval[s0] = S if ex else -S - 1.0
                    sval[s] = np.nan
                    mflag[X] = 3
        nq = 0
        for t in range(q):
            X = tmpX[t]
            s = mslot[X]
            v = sval[s]
            nX = size[X]
            S = v if v >= 0.0 else -v - 1.0
            exact = v >= 0.0
            f = mflag[X]
            if f == 1:      # only c had an entry: o's part is missing (> tau, >= centroid)
                S += max(tau, dist(C, o, C, X)) * so * nX
                exact = False
            elif f == 2:    # only o
                S += max(tau, dist(C, c, C, X)) * sc * nX
                exact = False
            if (not exact) and S / (nc * nX) >= tau:
                sval[s] = np.nan    # the average is above tau: never merged
                continue
            sval[s] = S if exact else -S - 1.0
            tmpX[nq] = X; tmpS[nq] = s
            nq += 1
        # new row of c
        if pcap[c] < nq:
            ncap = max(4, (3 * nq) // 2)
            if ptop + ncap > pn.shape[0]:
                # compact the pool: copy only the rows of live clusters (c's old row is
                # superseded by tmpX/tmpS); grow only if the live rows need it
                plen[o] = 0
                live = ncap
                for x in range(m):
                    if fwd[x] == x and x != c:
                        live += plen[x]
                nsz = max(pn.shape[0], (3 * live) // 2 + 16)
                a1 = np.empty(nsz, np.int32)
                a2 = np.empty(nsz, np.int32)
                top = 0
                for x in range(m):
                    if fwd[x] == x and x != c:
                        L0 = plen[x]
                        a1[top:top + L0] = pn[pstart[x]:pstart[x] + L0]
                        a2[top:top + L0] = ps[pstart[x]:pstart[x] + L0]
                        pstart[x] = top
                        pcap[x] = L0
                        top += L0
                pn = a1
                ps = a2
                ptop = top
            pstart[c] = ptop; pcap[c] = ncap; ptop += ncap
        for t in range(nq):
            pn[pstart[c] + t] = tmpX[t]
            ps[pstart[c] + t] = tmpS[t]
        plen[c] = nq
        plen[o] = 0
        for k in range(D):
            C[c, k] = (sc * C[c, k] + so * C[o, k]) / nc
        fwd[o] = c
        size[c] = nc
        ver[c] += 1
        c_nn[c] = -1
        nxt[tail[c]] = head[o]
        tail[c] = tail[o]
        todo[ntodo] = c
        ntodo += 1
    root = np.empty(m, np.int64)
    for c in range(m):
        if fwd[c] == c:
            i = head[c]
            while i >= 0:
                root[i] = c
                i = nxt[i]
    return root, n_merge, n_res, res_pairs
