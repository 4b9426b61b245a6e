"""Exact UPGMA cut at tau in levels, in memory bounded by an edge budget (decision 0003, step 1b).

UPGMA merges in non-decreasing height (average linkage is reducible), so its flat clusters at
tau are what the merges continue to from its flat clusters at any b < tau, with each cluster's
linkage to another the exact average of their member-pair distances. This runs that as a
ladder of cuts b_1 < b_2 < ... < b_L = tau:

- level 1: the unique states are the nodes;
- every level: the edges are the node pairs whose weighted centroids are within b (d is a
  norm, so a pair's average member distance is at least its centroid distance: no pair that can
  merge at height <= b is left out); each edge gets the exact sum of its member-pair distances;
  the sparse UPGMA (:func:`sparse_upgma.sparse_upgma_members`) cuts at b, resolving lower bounds by
  brute force over member states, so the cut is exactly UPGMA's cut at b;
- the clusters of that cut are the next level's nodes.

Each b is the largest on the way to tau whose estimated edge count (a row sample of the
centroids, :func:`radius_pairs.estimate_edges`) fits ``max_edges``. Memory is O(states + edges of
one level); the τ-pairs of the states, which exact mode stores (about 45 bytes each), are never
held. On driving data most τ-pairs sit inside the stopped-vehicle blob, whose states merge with
each other far below tau: a level cuts the blob into a few hundred nodes before tau is reached.
"""
from __future__ import annotations

import logging
import time
from typing import Any, Callable, Optional

import numba as nb
import numpy as np

from . import kernels as K
from .arrays import FloatArray, Int32Array, IntArray
from .kernels import range_sum_blocks, transposed_blocks
from .radius_pairs import estimate_edges, radius_pairs_d
from .sparse_upgma import Rows, build_rows, sparse_upgma_members

log = logging.getLogger(__name__)

# the smallest level step (×) when no larger one fits the budget, and how far a level may then
# exceed the budget before the run gives up (the engine falls back to its scale mode)
_MIN_STEP = 1.05
_OVER_BUDGET = 3.0
# the first level's cut is looked for between this share of tau and tau, and, when the states are
# packed so tight that even this cut holds too many pairs (a stopped vehicle logged with millimetre
# noise), between _FLOOR x tau and it
_FIRST = 0.01
_FLOOR = 1e-9


class LevelsOverBudget(RuntimeError):
    """No level step fits the edge budget (even the smallest step would exceed it by ``_OVER_BUDGET``)."""


@nb.njit(inline="always", nogil=True, cache=True)
def _owns(ss: IntArray, b: int, a: int) -> bool:
    """Whether node b's row does the sum of the edge (a, b): b has more member rows (ties: the
    larger id). The owner's rows are the inner loop."""
    na = ss[a + 1] - ss[a]
    nb_ = ss[b + 1] - ss[b]
    return na < nb_ or (na == nb_ and a < b)


@nb.njit(parallel=True, nogil=True, cache=True)
def _row_costs(ss: IntArray, pstart: IntArray, plen: IntArray, pn: Int32Array) -> FloatArray:
    k = len(ss) - 1
    cost = np.empty(k)
    for b in nb.prange(k):
        c = 0.0
        for t in range(pstart[b], pstart[b] + plen[b]):
            a = pn[t]
            if _owns(ss, b, a):
                c += (ss[a + 1] - ss[a]) * (ss[b + 1] - ss[b]) + 16.0
        cost[b] = c
    return cost


