"""numba kernels (distance blocks, sparse weighted UPGMA)."""
from __future__ import annotations

import numba as nb
import math
from typing import SupportsIndex

import numpy as np

from .arrays import BoolArray, FloatArray, IntArray
from .layout import A_COL, DIM, H_COL, N_POINTS, N_SCALARS, N_SPREAD, V_COL

#: a bisection tree (:func:`snap_tree_full`): row permutation, then per node start, end, max d-radius,
#: terminal, left and right child
Tree = tuple[IntArray, IntArray, IntArray, FloatArray, BoolArray, IntArray, IntArray]


@nb.njit(inline="always", nogil=True, cache=True, fastmath=False)
def dist(z: FloatArray, i: SupportsIndex, y: FloatArray, j: SupportsIndex) -> float:
    s: float = 0.0
    for k in range(N_POINTS):
        dx = z[i, 2 * k] - y[j, 2 * k]
        dy = z[i, 2 * k + 1] - y[j, 2 * k + 1]
        s += np.sqrt(dx * dx + dy * dy)
    s += abs(z[i, A_COL] - y[j, A_COL]) + abs(z[i, V_COL] - y[j, V_COL]) + abs(z[i, H_COL] - y[j, H_COL])
    return s


@nb.njit(inline="always", nogil=True, cache=True, fastmath=False)
def _block_sum(U: FloatArray, w: FloatArray, x0: int, x1: int, T: FloatArray, off: int, v: FloatArray, y0: int,
               ny: int, s: float, acc: FloatArray) -> float:
    """s + the sum over x in [x0, x1), y in [y0, y0 + ny) of w_x v_y d(U_x, row y), the y rows
    given transposed at T[off + c ny + t] (row y0 + t, coordinate c), each d summed in
    :func:`dist`'s order and the pairs added one by one (x, then y). Call it with ``off`` 0."""
    for x in range(x0, x1):
        for t in range(ny):
            acc[t] = 0.0
        for k in range(N_POINTS):
            ax = U[x, 2 * k]
            ay = U[x, 2 * k + 1]
            bx = off + 2 * k * ny
            by = bx + ny
            for t in range(ny):
                dx = ax - T[bx + t]
                dy = ay - T[by + t]
                acc[t] += np.sqrt(dx * dx + dy * dy)
        a0 = U[x, A_COL]
        a1 = U[x, V_COL]
        a2 = U[x, H_COL]
        c0 = off + A_COL * ny
        c1 = off + V_COL * ny
        c2 = off + H_COL * ny
        for t in range(ny):
            acc[t] += abs(a0 - T[c0 + t]) + abs(a1 - T[c1 + t]) + abs(a2 - T[c2 + t])
        wx = w[x]
        for t in range(ny):
            s += wx * v[y0 + t] * acc[t]
    return s


@nb.njit(inline="always", nogil=True, cache=True, fastmath=False)
def _small(nx: int, ny: int) -> bool:
    """Blocks summed by the scalar double loop (the vectorised one does not pay off)."""
    return ny < 8 or nx * ny < 64


@nb.njit(inline="always", nogil=True, cache=True, fastmath=False)
def _scalar_sum(U: FloatArray, w: FloatArray, x0: int, x1: int, Y: FloatArray, v: FloatArray, y0: int, y1: int,
                s: float) -> float:
    for x in range(x0, x1):
        for y in range(y0, y1):
            s += w[x] * v[y] * dist(U, x, Y, y)
    return s


@nb.njit(nogil=True, cache=True, fastmath=False)
def range_sum(U: FloatArray, w: FloatArray, x0: int, x1: int, Y: FloatArray, v: FloatArray, y0: int, y1: int,
              s: float, acc: FloatArray, T: FloatArray) -> float:
    """s + the sum over x in [x0, x1), y in [y0, y1) (in that order) of w_x v_y d(U_x, Y_y).
    Small blocks take the scalar double loop. Larger ones copy the y rows transposed into ``T``
    (scratch of >= 27 (y1 - y0)) so that the inner loops run over y and vectorise; each d is still
    summed in :func:`dist`'s order and the pairs are added one by one, so the result equals the
    scalar loop bit for bit. ``acc``: scratch of >= y1 - y0."""
    ny = y1 - y0
    if _small(x1 - x0, ny):
        return _scalar_sum(U, w, x0, x1, Y, v, y0, y1, s)
    for c in range(DIM):
        for t in range(ny):
            T[c * ny + t] = Y[y0 + t, c]
    return _block_sum(U, w, x0, x1, T, 0, v, y0, ny, s, acc)


