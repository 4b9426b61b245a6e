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
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from . import kernels as K
from .levels import LevelsOverBudget, levels_upgma
from .sparse_upgma import build_rows, sparse_upgma
from .radius_pairs import Grid, radius_pairs_d, estimate_edges
from .exact import exact_labels, DEFAULT_MEMORY_LIMIT

log = logging.getLogger(__name__)

Progress = Optional[Callable[[int, int, str], None]]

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
    # incremental runs: when the components touched by the new states hold at least this share
    # of the previous states, the whole lake is re-clustered (curation/cluster/incremental.py)
    full_recluster_share: float = 0.5


@dataclass
class ClusterResult:
    labels: np.ndarray          # (n,) int64, 0..k-1
    exact: np.ndarray           # (n,) bool
    report: dict = field(default_factory=dict)
    component: Optional[np.ndarray] = None  # (n,) int64 component id (conservative tau-graph)


def _peak_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def dedup(z: np.ndarray):
    """unique rows, inverse (n,), counts."""
    zc = np.ascontiguousarray(z)
    v = zc.view(np.dtype((np.void, zc.dtype.itemsize * zc.shape[1]))).ravel()
    _, first, inv, cnt = np.unique(v, return_index=True, return_inverse=True, return_counts=True)
    return zc[first], inv.ravel().astype(np.int64), cnt.astype(np.float64)


def _ladder(U, w, eps, nv, noise_sigma, max_points, eps_max, max_edges, tau):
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
                   max_edges: float | None = None, tau: float = 10.0, info: dict | None = None,
                   noise_fallback: bool = True):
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


def _pairs_piece(positions: tuple[int, int], grid: Grid):
    """Ray task: the neighbour pairs found from one contiguous range of grid-sorted positions (one thread)."""
    return grid.pairs(*positions)


def _exact_piece(batch: list[np.ndarray], z: np.ndarray, tau: float, memory_limit: int) -> list[np.ndarray]:
    """Ray task: the exact reference on a batch of small components (state index arrays)."""
    return [exact_labels(z[idx], tau, memory_limit) for idx in batch]


def _sparse_piece(piece: tuple, tau: float):
    """Ray task: sparse weighted UPGMA of one large component (its points and tau-edges)."""
    P, V, w, li, lj, ld = piece
    return sparse_upgma(P, V, w, li, lj, ld, tau)


def _ray_pieces(backend: str) -> int:
    from curation.backends import ray_workers

    return 4 * ray_workers() if backend == "ray" else 1


