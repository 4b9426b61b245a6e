"""Scalable average-linkage (UPGMA) clustering cut at tau.

Pipeline (see docs/decisions/0003-clustering-algorithm.md):
 1. exact duplicates -> one weighted point (exact, DESIGN fact 3);
 2. micro-clusters: recursive bisection of the unique points until every leaf has max
    d-radius <= snap_radius (0 disables); a leaf becomes one weighted point at its
    weighted centroid (the only approximation, bounded: it moves a state by <= snap_radius);
 3. L2 radius search on the points (superset of d-pairs, SPEC §3), exact d filter;
 4. connected components of the conservative graph d(c_a,c_b) <= tau + R_a + R_b,
    a superset of the state-level tau-graph, so components are unions of true components;
 5. components with <= exact_max_states states: the reference (fastcluster + fcluster) on
    their original states -> exact; larger ones: sparse weighted UPGMA (sparse_upgma.sparse_upgma)
    on the weighted points with exact Lance-Williams sums per tau-adjacent pair, lazy
    lower bounds resolved by brute force -> exact on the weighted points, so exact for the
    states whenever no micro-cluster merged distinct states.
No step needs n^2 memory: memory is O(n + edges between weighted points).
"""
from __future__ import annotations

import logging
import resource
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

from . import kernels as K
from .arrays import BoolArray, FloatArray, IntArray, Pairs
from .levels import LevelsOverBudget, levels_upgma
from .sparse_upgma import Rows, SparseOut, build_rows, sparse_upgma
from .radius_pairs import Grid, radius_pairs_d, estimate_edges
from .exact import exact_labels, DEFAULT_MEMORY_LIMIT

log = logging.getLogger(__name__)

ProgressFn = Callable[[int, int, str], None]
Progress = Optional[ProgressFn]

# above this many unique states the exact tau-pairs are counted on a random subset of this size
_EXACT_COUNT_SUBSET = 100_000


@dataclass(frozen=True)
class ClusterConfig:
    tau: float = 10.0
    # components with at most this many states are clustered by the exact reference (dense
    # fastcluster); larger ones by the sparse UPGMA, faster from about 1,000 states
    # (docs/benchmarks/clustering.md)
    exact_max_states: int = 1000
    # micro-cluster max d-radius, as a fraction of tau (0 = only exact duplicates merged:
    # the sparse path is then exact). Used in exact mode (up to `scale_above` states, or
    # above it while the exact tau-pairs fit `exact_max_edges`).
    snap_fraction: float = 0.0
    # above this many states the scale mode is used: micro-clusters start at
    # scale_snap_fraction * tau, pure-noise groups are merged (noise_sigma) and the density
    # control below applies. Measured cost in accuracy: docs/benchmarks/clustering.md.
    scale_above: int = 50000
    # above scale_above states the run still holds every exact tau-pair (exact mode) when the
    # estimated number between the unique states is at most this (about 45 bytes each); above it,
    # levels (below), which hold about max_edges node pairs and were 1.5-3.1x faster from 2.6e7
    # pairs (docs/decisions/0003, step 1b). 0 = scale mode above scale_above.
    exact_max_edges: float = 20e6
    scale_snap_fraction: float = 0.03
    # above exact_max_edges the run stays exact, by levels (curation/cluster/levels.py), while the
    # estimated exact tau-pairs are at most this: its memory is bounded by max_edges node pairs
    # per level, its time grows with the pairs (a 200k-state generated lake, about 6.5e8 pairs: 88 s,
    # 1.7 GB). Above it, or when no level fits the budget, the scale mode. 0 = no levels.
    levels_max_pairs: float = 2e9
    # memory limit for one exact (reference) component
    memory_limit: int = DEFAULT_MEMORY_LIMIT
    # position noise (m, per coordinate): groups whose spread is within noise_factor x this
    # at every future point are merged into one weighted Gaussian blob (0 disables). In scale
    # mode they are a fallback, used only when the density control's budget cannot be met
    # without them: at equal budgets, the partition agrees better with exact UPGMA without them
    # (docs/benchmarks/cluster_lakes.md)
    noise_sigma: float = 0.03
    noise_factor: float = 1.5
    # "fallback": noise groups only when the budget needs them (above); "always": in every
    # scale-mode run (the behaviour before 2026-12-12 evening, kept for comparison)
    noise_groups: str = "fallback"
    # model each micro-cluster as a Gaussian blob (Rice / folded-normal expected
    # distances) instead of a point at its centroid: removes the Jensen bias of snapping
    spread_correction: bool = True
    # density control (scale mode): the snap radius grows (x1.25 per step, at most
    # max_snap_fraction * tau) until at most max_points weighted points remain and the
    # estimated number of tau-pairs between them is at most max_edges. Exact levels hold about
    # max_edges node pairs per level.
    max_points: int = 400_000
    max_edges: float = 20e6
    max_snap_fraction: float = 0.3