@nb.njit(nogil=True, cache=True)
def _pieces(cost: FloatArray, pstart: IntArray, plen: IntArray, nch: int) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """Cut the rows into pieces (node, first entry, end entry) and the pieces into ``nch`` chunks
    of about equal cost. A row costlier than a chunk (the blob's node owns all its edges) is split
    into equal entry ranges, so that no thread is left with it alone."""
    k = len(cost)
    tot = 0.0
    for b in range(k):
        tot += cost[b]
    target = max(tot / nch, 1.0)
    n = 0
    for b in range(k):
        n += max(1, min(plen[b], int(np.ceil(cost[b] / target))))
    pb = np.empty(n, np.int64)
    p0 = np.empty(n, np.int64)
    p1 = np.empty(n, np.int64)
    pc = np.empty(n)
    q = 0
    for b in range(k):
        sp = max(1, min(plen[b], int(np.ceil(cost[b] / target))))
        for r in range(sp):
            pb[q] = b
            p0[q] = pstart[b] + plen[b] * r // sp
            p1[q] = pstart[b] + plen[b] * (r + 1) // sp
            pc[q] = cost[b] / sp
            q += 1
    cstart = np.empty(nch + 1, np.int64)
    cstart[0] = 0
    c = 1
    run = 0.0
    for q in range(n):
        run += pc[q]
        while c < nch and run >= tot * c / nch:
            cstart[c] = q + 1
            c += 1
    while c <= nch:
        cstart[c] = n
        c += 1
    return pb, p0, p1, cstart


@nb.njit(parallel=True, nogil=True, cache=True)
def _edge_sums(U: FloatArray, TB: FloatArray, w: FloatArray, ss: IntArray, pn: Int32Array, ps: Int32Array, pb: IntArray,
               p0: IntArray, p1: IntArray, cstart: IntArray, corder: IntArray, big: int, out: FloatArray) -> None:
    """out[e] = sum over member rows x of node a, y of node b of w_x w_y d(x, y), for every edge
    e = (a, b) in the adjacency rows (pn, ps: :func:`sparse_upgma.build_rows`); node a holds rows
    ss[a]:ss[a + 1] of U, and ``TB`` the same rows transposed node by node
    (:func:`kernels.transposed_blocks`). Each edge is summed once, by its owner's row
    (:func:`_owns`), so a node's transposed block is read for all its edges in a row while it is
    in cache. The rows come in pieces (node pb, entries p0:p1) and pieces cstart[c]:cstart[c + 1]
    form chunk c (:func:`_pieces`); the threads take the chunks in the order ``corder`` (which
    spreads the costly ones); ``big``: the largest node."""
    for q in nb.prange(len(corder)):
        c = corder[q]
        acc = np.empty(big)
        for r in range(cstart[c], cstart[c + 1]):
            b = pb[r]
            for t in range(p0[r], p1[r]):
                a = pn[t]
                if _owns(ss, b, a):
                    out[ps[t]] = range_sum_blocks(U, w, ss[a], ss[a + 1], U, TB, w, ss[b], ss[b + 1],
                                                  0.0, acc)


def member_sums(U: FloatArray, w: FloatArray, ss: IntArray, rows: Rows, E: int, seed: int = 0) -> FloatArray:
    """The exact member-pair sums of the E edges of the adjacency ``rows`` (nodes: row groups
    ``ss`` of the weighted rows U, w), on all threads; see :func:`_edge_sums`."""
    pstart, _, plen, pn, ps = rows
    cost = _row_costs(ss, pstart, plen, pn)
    nch = max(1, min(len(cost), 64 * nb.get_num_threads()))
    pb, p0, p1, cstart = _pieces(cost, pstart, plen, nch)
    corder = np.random.default_rng(seed).permutation(nch).astype(np.int64)
    TB = transposed_blocks(U, ss)
    out = np.full(E, np.nan)      # a self edge (none in rows) stays NaN: dead
    _edge_sums(U, TB, w, ss, pn, ps, pb, p0, p1, cstart, corder, int(np.diff(ss).max()), out)
    return out


def _bisect(C: np.ndarray, lo: float, hi: float, max_edges: float, steps: int) -> tuple[float, Optional[float]]:
    """The largest cut in (lo, hi) on a log grid of 2^steps that fits, by bisection (lo if none)."""
    ok, ok_est = lo, None
    for _ in range(steps):
        mid = float(np.sqrt(ok * hi))
        e = estimate_edges(C, mid)
        if e <= max_edges:
            ok, ok_est = mid, e
        else:
            hi = mid
    return ok, ok_est