def _batches(sizes: np.ndarray, pieces: int) -> list[np.ndarray]:
    """Split items (in order) into at most ``pieces`` contiguous batches of about equal size**2 work."""
    work = np.cumsum(sizes.astype(np.float64) ** 2)
    if len(work) == 0:
        return []
    cuts = np.searchsorted(work, work[-1] * np.arange(1, pieces) / pieces, side="right")
    bounds = np.unique(np.concatenate([[0], cuts, [len(sizes)]]))
    return [np.arange(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def _sparse_on_ray(P, V, w, li, lj, ld, tau, comp, backend):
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


def _canonical(labels: np.ndarray, exact: np.ndarray, rep: dict) -> np.ndarray:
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


def _cluster_levels(z, U, inv, w, tau, cfg, rep, prog, t0) -> ClusterResult:
    """The exact levels path (decision 0003, step 1b): every state exact. The tau-components are not
    computed (that would hold the tau-pairs), so the whole set counts as one component: an
    incremental run then re-clusters all of it, which equals a full run by construction."""
    n = len(z)
    sec = rep["seconds"]
    sec["plan"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    lab_u, lrep = levels_upgma(U, w, tau, cfg.max_edges, progress=prog)
    sec["levels"] = time.perf_counter() - t1
    rep.update(scale_mode=False, mode="levels", levels=lrep["levels"], points=len(U), snap_radius=0.0,
               edges=int(lrep["peak_edges"]), components=1, largest_component=n, sparse_components=0,
               sparse_states=0, exact_reference_components=0, shards=len(lrep["levels"]),
               noise_groups=False)
    exact = np.ones(n, bool)
    labels = _canonical(lab_u[inv], exact, rep)
    rep["peak_rss_bytes"] = _peak_rss_bytes()
    rep["edge_bytes_estimate"] = int(rep["edges"] * 64)
    prog(6, 6, "done")
    log.info("clustered %d states exactly in %d levels: %s", n, len(lrep["levels"]),
             {k: v for k, v in rep.items() if k not in ("seconds", "levels")})
    return ClusterResult(labels, exact, rep, np.zeros(n, np.int64))


def cluster(z: np.ndarray, tau: float | None = None, config: ClusterConfig | None = None,
            progress: Progress = None, backend: str = "local") -> ClusterResult:
    """Flat UPGMA clusters of the rows of ``z`` cut at ``tau``.

    ``backend='ray'`` runs the shards as Ray tasks: the neighbour search in contiguous ranges of
    grid-sorted points, the small components in batches through the exact reference, and each large
    component's sparse UPGMA as its own task. The pieces share nothing and are merged in a fixed
    order, so the result equals the local one (up to exact ties between merge heights, which
    exact UPGMA itself leaves open)."""
    cfg = config or ClusterConfig()
    if cfg.noise_groups not in ("fallback", "always"):
        raise ValueError(f"ClusterConfig.noise_groups must be 'fallback' or 'always', got {cfg.noise_groups!r}")
    if tau is None:
        tau = cfg.tau
    tau = float(tau)
    z = np.ascontiguousarray(z, dtype=np.float64)
    n = len(z)
    rep: dict = {"n": n, "tau": tau, "seconds": {}}
    sec = rep["seconds"]
    prog = progress or (lambda done, total, what: None)
    if n == 0:
        return ClusterResult(np.zeros(0, np.int64), np.zeros(0, bool), rep, np.zeros(0, np.int64))

    t0 = time.perf_counter()
    U, inv, w = dedup(z)
    sec["dedup"] = time.perf_counter() - t0
    rep["unique"] = len(U)
    prog(1, 6, "dedup")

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
    if scale and cfg.levels_max_pairs > 0 and est is not None and est <= cfg.levels_max_pairs:
        # too many tau-pairs to hold, few enough to sum: exact by levels, in bounded memory
        try:
            return _cluster_levels(z, U, inv, w, tau, cfg, rep, prog, t0)
        except LevelsOverBudget as e:
            log.warning("exact levels do not fit the edge budget, scale mode instead: %s", e)
            rep["levels_fallback"] = str(e)
    rep["scale_mode"] = scale
    rep["mode"] = "scale" if scale else "exact"
    eps = (cfg.scale_snap_fraction if scale else cfg.snap_fraction) * tau
    noise = cfg.noise_sigma if scale else 0.0
    mc_info: dict = {}
    leaf, P, W, rmax, V, eps = micro_clusters(U, w, eps, noise, cfg.noise_factor,
                                              cfg.max_points if scale else None,
                                              cfg.max_snap_fraction * tau if scale else None,
                                              cfg.max_edges if scale else None, tau, mc_info,
                                              cfg.noise_groups != "always")
    rep["noise_groups"] = bool(mc_info.get("noise_groups", False))
    sec["micro_clusters"] = time.perf_counter() - t0
    m = len(P)
    rep["points"] = m
    rep["snap_radius"] = eps
    prog(2, 6, "micro-clusters")

    t0 = time.perf_counter()
    if backend == "ray" and m >= 2:
        from curation.backends import map_pieces

        grid = Grid(P, tau, rmax)
        parts = map_pieces(_pairs_piece, grid.split(_ray_pieces(backend)), {"grid": grid}, backend)
        ii, jj, dd = (np.concatenate([p[k] for p in parts]) for k in range(3))
        del grid, parts
    else:
        ii, jj, dd = radius_pairs_d(P, tau, rmax)
    sec["neighbours"] = time.perf_counter() - t0
    rep["edges"] = int(len(ii))
    prog(3, 6, "neighbours")

    t0 = time.perf_counter()
    ncomp, comp_p = K.components_nb(m, np.asarray(ii, np.int64), np.asarray(jj, np.int64))
    ncomp = int(ncomp)
    comp_states = np.bincount(comp_p, weights=W, minlength=ncomp).astype(np.int64)
    state_point = leaf[inv]
    state_comp = comp_p[state_point]
    sec["components"] = time.perf_counter() - t0
    rep["components"] = int(ncomp)
    rep["largest_component"] = int(comp_states.max())
    prog(4, 6, "components")

    labels = -np.ones(n, np.int64)
    exact = np.zeros(n, bool)
    small = comp_states <= cfg.exact_max_states

    # ---- large components: sparse weighted UPGMA on the weighted points, in a thread (numba
    # releases the GIL) while this thread runs the small components through the reference
    large = np.flatnonzero(~small)
    rep["sparse_components"] = int(len(large))
    rep["sparse_states"] = int(comp_states[large].sum()) if len(large) else 0
    sparse_job = None
    if len(large):
        t0 = time.perf_counter()
        pl = np.flatnonzero(~small[comp_p])           # points in large components
        pure = not (rmax > 0).any()                   # every point is one unique state
        # the spread model's distance is >= the centroids' (Jensen: E|X| >= |E X|), so only the
        # edges whose centroids are within tau can be within tau
        dmax = np.inf if not (rmax[pl] > 0).any() else tau
        if len(pl) == m and dmax == np.inf:           # all of them, nothing to drop: no copy
            li, lj, ld, Pl, Vl = ii, jj, dd, P, V
        else:
            loc = -np.ones(m, np.int64)
            loc[pl] = np.arange(len(pl))
            # in place: ii / jj / dd are not needed after this (components are done)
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
        rep["sparse_points"] = int(len(pl))
        rep["sparse_edges"] = int(len(li))
        prog(5, 6, "sparse upgma")

        # the rows are built here, on all threads, before the merge loop goes to its thread
        rows = build_rows(li, lj, len(Pl)) if backend != "ray" else None

        def run_sparse(Pl=Pl, Vl=Vl, Wl=W[pl], li=li, lj=lj, ld=ld, comp=comp_p[pl], t0=t0, rows=rows):
            if backend == "ray":
                out = _sparse_on_ray(Pl, Vl, Wl, li, lj, ld, tau, comp, backend)
            else:
                out = sparse_upgma(Pl, Vl, Wl, li, lj, ld, tau, rows)
            sec["sparse_upgma"] = time.perf_counter() - t0
            return out

        del li, lj, ld, Pl, Vl, rows
        pool = ThreadPoolExecutor(max_workers=1)
        sparse_job = pool.submit(run_sparse)
        pool.shutdown(wait=False)
    del ii, jj, dd     # free the conservative edge list during the merge loop

    # ---- small components: the exact reference on the original states
    t0 = time.perf_counter()
    order = np.argsort(state_comp, kind="stable")
    starts = np.searchsorted(state_comp[order], np.arange(ncomp + 1))
    next_label = 0
    # components of one state: singletons (vectorised)
    one = np.flatnonzero(small & (comp_states == 1))
    if len(one):
        idx = order[starts[one]]
        labels[idx] = np.arange(len(one)) + next_label
        next_label += len(one)
    multi = np.flatnonzero(small & (comp_states > 1))
    rep["exact_reference_components"] = int(len(multi))
    if backend == "ray" and len(multi):
        from curation.backends import map_pieces

        comps = [order[starts[c]:starts[c + 1]] for c in multi]
        batches = _batches(comp_states[multi], _ray_pieces(backend))
        parts = map_pieces(_exact_piece, [[comps[q] for q in b] for b in batches],
                           {"z": z, "tau": tau, "memory_limit": cfg.memory_limit}, backend)
        for b, labs in zip(batches, parts, strict=True):
            for q, lab in zip(b, labs, strict=True):
                labels[comps[q]] = lab + next_label
                next_label += int(lab.max()) + 1
    for q, c in enumerate(multi if backend != "ray" else ()):
        idx = order[starts[c]:starts[c + 1]]
        if len(np.unique(inv[idx])) == 1:
            lab = np.zeros(len(idx), np.int64)
        else:
            lab = exact_labels(z[idx], tau, cfg.memory_limit)
        labels[idx] = lab + next_label
        next_label += int(lab.max()) + 1
        if q % 1000 == 0:
            prog(q, len(multi), "exact components")
    exact[small[state_comp]] = True
    sec["exact_components"] = time.perf_counter() - t0

    if sparse_job is not None:
        root, nmerge, nres, rpairs = sparse_job.result()
        rep["sparse_merges"] = int(nmerge)
        rep["sparse_resolved_pairs"] = int(nres)
        rep["sparse_resolved_point_pairs"] = float(rpairs)
        _, root_lab = np.unique(root, return_inverse=True)
        point_lab = -np.ones(m, np.int64)
        point_lab[pl] = root_lab.ravel() + next_label
        st = np.flatnonzero(~small[state_comp])
        labels[st] = point_lab[state_point[st]]
        # exact where the component's weighted points are all single unique points
        pure = np.bincount(leaf, minlength=m) == 1   # point = one unique state vector
        comp_pure = np.ones(ncomp, bool)
        np.logical_and.at(comp_pure, comp_p, pure)
        exact[st] = comp_pure[state_comp[st]]
    else:
        sec["sparse_upgma"] = 0.0

    labels = _canonical(labels, exact, rep)
    rep["shards"] = int(len(large))
    rep["peak_rss_bytes"] = _peak_rss_bytes()
    rep["edge_bytes_estimate"] = int(rep["edges"] * 24 + rep.get("sparse_edges", 0) * 48)
    prog(6, 6, "done")
    log.info("clustered %d states: %s", n, {k: v for k, v in rep.items() if k != "seconds"})
    return ClusterResult(labels, exact, rep, state_comp)