@dataclass
class ClusterResult:
    labels: IntArray            # (n,) int64, 0..k-1
    exact: BoolArray            # (n,) bool
    report: dict[str, Any] = field(default_factory=dict)
    component: Optional[IntArray] = None  # (n,) int64 component id (conservative tau-graph)


def _peak_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _no_progress(done: int, total: int, what: str) -> None:
    """The progress callback when none is given."""


def dedup(z: np.ndarray) -> tuple[FloatArray, IntArray, FloatArray]:
    """unique rows, inverse (n,), counts."""
    zc = np.ascontiguousarray(z)
    v = zc.view(np.dtype((np.void, zc.dtype.itemsize * zc.shape[1]))).ravel()
    _, first, inv, cnt = np.unique(v, return_index=True, return_inverse=True, return_counts=True)
    return zc[first], inv.ravel().astype(np.int64), cnt.astype(np.float64)


def _ladder(U: FloatArray, w: FloatArray, eps: float, nv: float, noise_sigma: float, max_points: int | None,
            eps_max: float | None, max_edges: float | None,
            tau: float) -> tuple[IntArray, int, float, bool]:
    """Cut one bisection tree (noise groups when nv > 0) at the smallest radius on the eps ladder
    (x1.25 per step, at most eps_max) that meets the budget. Returns (leaf, nleaf, eps, fits)."""
    tree = K.snap_tree_full(U, w, float(max(eps, 0.0)), float(nv), float(max(eps, 0.0)), 12 * 2.5 * noise_sigma)
    while True:
        leaf, nleaf = K.cut_tree(*tree, float(eps), True)
        if max_edges is None or eps_max is None:
            return leaf, nleaf, eps, True
        fits = max_points is None or nleaf <= max_points
        if fits:
            _, R0 = K.weighted_centroids(leaf, nleaf, w, U)
            est = estimate_edges(R0, tau)
            log.debug("micro-clusters eps=%.3f noise groups=%s points=%d estimated tau-pairs=%.3g",
                      eps, nv > 0, nleaf, est)
            fits = est <= max_edges
        if fits or eps >= eps_max:
            return leaf, nleaf, eps, fits
        eps = min(eps * 1.25 if eps > 0 else 0.01 * eps_max, eps_max)


