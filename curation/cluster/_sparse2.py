"""Sparse weighted UPGMA cut at tau (numba), slot-based adjacency.

Each tau-adjacent cluster pair owns one *slot* holding its sum of point-pair distances (exact,
or a lower bound stored as -S-1; NaN = dead). Each cluster has a row of (neighbour, slot)
entries; neighbours are resolved through union-find forwarding, so a merge never edits the
rows of its neighbours: the merged cluster reuses the slots of one side and kills the other's.
The heap holds each cluster's best candidate only."""
from __future__ import annotations

import numba as nb
import numpy as np

from ._kernels import dist_c, dist, _hpush, _hpop  # noqa: F401

_opts = dict(nogil=True, cache=True)


@nb.njit(inline="always", **_opts)
def _find(fwd, x):
    while fwd[x] != x:
        fwd[x] = fwd[fwd[x]]
        x = fwd[x]
    return x


@nb.njit(**_opts)
def _brute_sum(P, V, w, head, nxt, a, b):
    s = 0.0
    i = head[a]
    while i >= 0:
        j = head[b]
        while j >= 0:
            s += w[i] * w[j] * dist_c(P, V, i, P, V, j)
            j = nxt[j]
        i = nxt[i]
    return s


@nb.njit(**_opts)
def _best(x, pn, ps, pstart, plen, fwd, sval, size):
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
        if L < bk or (L == bk and Y < bn):
            bk = L; bn = Y; bs = s
    plen[x] = q - pstart[x]
    return bn, bk, bs


@nb.njit(**_opts)
def sparse_upgma(P, V, w, ei, ej, ed, tau):
    """Same contract as _sparse.sparse_upgma (exact average linkage of the weighted points
    cut at tau, given all point pairs with dist_c <= tau)."""
    m = P.shape[0]
    D = P.shape[1]
    E = len(ei)
    sval = np.empty(max(E, 1))
    deg = np.zeros(m, np.int64)
    for t in range(E):
        deg[ei[t]] += 1
        deg[ej[t]] += 1
    pstart = np.zeros(m, np.int64)
    pcap = np.maximum(deg, 1)
    for i in range(1, m):
        pstart[i] = pstart[i - 1] + pcap[i - 1]
    ptop = pstart[m - 1] + pcap[m - 1] if m > 0 else 0
    psz = max(16, int(ptop * 1.25) + 16)
    pn = np.empty(psz, np.int64)
    ps = np.empty(psz, np.int64)
    plen = np.zeros(m, np.int64)
    for t in range(E):
        i = ei[t]; j = ej[t]
        sval[t] = w[i] * w[j] * ed[t]
        if i == j:
            sval[t] = np.nan
            continue
        pn[pstart[i] + plen[i]] = j; ps[pstart[i] + plen[i]] = t; plen[i] += 1
        pn[pstart[j] + plen[j]] = i; ps[pstart[j] + plen[j]] = t; plen[j] += 1
    size = w.copy()
    fwd = np.arange(m)
    ver = np.zeros(m, np.int64)
    bver = np.zeros(m, np.int64)
    best_nb = -np.ones(m, np.int64)
    best_sl = -np.ones(m, np.int64)
    hcap = max(16, 2 * m)
    hkk = np.empty(hcap); ha = np.empty(hcap, np.int64); hb = np.empty(hcap, np.int64)
    hva = np.empty(hcap, np.int64); hvb = np.empty(hcap, np.int64)
    hs = 0
    for x in range(m):
        bn, bk, bs = _best(x, pn, ps, pstart, plen, fwd, sval, size)
        best_nb[x] = bn; best_sl[x] = bs
        if bn >= 0 and bk <= tau:
            hkk, ha, hb, hva, hvb, hs = _hpush(hkk, ha, hb, hva, hvb, hs, bk, x, bn, 0, 0)
    head = np.arange(m)
    tail = np.arange(m)
    nxt = -np.ones(m, np.int64)
    C = P.copy()
    stamp = -np.ones(m, np.int64)
    mslot = np.zeros(m, np.int64)
    mflag = np.zeros(m, np.int64)
    tmpX = np.empty(16, np.int64)
    tmpS = np.empty(16, np.int64)
    tmpL = np.empty(16)
    tmpD = np.empty(16, np.int64)
    n_merge = 0
    n_compact = 0
    n_res = 0
    res_pairs = 0.0
    while hs > 0:
        key0, a, b, va, vb, hs = _hpop(hkk, ha, hb, hva, hvb, hs)
        if key0 > tau:
            break
        if fwd[a] != a or fwd[b] != b or bver[a] != va or ver[b] != vb:
            continue
        slot = best_sl[a]
        val = sval[slot]
        if np.isnan(val):
            continue
        if val < 0.0:
            S = _brute_sum(P, V, w, head, nxt, a, b)
            n_res += 1
            res_pairs += size[a] * size[b]
            sval[slot] = S
            for x in (a, b):
                bn, bk, bs = _best(x, pn, ps, pstart, plen, fwd, sval, size)
                best_nb[x] = bn; best_sl[x] = bs
                bver[x] += 1
                if bn >= 0 and bk <= tau:
                    hkk, ha, hb, hva, hvb, hs = _hpush(hkk, ha, hb, hva, hvb, hs, bk, x, bn, bver[x], ver[bn])
            continue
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
            tmpL = np.empty(2 * need)
            tmpD = np.empty(2 * need, np.int64)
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
        nd = 0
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
            L = S / (nc * nX)
            if (not exact) and L >= tau:
                sval[s] = np.nan
                tmpD[nd] = X
                nd += 1
                continue
            sval[s] = S if exact else -S - 1.0
            tmpX[nq] = X; tmpS[nq] = s; tmpL[nq] = L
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
                a1 = np.empty(nsz, np.int64)
                a2 = np.empty(nsz, np.int64)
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
                n_compact += 1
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
        bver[c] += 1
        nxt[tail[c]] = head[o]
        tail[c] = tail[o]
        bk = np.inf; bn = -1; bs = -1
        for t in range(nq):
            if tmpL[t] < bk or (tmpL[t] == bk and tmpX[t] < bn):
                bk = tmpL[t]; bn = tmpX[t]; bs = tmpS[t]
        best_nb[c] = bn; best_sl[c] = bs
        if bn >= 0 and bk <= tau:
            hkk, ha, hb, hva, hvb, hs = _hpush(hkk, ha, hb, hva, hvb, hs, bk, c, bn, bver[c], ver[bn])
        # clusters whose best was c or o need a rescan (others cannot improve: averages)
        for t in range(nq + nd):
            X = tmpX[t] if t < nq else tmpD[t - nq]
            if best_nb[X] == c or best_nb[X] == o:
                bn, bk, bs = _best(X, pn, ps, pstart, plen, fwd, sval, size)
                best_nb[X] = bn; best_sl[X] = bs
                bver[X] += 1
                if bn >= 0 and bk <= tau:
                    hkk, ha, hb, hva, hvb, hs = _hpush(hkk, ha, hb, hva, hvb, hs, bk, X, bn, bver[X], ver[bn])
    root = np.empty(m, np.int64)
    for c in range(m):
        if fwd[c] == c:
            i = head[c]
            while i >= 0:
                root[i] = c
                i = nxt[i]
    return root, n_merge, n_res, res_pairs