def _next_cut(C: np.ndarray, lo: float, tau: float, max_edges: float,
              first: bool = False) -> tuple[float, float]:
    """The largest cut in (lo, tau] (log bisection, 6 steps) whose estimated edge count fits; else the
    smallest step. On the first level, when even lo holds too many pairs, the cut is looked for
    below lo, down to _FLOOR x tau (12 steps). Returns (b, estimated edges at b)."""
    est = estimate_edges(C, tau)
    if est <= max_edges:
        return tau, est
    if first and estimate_edges(C, lo) > max_edges:
        floor = _FLOOR * tau
        ok, ok_est = _bisect(C, floor, lo, max_edges, 12)
        lo = floor
    else:
        ok, ok_est = _bisect(C, lo, tau, max_edges, 6)
    if ok_est is not None and ok > lo:
        return ok, ok_est
    b = min(tau, lo * _MIN_STEP)
    e = estimate_edges(C, b)
    if e > _OVER_BUDGET * max_edges:
        raise LevelsOverBudget(f"a level step from {lo:.4g} to {b:.4g} needs about {e:.3g} node pairs, "
                               f"over {_OVER_BUDGET:g}x the budget of {max_edges:.3g}")
    return b, e


def levels_upgma(U: np.ndarray, w: np.ndarray, tau: float, max_edges: float,
                 progress: Optional[Callable[[int, int, str], None]] = None) -> tuple[IntArray, dict[str, Any]]:
    """Exact flat UPGMA clusters at ``tau`` of the weighted rows ``U`` (weights ``w``), level by level.

    Returns (cluster 0..k-1 of each row, report: ``levels`` (per level: cut, nodes, edges, clusters,
    seconds), ``peak_edges``)."""
    U = np.ascontiguousarray(U, dtype=np.float64)
    w = np.ascontiguousarray(w, dtype=np.float64)
    m = len(U)
    tau = float(tau)
    rep: dict[str, Any] = {"levels": [], "peak_edges": 0}
    if m <= 1:
        return np.zeros(m, np.int64), rep
    lab = np.arange(m, dtype=np.int64)
    k = m
    lo = _FIRST * tau
    level = 0
    while True:
        t0 = time.perf_counter()
        level += 1
        if k == m:
            order = lab
            Us, ws = U, w
            C, W = U, w
        else:
            order = np.argsort(lab, kind="stable")
            Us = np.ascontiguousarray(U[order])
            ws = np.ascontiguousarray(w[order])
            W, C = K.weighted_centroids(lab, k, w, U)
        ss = np.searchsorted(lab[order], np.arange(k + 1)).astype(np.int64)
        b, est = _next_cut(C, lo, tau, max_edges, first=level == 1)
        t1 = time.perf_counter()
        ii, jj, dd = radius_pairs_d(C, b)
        ei = np.asarray(ii, np.int64)
        ej = np.asarray(jj, np.int64)
        del ii, jj
        rows = build_rows(ei, ej, k)
        if k == m:
            # nodes are single states: the search's d is the exact one (summed in the reference's order)
            sums = w[ei] * w[ej] * dd
        else:
            sums = member_sums(Us, ws, ss, rows, len(ei), seed=level)
        del dd
        t2 = time.perf_counter()
        root, merges, resolved, resolved_pairs = sparse_upgma_members(
            np.ascontiguousarray(C), W, ei, ej, sums, Us, ws, ss, b, rows)
        del rows, sums, Us
        _, new = np.unique(root, return_inverse=True)
        # root is indexed by node; nodes are in sorted order of `order`, so map through lab
        lab = new.ravel()[lab].astype(np.int64)
        knew = int(lab.max()) + 1
        t3 = time.perf_counter()
        info = dict(cut=b, nodes=k, edges=int(len(ei)), estimated_edges=float(est), clusters=knew,
                    merges=int(merges), resolved=int(resolved), resolved_pairs=float(resolved_pairs),
                    seconds=dict(plan=t1 - t0, edges=t2 - t1, upgma=t3 - t2))
        rep["levels"].append(info)
        rep["peak_edges"] = max(rep["peak_edges"], info["edges"])
        log.debug("exact level %d: cut %.4g, %d nodes, %d edges -> %d clusters (%.1f s)",
                  level, b, k, len(ei), knew, t3 - t0)
        if progress is not None:
            progress(level, level + (0 if b >= tau else 1), f"exact level {level}: cut {b / tau:.3f} τ")
        del ei, ej
        k = knew
        lo = b
        if b >= tau:
            break
    return lab, rep