def micro_clusters(U: np.ndarray, w: np.ndarray, eps: float, noise_sigma: float = 0.0,
                   noise_factor: float = 1.5, max_points: int | None = None, eps_max: float | None = None,
                   max_edges: float | None = None, tau: float = 10.0, info: dict[str, bool] | None = None,
                   noise_fallback: bool = True
                   ) -> tuple[IntArray, FloatArray, FloatArray, FloatArray, FloatArray, float]:
    """Micro-clusters of the unique points: leaves of a bisection tree with max d-radius <= eps
    (or pure-noise groups, noise_sigma > 0). Density control (max_edges given): eps grows
    (x1.25 per step, at most eps_max) until there are at most max_points leaves and the
    estimated number of leaf pairs within tau (row sample) is at most max_edges. Under density
    control the noise groups are a fallback: the ladder is first tried without them, and they are
    used only if the budget is not met by eps_max without them (decision 0003, step 2);
    ``noise_fallback=False`` uses them from the start.

    Returns (rep id per unique point, rep centroids, rep weights, rep max d-radius,
    rep spread V (m,15), eps used). ``info``, if given, gets ``noise_groups``: whether they were used."""
    m = len(U)
    if (eps <= 0 and noise_sigma <= 0 and max_edges is None) or m <= 1:
        return np.arange(m), U.copy(), w.copy(), np.zeros(m), np.zeros((m, 15)), eps
    nv = (noise_factor * noise_sigma) ** 2 if noise_sigma > 0 else 0.0
    # pure noise of sigma per coordinate: d to the centroid ~ 12 * 1.25 sigma; cap outliers
    controlled = max_edges is not None and eps_max is not None
    if controlled and nv > 0 and noise_fallback:
        leaf, nleaf, eps1, fits = _ladder(U, w, eps, 0.0, noise_sigma, max_points, eps_max, max_edges, tau)
        if fits:
            eps = eps1
            nv = 0.0
        else:
            del leaf
            leaf, nleaf, eps, _ = _ladder(U, w, eps, nv, noise_sigma, max_points, eps_max, max_edges, tau)
    else:
        leaf, nleaf, eps, _ = _ladder(U, w, eps, nv, noise_sigma, max_points, eps_max, max_edges, tau)
    if info is not None:
        info["noise_groups"] = nv > 0
    W, R = K.weighted_centroids(leaf, nleaf, w, U)
    dd = np.empty(m)
    K.pairs_nb(np.vstack([U, R]), np.arange(m, dtype=np.int64), (leaf + m).astype(np.int64), dd)
    rmax = np.zeros(nleaf)
    np.maximum.at(rmax, leaf, dd)
    # spread per rep: isotropic variance per future point, variance per scalar
    V = K.group_spreads(leaf, nleaf, w, U, R, W)
    return leaf.astype(np.int64), R, W, rmax, V, eps


def _pairs_piece(positions: tuple[int, int], grid: Grid) -> Pairs:
    """Ray task: the neighbour pairs found from one contiguous range of grid-sorted positions (one thread)."""
    return grid.pairs(*positions)


def _exact_piece(batch: list[IntArray], z: FloatArray, tau: float, memory_limit: int) -> list[IntArray]:
    """Ray task: the exact reference on a batch of small components (state index arrays)."""
    return [exact_labels(z[idx], tau, memory_limit) for idx in batch]


SparsePiece = tuple[FloatArray, FloatArray, FloatArray, IntArray, IntArray, FloatArray]


def _sparse_piece(piece: SparsePiece, tau: float) -> SparseOut:
    """Ray task: sparse weighted UPGMA of one large component (its points and tau-edges)."""
    P, V, w, li, lj, ld = piece
    return sparse_upgma(P, V, w, li, lj, ld, tau)


def _ray_pieces(backend: str) -> int:
    from curation.backends import ray_workers

    return 4 * ray_workers() if backend == "ray" else 1