def transposed_blocks(Y: np.ndarray, ss: np.ndarray) -> np.ndarray:
    """Each group's rows ``Y[ss[g]:ss[g + 1]]`` transposed in place of the group: element (row
    ss[g] + t, coordinate c) at ``27 ss[g] + c n_g + t`` (the layout :func:`range_sum` copies into
    its scratch on every call; :func:`range_sum_blocks` reads it from here)."""
    return _transposed_blocks(np.ascontiguousarray(Y, dtype=np.float64), np.asarray(ss, np.int64))


@nb.njit(parallel=True, nogil=True, cache=True, fastmath=False)
def _transposed_blocks(Y: FloatArray, ss: IntArray) -> FloatArray:
    out = np.empty(Y.shape[0] * DIM)
    for g in nb.prange(len(ss) - 1):
        y0 = ss[g]
        ny = ss[g + 1] - y0
        for c in range(DIM):
            for t in range(ny):
                out[DIM * y0 + c * ny + t] = Y[y0 + t, c]
    return out


@nb.njit(nogil=True, cache=True, fastmath=False)
def range_sum_blocks(U: FloatArray, w: FloatArray, x0: int, x1: int, Y: FloatArray, TB: FloatArray, v: FloatArray,
                     y0: int, y1: int, s: float, acc: FloatArray) -> float:
    """:func:`range_sum` where [y0, y1) is one whole group of :func:`transposed_blocks` ``TB``: no
    copy per call (with few x rows the copy cost as much as the sums). The same value bit for bit.
    ``acc``: scratch of >= y1 - y0."""
    ny = y1 - y0
    if _small(x1 - x0, ny):
        return _scalar_sum(U, w, x0, x1, Y, v, y0, y1, s)
    # a slice, not an offset: with an offset in the index the loops did not vectorise (2x slower)
    return _block_sum(U, w, x0, x1, TB[DIM * y0:DIM * y1], 0, v, y0, ny, s, acc)


@nb.njit(parallel=True, nogil=True, cache=True, fastmath=False)
def condensed_nb(z: FloatArray, out: FloatArray) -> None:
    n = z.shape[0]
    for i in nb.prange(n - 1):
        base = i * n - i * (i + 1) // 2
        for j in range(i + 1, n):
            out[base + j - i - 1] = dist(z, i, z, j)


@nb.njit(nogil=True, cache=True, fastmath=False)
def condensed_serial_nb(z: FloatArray, out: FloatArray) -> None:
    """condensed_nb on one thread: for small sets, where starting the threads costs more."""
    n = z.shape[0]
    for i in range(n - 1):
        base = i * n - i * (i + 1) // 2
        for j in range(i + 1, n):
            out[base + j - i - 1] = dist(z, i, z, j)


@nb.njit(parallel=True, nogil=True, cache=True, fastmath=False)
def block_nb(za: FloatArray, zb: FloatArray, out: FloatArray) -> None:
    for i in nb.prange(za.shape[0]):
        for j in range(zb.shape[0]):
            out[i, j] = dist(za, i, zb, j)


@nb.njit(parallel=True, nogil=True, cache=True, fastmath=False)
def pairs_nb(z: FloatArray, ii: IntArray, jj: IntArray, out: FloatArray) -> None:
    for k in nb.prange(ii.shape[0]):
        out[k] = dist(z, ii[k], z, jj[k])


@nb.njit(parallel=True, nogil=True, cache=True, fastmath=False)
def cross_pairs_nb(a: FloatArray, b: FloatArray, ii: IntArray, jj: IntArray, out: FloatArray) -> None:
    """out[k] = d(a[ii[k]], b[jj[k]]): pairs across two arrays, neither copied."""
    for k in nb.prange(ii.shape[0]):
        out[k] = dist(a, ii[k], b, jj[k])