def _batches(sizes: IntArray, pieces: int) -> list[IntArray]:
    """Split items (in order) into at most ``pieces`` contiguous batches of about equal size**2 work."""
    work = np.cumsum(sizes.astype(np.float64) ** 2)
    if len(work) == 0:
        return []
    cuts = np.searchsorted(work, work[-1] * np.arange(1, pieces) / pieces, side="right")
    bounds = np.unique(np.concatenate([[0], cuts, [len(sizes)]]))
    return [np.arange(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def _sparse_on_ray(P: FloatArray, V: FloatArray, w: FloatArray, li: IntArray, lj: IntArray, ld: FloatArray,
                   tau: float, comp: IntArray, backend: str) -> SparseOut:
    """sparse_upgma per large component, one Ray task each; roots mapped back to global ids."""
    from curation.backends import map_pieces

    ucomp, cinv = np.unique(comp, return_inverse=True)
    cinv = cinv.ravel()
    members = [np.flatnonzero(cinv == k) for k in range(len(ucomp))]   # increasing: ties break alike
    loc = np.empty(len(P), np.int64)
    for mem in members:
        loc[mem] = np.arange(len(mem))
    ecomp = cinv[li]
    pieces = []
    for k, mem in enumerate(members):
        e = np.flatnonzero(ecomp == k)
        pieces.append((np.ascontiguousarray(P[mem]), np.ascontiguousarray(V[mem]), w[mem],
                       loc[li[e]], loc[lj[e]], ld[e]))
    parts = map_pieces(_sparse_piece, pieces, {"tau": tau}, backend)
    root = np.empty(len(P), np.int64)
    nmerge = nres = 0
    rpairs = 0.0
    for mem, (r, a, b, c) in zip(members, parts, strict=True):
        root[mem] = mem[r]
        nmerge += int(a); nres += int(b); rpairs += float(c)
    return root, nmerge, nres, rpairs


def _canonical(labels: IntArray, exact: BoolArray, rep: dict[str, Any]) -> IntArray:
    """Labels 0..k-1 by first appearance; cluster counts into the report."""
    _, first, inv_l = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    labels = rank[inv_l.ravel()]
    rep["clusters"] = int(len(first))
    cnt = np.bincount(labels)
    rep["singletons"] = int((cnt == 1).sum())
    rep["largest_cluster"] = int(cnt.max())
    rep["states_exact"] = int(exact.sum())
    return labels


# ---- the steps of cluster(), in the order it runs them ------------------------------------------

@dataclass(frozen=True)
class _Unique:
    """The distinct rows of the states: state s is ``U[inv[s]]``; ``w[u]`` states share row u."""
    U: FloatArray
    inv: IntArray
    w: FloatArray


def _unique_states(z: FloatArray, rep: dict[str, Any], prog: ProgressFn) -> _Unique:
    """Exact duplicates become one weighted point (pipeline step 1: exact, DESIGN fact 3)."""
    t0 = time.perf_counter()
    U, inv, w = dedup(z)
    rep["seconds"]["dedup"] = time.perf_counter() - t0
    rep["unique"] = len(U)
    prog(1, 6, "dedup")
    return _Unique(U, inv, w)


@dataclass(frozen=True)
class _Plan:
    """How the run clusters: exact or scale mode, and whether exact levels are tried first."""
    scale: bool     # scale mode (micro-clusters under density control) unless the levels run
    levels: bool    # too many tau-pairs to hold, few enough to sum: try exact by levels
    started: float  # perf_counter() when planning began (the micro-clusters' seconds count from it)


def _plan(U: FloatArray, n: int, tau: float, cfg: ClusterConfig, rep: dict[str, Any]) -> _Plan:
    """The mode: exact up to ``scale_above`` states; above it, exact while the estimated tau-pairs
    between the unique states fit ``exact_max_edges``, exact by levels while they are at most
    ``levels_max_pairs``, else the scale mode. The estimate goes into the report."""
    t0 = time.perf_counter()
    scale = n > cfg.scale_above
    est = None
    if scale and (cfg.exact_max_edges > 0 or cfg.levels_max_pairs > 0):
        # exact whenever its tau-pairs fit the budget (a sampled count, decision 0003); large
        # sets are counted on a random subset and scaled by the share of pairs it holds
        mu = len(U)
        if mu > _EXACT_COUNT_SUBSET:
            sub = np.sort(np.random.default_rng(0).choice(mu, _EXACT_COUNT_SUBSET, replace=False))
            k = _EXACT_COUNT_SUBSET
            est = estimate_edges(U[sub], tau) * (mu * (mu - 1.0)) / (k * (k - 1.0))
        else:
            est = estimate_edges(U, tau)
        rep["exact_pairs_estimate"] = float(est)
        if cfg.exact_max_edges > 0:
            scale = est > cfg.exact_max_edges
    levels = scale and cfg.levels_max_pairs > 0 and est is not None and est <= cfg.levels_max_pairs
    return _Plan(scale, levels, t0)


def _cluster_levels(unique: _Unique, tau: float, cfg: ClusterConfig, rep: dict[str, Any], prog: ProgressFn,
                    t0: float) -> ClusterResult:
    """The exact levels path (decision 0003, step 1b): every state exact. The tau-components are not
    computed (that would hold the tau-pairs), so the whole set counts as one component."""
    n = len(unique.inv)
    sec = rep["seconds"]
    sec["plan"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    lab_u, lrep = levels_upgma(unique.U, unique.w, tau, cfg.max_edges, progress=prog)
    sec["levels"] = time.perf_counter() - t1
    rep.update(scale_mode=False, mode="levels", levels=lrep["levels"], points=len(unique.U), snap_radius=0.0,
               edges=int(lrep["peak_edges"]), components=1, largest_component=n, sparse_components=0,
               sparse_states=0, exact_reference_components=0, shards=len(lrep["levels"]),
               noise_groups=False)
    exact = np.ones(n, bool)
    labels = _canonical(lab_u[unique.inv], exact, rep)
    rep["peak_rss_bytes"] = _peak_rss_bytes()
    rep["edge_bytes_estimate"] = int(rep["edges"] * 64)
    prog(6, 6, "done")
    log.info("clustered %d states exactly in %d levels: %s", n, len(lrep["levels"]),
             {k: v for k, v in rep.items() if k not in ("seconds", "levels")})
    return ClusterResult(labels, exact, rep, np.zeros(n, np.int64))


@dataclass(frozen=True)
class _Points:
    """The weighted points the linkage runs on: the micro-clusters of the unique states."""
    leaf: IntArray    # (u,) point of each unique state
    P: FloatArray     # (m, 27) weighted centroids
    W: FloatArray     # (m,) weights (states per point)
    rmax: FloatArray  # (m,) max d-radius of each point's states (0: one unique state)
    V: FloatArray     # (m, 15) spread of each point's states
    eps: float        # snap radius used


def _points(unique: _Unique, tau: float, cfg: ClusterConfig, plan: _Plan, rep: dict[str, Any],
            prog: ProgressFn) -> _Points:
    """Micro-clusters of the unique states (pipeline step 2): in exact mode at ``snap_fraction``,
    in scale mode from ``scale_snap_fraction`` under the density control, noise groups included."""
    scale = plan.scale
    rep["scale_mode"] = scale
    rep["mode"] = "scale" if scale else "exact"
    eps = (cfg.scale_snap_fraction if scale else cfg.snap_fraction) * tau
    noise = cfg.noise_sigma if scale else 0.0
    mc_info: dict[str, bool] = {}
    leaf, P, W, rmax, V, eps = micro_clusters(unique.U, unique.w, eps, noise, cfg.noise_factor,
                                              cfg.max_points if scale else None,
                                              cfg.max_snap_fraction * tau if scale else None,
                                              cfg.max_edges if scale else None, tau, mc_info,
                                              cfg.noise_groups != "always")
    rep["noise_groups"] = bool(mc_info.get("noise_groups", False))
    rep["seconds"]["micro_clusters"] = time.perf_counter() - plan.started
    rep["points"] = len(P)
    rep["snap_radius"] = eps
    prog(2, 6, "micro-clusters")
    return _Points(leaf, P, W, rmax, V, eps)


def _neighbours(points: _Points, tau: float, backend: str, rep: dict[str, Any], prog: ProgressFn) -> Pairs:
    """Every point pair with d <= tau + R_a + R_b (pipeline step 3: radius search, exact d filter),
    as (i, j, d); with Ray, contiguous ranges of the grid-sorted points are searched as tasks."""
    t0 = time.perf_counter()
    if backend == "ray" and len(points.P) >= 2:
        from curation.backends import map_pieces

        grid = Grid(points.P, tau, points.rmax)
        parts = map_pieces(_pairs_piece, grid.split(_ray_pieces(backend)), {"grid": grid}, backend)
        ii, jj, dd = (np.concatenate([p[k] for p in parts]) for k in range(3))
        del grid, parts
    else:
        ii, jj, dd = radius_pairs_d(points.P, tau, points.rmax)
    rep["seconds"]["neighbours"] = time.perf_counter() - t0
    rep["edges"] = int(len(ii))
    prog(3, 6, "neighbours")
    return ii, jj, dd


@dataclass(frozen=True)
class _Components:
    """Connected components of the conservative graph over the points (pipeline step 4)."""
    count: int
    of_point: IntArray     # (m,) component of each point
    states: IntArray       # (count,) states in each component
    state_point: IntArray  # (n,) point of each state
    of_state: IntArray     # (n,) component of each state
    small: BoolArray       # (count,) at most exact_max_states states: the exact reference solves it


def _components(points: _Points, pairs: Pairs, inv: IntArray, cfg: ClusterConfig, rep: dict[str, Any],
                prog: ProgressFn) -> _Components:
    """Components of d(c_a, c_b) <= tau + R_a + R_b: a superset of the state-level tau-graph, so each
    is a union of true components and is clustered on its own."""
    t0 = time.perf_counter()
    ii, jj, _ = pairs
    ncomp, comp_p = K.components_nb(len(points.P), np.asarray(ii, np.int64), np.asarray(jj, np.int64))
    ncomp = int(ncomp)
    comp_states = np.bincount(comp_p, weights=points.W, minlength=ncomp).astype(np.int64)
    state_point = points.leaf[inv]
    state_comp = comp_p[state_point]
    rep["seconds"]["components"] = time.perf_counter() - t0
    rep["components"] = int(ncomp)
    rep["largest_component"] = int(comp_states.max())
    prog(4, 6, "components")
    small = comp_states <= cfg.exact_max_states
    return _Components(ncomp, comp_p, comp_states, state_point, state_comp, small)


@dataclass(frozen=True)
class _SparseJob:
    """The sparse UPGMA of the large components, running in a thread."""
    future: Future[SparseOut]
    points: IntArray   # the points in large components, in the order the job numbers them


def _large_edges(points: _Points, pairs: Pairs, comps: _Components, tau: float,
                 cfg: ClusterConfig) -> tuple[IntArray, FloatArray, FloatArray, Pairs]:
    """The points in large components (pl, their centroids and spreads) and the edges between them
    that can be within tau, with d as the sparse UPGMA needs it. May overwrite ``pairs``."""
    P, V, rmax = points.P, points.V, points.rmax
    m = len(P)
    ii, jj, dd = pairs
    pl = np.flatnonzero(~comps.small[comps.of_point])   # points in large components
    pure = not (rmax > 0).any()                         # every point is one unique state
    # the spread model's distance is >= the centroids' (Jensen: E|X| >= |E X|), so only the
    # edges whose centroids are within tau can be within tau
    dmax = np.inf if not (rmax[pl] > 0).any() else tau
    if len(pl) == m and dmax == np.inf:                 # all of them, nothing to drop: no copy
        li, lj, ld, Pl, Vl = ii, jj, dd, P, V
    else:
        loc = -np.ones(m, np.int64)
        loc[pl] = np.arange(len(pl))
        # in place: the pairs are not needed after this (the components are done)
        ii = np.asarray(ii, np.int64); jj = np.asarray(jj, np.int64); dd = np.asarray(dd, np.float64)
        q = K.edges_within_inplace(ii, jj, dd, loc, dmax)
        li, lj, ld = ii[:q], jj[:q], dd[:q]
        Pl = np.ascontiguousarray(P[pl]); Vl = np.ascontiguousarray(V[pl])
    if pure:
        # the edges are exactly the pairs within tau, and the search summed d in the
        # reference's order (Grid.reference_distances)
        pass
    elif dmax == np.inf:
        # the large components' points are unique states: d again in the summation order of
        # the reference's matrix (the search sums with an early exit, in another order)
        ld = np.empty(len(li)); K.pairs_nb(Pl, li, lj, ld)
    elif cfg.spread_correction:
        K.pairs_c_nb(Pl, Vl, li, lj, ld)
        k2 = ld <= tau
        li, lj, ld = li[k2], lj[k2], ld[k2]
    else:
        Vl = np.zeros_like(Vl)
    return pl, Pl, Vl, (li, lj, ld)


def _run_sparse(Pl: FloatArray, Vl: FloatArray, Wl: FloatArray, edges: Pairs, comp: IntArray,
                rows: Rows | None, tau: float, backend: str, sec: dict[str, float], t0: float) -> SparseOut:
    """The sparse UPGMA job: one run over all large components, or one Ray task per component."""
    li, lj, ld = edges
    if backend == "ray":
        out = _sparse_on_ray(Pl, Vl, Wl, li, lj, ld, tau, comp, backend)
    else:
        out = sparse_upgma(Pl, Vl, Wl, li, lj, ld, tau, rows)
    sec["sparse_upgma"] = time.perf_counter() - t0
    return out


def _start_sparse(points: _Points, pairs: Pairs, comps: _Components, tau: float, cfg: ClusterConfig,
                  backend: str, rep: dict[str, Any], prog: ProgressFn) -> _SparseJob | None:
    """Pipeline step 5, large components: the sparse weighted UPGMA on their weighted points, started
    in a thread (numba releases the GIL) while the caller runs the small components. None when
    there are none. ``pairs`` may be overwritten: the caller drops it after this."""
    large = np.flatnonzero(~comps.small)
    rep["sparse_components"] = int(len(large))
    rep["sparse_states"] = int(comps.states[large].sum()) if len(large) else 0
    if not len(large):
        return None
    t0 = time.perf_counter()
    pl, Pl, Vl, edges = _large_edges(points, pairs, comps, tau, cfg)
    del pairs
    rep["sparse_points"] = int(len(pl))
    rep["sparse_edges"] = int(len(edges[0]))
    prog(5, 6, "sparse upgma")
    # the rows are built here, on all threads, before the merge loop goes to its thread
    rows = build_rows(edges[0], edges[1], len(Pl)) if backend != "ray" else None
    pool = ThreadPoolExecutor(max_workers=1)
    # the job holds the only references to the edges: they are freed when it ends
    future = pool.submit(_run_sparse, Pl, Vl, points.W[pl], edges, comps.of_point[pl], rows, tau, backend,
                         rep["seconds"], t0)
    pool.shutdown(wait=False)
    return _SparseJob(future, pl)


@dataclass
class _Labels:
    """Labels being filled in, component by component (-1: not yet), and which states are exact."""
    labels: IntArray
    exact: BoolArray
    next_label: int = 0

    def put(self, idx: IntArray, lab: IntArray) -> None:
        """States ``idx`` get the component-local labels ``lab`` (0..k-1), shifted past those given."""
        self.labels[idx] = lab + self.next_label
        self.next_label += int(lab.max()) + 1


def _solve_small(z: FloatArray, inv: IntArray, comps: _Components, tau: float, cfg: ClusterConfig,
                 backend: str, rep: dict[str, Any], prog: ProgressFn) -> _Labels:
    """Pipeline step 5, small components: the exact reference on their original states (singletons
    vectorised; with Ray, in batches of about equal work). Their states are exact."""
    n = len(z)
    out = _Labels(-np.ones(n, np.int64), np.zeros(n, bool))
    t0 = time.perf_counter()
    order = np.argsort(comps.of_state, kind="stable")
    starts = np.searchsorted(comps.of_state[order], np.arange(comps.count + 1))
    one = np.flatnonzero(comps.small & (comps.states == 1))
    if len(one):
        idx = order[starts[one]]
        out.labels[idx] = np.arange(len(one)) + out.next_label
        out.next_label += len(one)
    multi = np.flatnonzero(comps.small & (comps.states > 1))
    rep["exact_reference_components"] = int(len(multi))
    if backend == "ray" and len(multi):
        from curation.backends import map_pieces

        members = [order[starts[c]:starts[c + 1]] for c in multi]
        batches = _batches(comps.states[multi], _ray_pieces(backend))
        parts = map_pieces(_exact_piece, [[members[q] for q in b] for b in batches],
                           {"z": z, "tau": tau, "memory_limit": cfg.memory_limit}, backend)
        for b, labs in zip(batches, parts, strict=True):
            for q, lab in zip(b, labs, strict=True):
                out.put(members[q], lab)
    for q, c in enumerate(multi if backend != "ray" else ()):
        idx = order[starts[c]:starts[c + 1]]
        if len(np.unique(inv[idx])) == 1:
            lab = np.zeros(len(idx), np.int64)
        else:
            lab = exact_labels(z[idx], tau, cfg.memory_limit)
        out.put(idx, lab)
        if q % 1000 == 0:
            prog(q, len(multi), "exact components")
    out.exact[comps.small[comps.of_state]] = True
    rep["seconds"]["exact_components"] = time.perf_counter() - t0
    return out


def _join_sparse(job: _SparseJob | None, points: _Points, comps: _Components, out: _Labels,
                 rep: dict[str, Any]) -> None:
    """Waits for the sparse job and labels the large components' states after the small ones'.
    They are exact where all of their component's weighted points are single unique states."""
    if job is None:
        rep["seconds"]["sparse_upgma"] = 0.0
        return
    root, nmerge, nres, rpairs = job.future.result()
    rep["sparse_merges"] = int(nmerge)
    rep["sparse_resolved_pairs"] = int(nres)
    rep["sparse_resolved_point_pairs"] = float(rpairs)
    m = len(points.P)
    _, root_lab = np.unique(root, return_inverse=True)
    point_lab = -np.ones(m, np.int64)
    point_lab[job.points] = root_lab.ravel() + out.next_label
    st = np.flatnonzero(~comps.small[comps.of_state])
    out.labels[st] = point_lab[comps.state_point[st]]
    pure = np.bincount(points.leaf, minlength=m) == 1   # point = one unique state vector
    comp_pure = np.ones(comps.count, bool)
    np.logical_and.at(comp_pure, comps.of_point, pure)
    out.exact[st] = comp_pure[comps.of_state[st]]


def _result(out: _Labels, comps: _Components, rep: dict[str, Any], prog: ProgressFn) -> ClusterResult:
    """The last step: labels 0..k-1 by first appearance, and the report's totals."""
    labels = _canonical(out.labels, out.exact, rep)
    rep["shards"] = rep["sparse_components"]
    rep["peak_rss_bytes"] = _peak_rss_bytes()
    rep["edge_bytes_estimate"] = int(rep["edges"] * 24 + rep.get("sparse_edges", 0) * 48)
    prog(6, 6, "done")
    log.info("clustered %d states: %s", len(labels), {k: v for k, v in rep.items() if k != "seconds"})
    return ClusterResult(labels, out.exact, rep, comps.of_state)


def cluster(z: np.ndarray, tau: float | None = None, config: ClusterConfig | None = None,
            progress: Progress = None, backend: str = "local") -> ClusterResult:
    """Flat UPGMA clusters of the rows of ``z`` cut at ``tau``.

    The steps (module docstring): unique states -> plan (exact, levels or scale mode) -> weighted
    points -> neighbour pairs -> components -> solve (large components by the sparse UPGMA in a
    thread, small ones by the exact reference meanwhile) -> labels.

    ``backend='ray'`` runs the shards as Ray tasks: the neighbour search in contiguous ranges of
    grid-sorted points, the small components in batches through the exact reference, and each large
    component's sparse UPGMA as its own task. The pieces share nothing and are merged in a fixed
    order, so the result equals the local one (up to exact ties between merge heights, which
    exact UPGMA itself leaves open)."""
    cfg = config or ClusterConfig()
    if cfg.noise_groups not in ("fallback", "always"):
        raise ValueError(f"ClusterConfig.noise_groups must be 'fallback' or 'always', got {cfg.noise_groups!r}")
    tau = float(cfg.tau if tau is None else tau)
    z = np.ascontiguousarray(z, dtype=np.float64)
    n = len(z)
    rep: dict[str, Any] = {"n": n, "tau": tau, "seconds": {}}
    prog: ProgressFn = progress or _no_progress
    if n == 0:
        return ClusterResult(np.zeros(0, np.int64), np.zeros(0, bool), rep, np.zeros(0, np.int64))

    unique = _unique_states(z, rep, prog)
    plan = _plan(unique.U, n, tau, cfg, rep)
    if plan.levels:
        try:
            return _cluster_levels(unique, tau, cfg, rep, prog, plan.started)
        except LevelsOverBudget as e:
            log.warning("exact levels do not fit the edge budget, scale mode instead: %s", e)
            rep["levels_fallback"] = str(e)
    points = _points(unique, tau, cfg, plan, rep, prog)
    pairs = _neighbours(points, tau, backend, rep, prog)
    comps = _components(points, pairs, unique.inv, cfg, rep, prog)
    job = _start_sparse(points, pairs, comps, tau, cfg, backend, rep, prog)
    del pairs          # free the conservative edge list during the merge loop
    out = _solve_small(z, unique.inv, comps, tau, cfg, backend, rep, prog)
    _join_sparse(job, points, comps, out, rep)
    return _result(out, comps, rep, prog)