@nb.njit(parallel=True, nogil=True, cache=True, fastmath=False)
def d_to_group_nb(linear: FloatArray, weight: FloatArray, lab: IntArray, cen: FloatArray, out: FloatArray) -> None:
    """out[i] = d(linear[i] / weight[i], cen[lab[i]]): each micro-cluster's centroid (divided as
    ``Summary.centroids`` divides) to its group's, without an (M, 27) copy of either."""
    m, dim = linear.shape
    block = 4096
    for b in nb.prange((m + block - 1) // block):
        c = np.empty((1, dim))
        for i in range(b * block, min(m, (b + 1) * block)):
            w = max(weight[i], 1e-300)
            for j in range(dim):
                c[0, j] = linear[i, j] / w
            out[i] = dist(c, 0, cen, lab[i])


@nb.njit(nogil=True, cache=True, fastmath=False)
def group_nearest_and_days_nb(lab: IntArray, d: FloatArray, first_day: IntArray, last_day: IntArray,
                              best: IntArray, d_min: IntArray, d_max: IntArray) -> None:
    """Per group g of ``lab``: best[g] the row of least d (the first such row on ties), d_min[g] /
    d_max[g] the least first_day / greatest last_day (pass best filled with -1, d_min / d_max with
    the int32 bounds)."""
    for i in range(lab.shape[0]):
        g = lab[i]
        if best[g] < 0 or d[i] < d[best[g]]:
            best[g] = i
        if first_day[i] < d_min[g]:
            d_min[g] = first_day[i]
        if last_day[i] > d_max[g]:
            d_max[g] = last_day[i]


@nb.njit(parallel=True, nogil=True, cache=True, fastmath=False)
def nearest_by_group_nb(z: FloatArray, weight: FloatArray, order: IntArray, starts: IntArray, gcen: FloatArray,
                        fcen: FloatArray, bcen: FloatArray, brad: FloatArray, bstart: IntArray, out: FloatArray) -> None:
    """out[i] = min over f of d(z_i, fcen[f]) for every state i, exactly, by the triangle inequality
    over groups of nearby states: order[starts[g]:starts[g + 1]] are the states of group g, gcen[g]
    a point near them (their centroid). With a = d(z_i, gcen_g) ≤ r (the group's radius) and
    D = min_f d(gcen_g, f): the answer is at most a + D, and d(z_i, f) ≥ d(gcen_g, f) − a, so only
    the f with d(gcen_g, f) ≤ D + 2r can be nearest; they are scanned by increasing d(gcen_g, f)
    until that bound exceeds the best d found. z_i is row i of ``z``, or, with a ``weight`` (not
    empty), the centroid ``z[i] / max(weight[i], 1e-300)`` of sums ``z``, formed for one group at a
    time (bit for bit the division done beforehand, without an (n, 27) copy).

    The f lie in buckets: fcen[bstart[b]:bstart[b + 1]] are within brad[b] of bcen[b], so every f
    of bucket b is at least d(gcen_g, bcen_b) − brad[b] from gcen_g; D and the f within D + 2r are
    found from the buckets that bound allows, not from every f (the same candidates, so the same
    answers as scanning them all)."""
    nf = fcen.shape[0]
    nbk = bcen.shape[0]
    sums = weight.shape[0] > 0
    for g in nb.prange(starts.shape[0] - 1):
        lo, hi = starts[g], starts[g + 1]
        zg = np.empty((hi - lo, z.shape[1]))
        for t in range(lo, hi):
            i = order[t]
            w = max(weight[i], 1e-300) if sums else 1.0
            for j in range(z.shape[1]):
                zg[t - lo, j] = z[i, j] / w if sums else z[i, j]
        a = np.empty(hi - lo)
        r = 0.0
        for t in range(hi - lo):
            a[t] = dist(zg, t, gcen, g)
            r = max(r, a[t])
        lb = np.empty(nbk)
        for q in range(nbk):
            lb[q] = dist(gcen, g, bcen, q) - brad[q]
        by = np.argsort(lb)
        dgf = np.full(nf, np.inf)
        dmin = np.inf
        for q in range(nbk):                  # D: buckets by their bound until it passes the best
            bk = by[q]
            if lb[bk] > dmin + 1e-9 * (1.0 + dmin):
                break
            for j in range(bstart[bk], bstart[bk + 1]):
                dgf[j] = dist(gcen, g, fcen, j)
                dmin = min(dmin, dgf[j])
        limit = dmin + 2.0 * r
        limit += 1e-9 * (1.0 + limit)  # slack for rounding
        for q in range(nbk):                  # every f within the limit
            bk = by[q]
            if lb[bk] > limit:
                break
            for j in range(bstart[bk], bstart[bk + 1]):
                if dgf[j] == np.inf:
                    dgf[j] = dist(gcen, g, fcen, j)
        cand = np.flatnonzero(dgf <= limit)
        cand = cand[np.argsort(dgf[cand])]
        for t in range(hi - lo):
            at = a[t]
            best = np.inf
            for f in cand:
                # every later candidate is at least dgf[f] - at away (slack for rounding)
                if dgf[f] - at > best + 1e-9 * (1.0 + best + at):
                    break
                d = dist(zg, t, fcen, f)
                if d < best:
                    best = d
            out[order[lo + t]] = best


@nb.njit(parallel=True, nogil=True, cache=True, fastmath=False)
def nearest_of_nb(x: FloatArray, c: FloatArray, which: IntArray, d: FloatArray) -> None:
    """which[i], d[i] = the row of c nearest x[i] in d, and that d (the first on ties)."""
    for i in nb.prange(x.shape[0]):
        best = np.inf
        arg = 0
        for j in range(c.shape[0]):
            e = dist(x, i, c, j)
            if e < best:
                best = e
                arg = j
        which[i] = arg
        d[i] = best


@nb.njit(parallel=True, nogil=True, cache=True, fastmath=False)
def to_point_nb(z: FloatArray, c: FloatArray, out: FloatArray) -> None:
    for i in nb.prange(z.shape[0]):
        s = 0.0
        for k in range(N_POINTS):
            dx = z[i, 2 * k] - c[2 * k]
            dy = z[i, 2 * k + 1] - c[2 * k + 1]
            s += np.sqrt(dx * dx + dy * dy)
        s += abs(z[i, A_COL] - c[A_COL]) + abs(z[i, V_COL] - c[V_COL]) + abs(z[i, H_COL] - c[H_COL])
        out[i] = s


# ----------------------------------------------------------------------------------------
# expected distance between two micro-clusters modelled as isotropic Gaussian blobs
# (per future point: Rice mean; per scalar: folded-normal mean). Equals dist() when both
# variances are 0, so it is exact on unmerged points.
@nb.njit(inline="always", nogil=True, cache=True, fastmath=False)
def _i0e_i1e(x: float) -> tuple[float, float]:
    if x < 3.75:
        y = (x / 3.75) ** 2
        i0 = 1.0 + y * (3.5156229 + y * (3.0899424 + y * (1.2067492 + y * (0.2659732 + y * (0.0360768 + y * 0.0045813)))))
        i1 = x * (0.5 + y * (0.87890594 + y * (0.51498869 + y * (0.15084934 + y * (0.02658733 + y * (0.00301532 + y * 0.00032411))))))
        ex = np.exp(-x)
        return i0 * ex, i1 * ex
    u = 3.75 / x
    sq = 1.0 / np.sqrt(x)
    i0 = sq * (0.39894228 + u * (0.01328592 + u * (0.00225319 + u * (-0.00157565 + u * (0.00916281 + u * (-0.02057706 + u * (0.02635537 + u * (-0.01647633 + u * 0.00392377))))))))
    i1 = sq * (0.39894228 + u * (-0.03988024 + u * (-0.00362018 + u * (0.00163801 + u * (-0.01031555 + u * (0.02282967 + u * (-0.02895312 + u * (0.01787654 + u * -0.00420059))))))))
    return i0, i1


@nb.njit(inline="always", nogil=True, cache=True, fastmath=False)
def rice_mean(nu: float, s2: float) -> float:
    if s2 <= 0.0:
        return nu
    t = nu * nu / (2.0 * s2)
    if t > 30.0:
        return nu + s2 / (2.0 * nu)
    a, b = _i0e_i1e(0.5 * t)
    r: float = np.sqrt(s2) * 1.2533141373155003 * ((1.0 + t) * a + t * b)
    return r


@nb.njit(inline="always", nogil=True, cache=True, fastmath=False)
def folded_mean(mu: float, s2: float) -> float:
    mu = abs(mu)
    if s2 <= 0.0:
        return mu
    sg = np.sqrt(s2)
    r: float = sg * 0.7978845608028654 * np.exp(-mu * mu / (2.0 * s2)) + mu * math.erf(mu / (sg * 1.4142135623730951))
    return r


@nb.njit(inline="always", nogil=True, cache=True, fastmath=False)
def dist_c(z: FloatArray, V: FloatArray, i: int, y: FloatArray, W: FloatArray, j: int) -> float:
    s = 0.0
    for k in range(N_POINTS):
        dx = z[i, 2 * k] - y[j, 2 * k]
        dy = z[i, 2 * k + 1] - y[j, 2 * k + 1]
        s += rice_mean(np.sqrt(dx * dx + dy * dy), V[i, k] + W[j, k])
    for k in range(N_SCALARS):
        s += folded_mean(z[i, A_COL + k] - y[j, A_COL + k], V[i, N_POINTS + k] + W[j, N_POINTS + k])
    return s


@nb.njit(parallel=True, nogil=True, cache=True, fastmath=False)
def pairs_c_nb(z: FloatArray, V: FloatArray, ii: IntArray, jj: IntArray, out: FloatArray) -> None:
    for k in nb.prange(ii.shape[0]):
        out[k] = dist_c(z, V, ii[k], z, V, jj[k])


# ----------------------------------------------------------------------------------------
# one bisection tree, cut at any radius (density control without rebuilding)
@nb.njit(nogil=True, cache=True, fastmath=False)
def snap_tree_full(P: FloatArray, w: FloatArray, eps_min: float, noise_var: float, scal_eps: float,  # noqa: C901 — one numba loop over the tree; helpers would be calls inside a JIT hot loop
                   noise_rad: float) -> Tree:
    """Bisection tree down to terminal nodes (one row, max d-radius <= eps_min, or a pure
    noise group). Returns perm, node arrays (start, end, rad, terminal, left, right)."""
    n = P.shape[0]
    D = P.shape[1]
    perm = np.arange(n)
    cap = 2 * n + 2
    ns = np.empty(cap, np.int64); ne = np.empty(cap, np.int64); nr = np.empty(cap)
    term = np.zeros(cap, np.bool_); left = -np.ones(cap, np.int64); right = -np.ones(cap, np.int64)
    nn = 1
    ns[0] = 0; ne[0] = n
    stack = [0]
    c = np.empty(D)
    vv = np.empty(D)
    tmp = np.empty(n)
    while len(stack) > 0:
        node = stack.pop()
        s = ns[node]; e = ne[node]
        W = 0.0
        c[:] = 0.0
        for t in range(s, e):
            i = perm[t]
            W += w[i]
            for k in range(D):
                c[k] += w[i] * P[i, k]
        for k in range(D):
            c[k] /= W
        rad = 0.0
        for t in range(s, e):
            i = perm[t]
            dd = 0.0
            for k in range(N_POINTS):
                dx = P[i, 2 * k] - c[2 * k]
                dy = P[i, 2 * k + 1] - c[2 * k + 1]
                dd += np.sqrt(dx * dx + dy * dy)
            dd += abs(P[i, A_COL] - c[A_COL]) + abs(P[i, V_COL] - c[V_COL]) + abs(P[i, H_COL] - c[H_COL])
            if dd > rad:
                rad = dd
        nr[node] = rad
        noisy = False
        if noise_var > 0.0 and rad > eps_min and rad <= noise_rad:
            noisy = True
            # per-point variances in one pass over the rows (each sum in the same order as a
            # pass per coordinate, so the same values)
            vv[:N_POINTS] = 0.0
            for t in range(s, e):
                i = perm[t]
                for k in range(N_POINTS):
                    dx = P[i, 2 * k] - c[2 * k]
                    dy = P[i, 2 * k + 1] - c[2 * k + 1]
                    vv[k] += w[i] * (dx * dx + dy * dy)
            for k in range(N_POINTS):
                if 0.5 * vv[k] / W > noise_var:
                    noisy = False
                    break
            if noisy:
                for t in range(s, e):
                    i = perm[t]
                    if abs(P[i, A_COL] - c[A_COL]) + abs(P[i, V_COL] - c[V_COL]) + abs(P[i, H_COL] - c[H_COL]) > scal_eps:
                        noisy = False
                        break
        if e - s == 1 or rad <= eps_min or noisy:
            term[node] = True
            continue
        best = -1.0
        bk = 0
        vv[:] = 0.0
        for t in range(s, e):     # one pass over the rows (same sums as one pass per coordinate)
            i = perm[t]
            for k in range(D):
                q = P[i, k] - c[k]
                vv[k] += w[i] * q * q
        for k in range(D):
            if vv[k] > best:
                best = vv[k]
                bk = k
        thr = c[bk]
        lo = s
        hi = e - 1
        while lo <= hi:
            if P[perm[lo], bk] <= thr:
                lo += 1
            else:
                t2 = perm[lo]; perm[lo] = perm[hi]; perm[hi] = t2
                hi -= 1
        mid = lo
        if mid == s or mid == e:
            for t in range(s, e):
                tmp[t - s] = P[perm[t], bk]
            order = np.argsort(tmp[: e - s])
            seg = perm[s:e].copy()
            for t in range(e - s):
                perm[s + t] = seg[order[t]]
            mid = (s + e) // 2
        l = nn; r = nn + 1; nn += 2
        ns[l] = s; ne[l] = mid; ns[r] = mid; ne[r] = e
        left[node] = l; right[node] = r
        stack.append(l); stack.append(r)
    return perm, ns[:nn], ne[:nn], nr[:nn], term[:nn], left[:nn], right[:nn]


@nb.njit(nogil=True, cache=True, fastmath=False)
def weighted_centroids(leaf: IntArray, k: int, w: FloatArray, U: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(W (k,), R (k, D)): the weight and weighted centroid of each group ``leaf`` of the rows of
    U. Sums in row order, as ``np.bincount`` makes them (the same values, one pass)."""
    D = U.shape[1]
    W = np.zeros(k)
    R = np.zeros((k, D))
    for i in range(U.shape[0]):
        g = leaf[i]
        W[g] += w[i]
        for d in range(D):
            R[g, d] += w[i] * U[i, d]
    for g in range(k):
        for d in range(D):
            R[g, d] /= W[g]
    return W, R


@nb.njit(nogil=True, cache=True, fastmath=False)
def group_spreads(leaf: IntArray, k: int, w: FloatArray, U: FloatArray, R: FloatArray, W: FloatArray) -> FloatArray:
    """(k, N_SPREAD = 15): per group, the weighted isotropic variance of each future point about its centroid
    and the variance of each scalar (sums in row order, as ``np.bincount`` makes them)."""
    V = np.zeros((k, N_SPREAD))
    for i in range(U.shape[0]):
        g = leaf[i]
        hw = w[i] * 0.5
        for j in range(N_POINTS):
            dx = U[i, 2 * j] - R[g, 2 * j]
            dy = U[i, 2 * j + 1] - R[g, 2 * j + 1]
            V[g, j] += hw * (dx * dx + dy * dy)
        for j in range(N_SCALARS):
            q = U[i, A_COL + j] - R[g, A_COL + j]
            V[g, N_POINTS + j] += w[i] * (q * q)
    for g in range(k):
        for j in range(N_SPREAD):
            V[g, j] /= W[g]
    return V


@nb.njit(nogil=True, cache=True, fastmath=False)
def cut_tree(perm: IntArray, ns: IntArray, ne: IntArray, nr: FloatArray, term: BoolArray, left: IntArray,
             right: IntArray, eps: float, assign: bool) -> tuple[IntArray, int]:
    """Leaves of the tree at radius eps: maximal nodes with rad <= eps or terminal."""
    n = perm.shape[0]
    leaf = np.empty(n if assign else 1, np.int64)
    stack = [0]
    k = 0
    while len(stack) > 0:
        node = stack.pop()
        if term[node] or nr[node] <= eps:
            if assign:
                for t in range(ns[node], ne[node]):
                    leaf[perm[t]] = k
            k += 1
        else:
            stack.append(left[node]); stack.append(right[node])
    return leaf, k


@nb.njit(nogil=True, cache=True, fastmath=False)
def edges_within_inplace(ii: IntArray, jj: IntArray, dd: FloatArray, loc: IntArray, dmax: float) -> int:
    """The edges (ii[k], jj[k], dd[k]) whose first point has a local index (loc >= 0) and whose
    dd <= dmax, re-indexed by loc, in their order, written over the front of (ii, jj, dd): returns
    their count q; they are ii[:q], jj[:q], dd[:q]. One pass, and no second copy of the edge list
    (at 40M exact pairs that copy was a third of the peak memory)."""
    q = 0
    for k in range(len(ii)):
        a = loc[ii[k]]
        if a >= 0 and dd[k] <= dmax:
            ii[q] = a
            jj[q] = loc[jj[k]]
            dd[q] = dd[k]
            q += 1
    return q


@nb.njit(nogil=True, cache=True, fastmath=False)
def components_nb(m: int, ii: IntArray, jj: IntArray) -> tuple[int, IntArray]:
    """Connected components of the graph on m nodes with edges (ii[k], jj[k]): union-find with
    path halving, O(E α(m)). Labels 0..k-1 in order of each component's smallest node."""
    parent = np.arange(m)
    for k in range(len(ii)):
        a = ii[k]
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        b = jj[k]
        while parent[b] != b:
            parent[b] = parent[parent[b]]
            b = parent[b]
        if a != b:
            if a < b:
                parent[b] = a
            else:
                parent[a] = b
    label = np.empty(m, np.int64)
    k = 0
    for x in range(m):
        r = x
        while parent[r] != r:
            r = parent[r]
        parent[x] = r
        if r == x:
            label[x] = k
            k += 1
        else:
            label[x] = label[r]
    return k, label


@nb.njit(nogil=True, cache=True, fastmath=False)
def first_index_nb(x: IntArray, k: int) -> IntArray:
    """(k,) the first position of each value 0..k-1 in ``x`` (len(x) where absent)."""
    n = len(x)
    out = np.full(k, n, np.int64)
    for i in range(n - 1, -1, -1):
        out[x[i]] = i
    return out


@nb.njit(nogil=True, cache=True, fastmath=False)
def group_sum_nb(idx: IntArray, k: int, values: FloatArray, w: FloatArray) -> FloatArray:
    """(k, c) column sums of ``values`` (n, c) times ``w`` (n,) (empty: unweighted) grouped by
    ``idx`` (n,), rows with idx < 0 left out. Rows are added in order, as ``np.bincount`` adds a
    column's weights, so each sum equals ``np.bincount(idx, weights=values[:, j] * w)`` bit for
    bit; one pass over the rows instead of one per column."""
    c = values.shape[1]
    out = np.zeros((k, c))
    weighted = len(w) > 0
    for i in range(len(idx)):
        g = idx[i]
        if g < 0:
            continue
        if weighted:
            wi = w[i]
            for j in range(c):
                out[g, j] += values[i, j] * wi
        else:
            for j in range(c):
                out[g, j] += values[i, j]
    return out


@nb.njit(parallel=True, nogil=True, cache=True, fastmath=False)
def centroids_spreads_nb(weight: FloatArray, linear: FloatArray, square: FloatArray, rows: IntArray,
                         C: FloatArray, V: FloatArray) -> None:
    """C[t], V[t] = the centroid and the spreads (``summary.spreads_of``) of micro-cluster
    ``rows[t]``, from the summary's sums, bit for bit as ``linear / w`` and ``spreads_of`` compute
    them, without copying the rows' sums out first."""
    for t in nb.prange(rows.shape[0]):
        i = rows[t]
        w = max(weight[i], 1e-300)
        for j in range(DIM):
            C[t, j] = linear[i, j] / w
        for k in range(N_SPREAD):
            if k < N_POINTS:
                cx = C[t, 2 * k]
                cy = C[t, 2 * k + 1]
                v = (square[i, k] / w - (cx * cx + cy * cy)) * 0.5
            else:
                c = C[t, 2 * N_POINTS + k - N_POINTS]
                v = square[i, k] / w - c * c
            V[t, k] = 0.0 if weight[i] <= 1 or not v > 0.0 else v


@nb.njit(nogil=True, cache=True, fastmath=False)
def group_centroid_sum_nb(idx: IntArray, k: int, linear: FloatArray, weight: FloatArray) -> FloatArray:
    """(k, c) the sums, grouped by ``idx``, of each row's centroid ``linear[i] / max(weight[i], 1e-300)``
    times ``weight[i]``: bit for bit ``group_sum_nb(idx, k, centroids, weight)`` without the (n, c)
    centroids."""
    c = linear.shape[1]
    out = np.zeros((k, c))
    for i in range(len(idx)):
        g = idx[i]
        if g < 0:
            continue
        wi = weight[i]
        w = max(wi, 1e-300)
        for j in range(c):
            out[g, j] += (linear[i, j] / w) * wi
    return out


@nb.njit(nogil=True, cache=True, fastmath=False)
def stable_order_nb(keys: IntArray, k: int) -> IntArray:
    """``np.argsort(keys, kind="stable")`` for keys in 0..k-1, by counting: O(n + k)."""
    start = np.zeros(k + 1, np.int64)
    for i in range(len(keys)):
        start[keys[i] + 1] += 1
    for g in range(k):
        start[g + 1] += start[g]
    out = np.empty(len(keys), np.int64)
    for i in range(len(keys)):
        g = keys[i]
        out[start[g]] = i
        start[g] += 1
    return out


@nb.njit(nogil=True, cache=True, fastmath=False)
def pair_weights_nb(a: IntArray, ka: int, b: IntArray, kb: int, w: FloatArray
                    ) -> tuple[IntArray, IntArray, FloatArray]:
    """The distinct pairs (a[i], b[i]) with a in 0..ka-1, b in 0..kb-1, and the sum of w over each:
    (a of the pairs, b of the pairs, sums), pairs ordered by a then by first appearance; each sum
    adds its w in the order of i, as ``np.bincount`` does. O(n + ka + kb), no sort."""
    n = len(a)
    order = stable_order_nb(a, ka)
    slot = np.full(kb, -1, np.int64)
    pa = np.empty(n, np.int64)
    pb = np.empty(n, np.int64)
    ps = np.zeros(n)
    m = 0
    lo = 0
    while lo < n:
        g = a[order[lo]]
        hi = lo
        while hi < n and a[order[hi]] == g:
            i = order[hi]
            s = slot[b[i]]
            if s < 0:
                s = m
                slot[b[i]] = s
                pa[s] = g
                pb[s] = b[i]
                m += 1
            ps[s] += w[i]
            hi += 1
        for t in range(lo, hi):
            slot[b[order[t]]] = -1
        lo = hi
    return pa[:m], pb[:m], ps[:m]



@nb.njit(nogil=True, cache=True, fastmath=False)
def put_rows_nb(out: FloatArray, ids: IntArray, values: FloatArray, take: BoolArray) -> None:
    """``out[ids[take]] = values[take]`` for (n, c) ``values``, without copying the rows taken."""
    c = values.shape[1]
    for i in range(len(ids)):
        if take[i]:
            r = ids[i]
            for j in range(c):
                out[r, j] = values[i, j]


@nb.njit(nogil=True, cache=True, fastmath=False)
def centroids_in_order_nb(linear: FloatArray, weight: FloatArray, order: IntArray, lo: int, out: FloatArray) -> None:
    """``out[t] = linear[order[lo + t]] / max(weight[order[lo + t]], 1e-300)`` for the rows of
    ``out``: the centroids of those rows, bit for bit numpy's division, without copying the rows."""
    for t in range(out.shape[0]):
        r = order[lo + t]
        w = max(weight[r], 1e-300)
        for j in range(out.shape[1]):
            out[t, j] = linear[r, j] / w


@nb.njit(nogil=True, cache=True, fastmath=False)
def is_identity_nb(perm: IntArray) -> bool:
    """Whether ``perm[i] == i`` for every i."""
    for i in range(len(perm)):
        if perm[i] != i:
            return False
    return True


@nb.njit(nogil=True, cache=True, fastmath=False)
def gather_rows_inplace_nb(a: FloatArray, perm: IntArray) -> None:
    """``a[:] = a[perm]`` for a permutation ``perm`` of the rows of (n, c) ``a``, in place: each
    cycle of the permutation is followed once, with one row of scratch (no (n, c) copy)."""
    n, c = a.shape
    done = np.zeros(n, np.bool_)
    tmp = np.empty(c)
    for i in range(n):
        if done[i]:
            continue
        for j in range(c):
            tmp[j] = a[i, j]
        cur = i
        while True:
            nxt = perm[cur]
            done[cur] = True
            if nxt == i:
                for j in range(c):
                    a[cur, j] = tmp[j]
                break
            for j in range(c):
                a[cur, j] = a[nxt, j]
            cur = nxt
