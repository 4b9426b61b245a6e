"""The lake's clustering summary: micro-clusters that every night starts from and updates.

A micro-cluster is a BIRCH / CluStream clustering feature of the states it holds: their count
``weight``, the sum of their 27-vectors ``linear`` and the sums of squares ``square`` (per future
point ``x² + y²``, per scalar its square), plus ``rmax``, an upper bound of the d-distance of any
member to the centroid. Features add up, so a night only touches the micro-clusters its states
fall into; history is never re-read.

A night (:func:`absorb`): each new state joins the micro-cluster whose centroid is nearest in d,
if that centroid is within the summary's ``radius`` and the micro-cluster's bound stays within
``cap * radius`` (centroids are frozen for the night, so the result does not depend on the order
of the states); the states left over are grouped by the bisection tree of the engine (max
d-radius ``radius``) into new micro-clusters. ``radius == 0`` is the exact summary: one
micro-cluster per distinct state vector (DESIGN fact 3), and average linkage over it is exact
UPGMA of the states.

The clusters (:func:`cluster_summary`): average linkage over the micro-clusters cut at tau, each
one modelled as a Gaussian blob (its spread from ``square``): the expected distance between
members of two blobs replaces the centroid distance (the spread correction of the scale mode,
``kernels.dist_c``), exact where a micro-cluster is one distinct state. Only centroid pairs within
tau can be within tau (Jensen), so the pairs come from one radius search. When they exceed the
pair budget, the micro-clusters are grouped once more for this run only (a coarser macro
resolution, reported). Night by night on an approximate summary,
:func:`cluster_summary_incremental` links only the night's new micro-clusters with the previous
clusters (one blob each), so the linkage follows the night, not the summary.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa

from . import kernels as K
from .radius_pairs import estimate_edges, radius_pairs_d
from .sparse_upgma import build_rows, sparse_upgma
from .config import StreamConfig
from .distance import DIM, N_POINTS, N_SPREAD
from .engine import dedup, micro_clusters
from .index import CentroidIndex, Centroids, centroid_index
from .unique import unique_ints

log = logging.getLogger(__name__)

#: exact summary: states closer than this (d, metres) count as the same state vector
EXACT_TOLERANCE = 1e-9
#: with backend 'ray', nights with at least this many states search their micro-clusters as Ray tasks
RAY_MIN_STATES = 50_000


@dataclass
class Summary:
    """Micro-clusters of every state clustered so far (arrays have one row per micro-cluster;
    the micro-cluster's id is its row)."""

    radius: float                      # absorption radius in d units (metres); 0 = exact
    weight: np.ndarray                 # (M,) float64 states
    linear: np.ndarray                 # (M, 27) sum of the state vectors
    square: np.ndarray                 # (M, 15) sums of squares (per future point x²+y², per scalar)
    rmax: np.ndarray                   # (M,) bound of any member's d to the centroid
    first_day: np.ndarray              # (M,) int32 days since 1970-01-01 of the earliest member
    last_day: np.ndarray               # (M,) int32 of the latest member
    representative: pa.Array           # (M,) string: state id of the member nearest the centroid when created
    #: ``linear`` and ``square`` are the first rows of larger arrays reserved for the micro-clusters
    #: a night adds (``load_summary(reserve=...)``): :func:`absorb` writes them there
    room: bool = field(default=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        # one Arrow string array (no Python string per micro-cluster); sequences of ids are converted
        rep = self.representative
        rep = rep if isinstance(rep, pa.Array) else pa.array(np.asarray(rep, object), pa.string())
        self.representative = rep if rep.type == pa.string() else rep.cast(pa.string())

    @classmethod
    def empty(cls, radius: float) -> Summary:
        return cls(float(radius), np.zeros(0), np.zeros((0, DIM)), np.zeros((0, N_SPREAD)), np.zeros(0),
                   np.zeros(0, np.int32), np.zeros(0, np.int32), pa.array([], pa.string()))

    @property
    def m(self) -> int:
        return len(self.weight)

    @property
    def states(self) -> int:
        return int(round(float(self.weight.sum())))

    def centroids(self) -> np.ndarray:
        """(M, 27) weighted centroids."""
        return np.asarray(self.linear / np.maximum(self.weight, 1e-300)[:, None], np.float64)

    def spreads(self) -> np.ndarray:
        """(M, 15) per future point the isotropic variance per coordinate about the centroid, per
        scalar its variance (the layout of ``kernels.group_spreads``)."""
        return spreads_of(self.weight, self.linear, self.square)

    def take(self, idx: np.ndarray) -> Summary:
        return Summary(self.radius, self.weight[idx], self.linear[idx], self.square[idx], self.rmax[idx],
                       self.first_day[idx], self.last_day[idx], self.representative.take(pa.array(idx)))


def squares(z: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """(n, 15) per row of z (n, 27): x²+y² per future point and the square of each scalar, times w."""
    p = z[:, : 2 * N_POINTS]
    out = np.empty((len(z), N_SPREAD))
    out[:, :N_POINTS] = p[:, 0::2] ** 2 + p[:, 1::2] ** 2
    out[:, N_POINTS:] = z[:, 2 * N_POINTS:] ** 2
    if w is not None:
        out *= w[:, None]
    return out


def spreads_of(weight: np.ndarray, linear: np.ndarray, square: np.ndarray) -> np.ndarray:
    """Spreads (M, 15) from clustering features (weight, linear sums, sums of squares)."""
    W = np.maximum(weight, 1e-300)[:, None]
    c = linear / W
    c2 = squares(c)
    V = square / W - c2
    V[:, :N_POINTS] *= 0.5            # x and y share the point's variance
    V[weight <= 1] = 0.0
    return np.asarray(np.maximum(V, 0.0), np.float64)


def _group_sum(idx: np.ndarray, k: int, values: np.ndarray) -> np.ndarray:
    """Column sums of ``values`` (n, c) grouped by ``idx`` (n,) into (k, c), in row order (rows with
    idx < 0 left out)."""
    return K.group_sum_nb(np.asarray(idx, np.int64), int(k), np.ascontiguousarray(values, np.float64), _NO_WEIGHTS)


_NO_WEIGHTS = np.zeros(0)


def _d_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """d(a_i, b_i) row by row (SPEC §3)."""
    n = len(a)
    if n == 0:
        return np.zeros(0)
    out = np.empty(n)
    idx = np.arange(n, dtype=np.int64)
    K.cross_pairs_nb(np.ascontiguousarray(a, np.float64), np.ascontiguousarray(b, np.float64), idx, idx, out)
    return out


def nearest_within(C: Centroids | np.ndarray, z: np.ndarray, radius: float, k: int = 8, chunk: int = 200_000,
                   index: CentroidIndex | None = None) -> np.ndarray:
    """(n,) index of the centroid of C nearest in d to each row of z among its ``k`` nearest in L2,
    if within ``radius`` (d >= L2, so every centroid within radius is an L2 candidate), else -1.
    ``index``: :func:`centroid_index` of C, when the caller has it (else it is built)."""
    C = C if isinstance(C, Centroids) else Centroids.of(C)
    n, m = len(z), len(C)
    out = -np.ones(n, np.int64)
    if n == 0 or m == 0:
        return out
    lim = max(radius, EXACT_TOLERANCE)
    tree = index if index is not None else centroid_index(C)
    k = min(k, m)
    # searched in spatial order (each state's answer is its own; nearby states search the same nodes)
    order = tree.order(z)
    z_all, out_all = z, out
    z, out = z_all[order], np.empty_like(out_all)
    out[:] = -1
    for s in range(0, n, chunk):
        q = z[s:s + chunk]
        # the bound's slack covers the rotation's rounding; d (>= L2, exact) decides below
        dl, idx = tree.query(q, k=k, distance_upper_bound=lim * (1 + 1e-9), workers=-1, ordered=True)
        dl = dl.reshape(len(q), k)
        idx = idx.reshape(len(q), k)
        ok = np.isfinite(dl)
        if not ok.any():
            continue
        r, c = np.nonzero(ok)
        d = np.empty(len(r))
        cand, at = unique_ints(idx[r, c], return_inverse=True)
        K.cross_pairs_nb(q, C.rows(cand), r.astype(np.int64), at.ravel().astype(np.int64), d)
        dd = np.full((len(q), k), np.inf)
        dd[r, c] = d
        best = np.argmin(dd, axis=1)
        bd = dd[np.arange(len(q)), best]
        hit = bd <= lim
        out[s:s + chunk][hit] = idx[np.arange(len(q)), best][hit]
    out_all[order] = out
    return out_all


def _assign_piece(rows: np.ndarray, C: Centroids, radius: float) -> np.ndarray:
    """Ray task: :func:`nearest_within` for one chunk of the night's states."""
    return nearest_within(C, rows, radius)


@dataclass
class AbsorbReport:
    states: int = 0
    absorbed: int = 0
    rejected_by_cap: int = 0
    new_micro_clusters: int = 0
    touched_micro_clusters: int = 0

    def to_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


def absorb(s: Summary, z: np.ndarray, day: np.ndarray, state_id: np.ndarray | pa.Array, *, cap: float = 2.0,
           backend: str = "local", index: CentroidIndex | None = None) -> tuple[Summary, np.ndarray, AbsorbReport]:
    """Add the states ``z`` (n, 27) (their dates as days since epoch, their ids) to the summary.

    Returns (the new summary, (n,) micro-cluster id of each state, report). Ids of existing
    micro-clusters never change; new ones are appended. Deterministic for a given order of z.
    ``index``: :func:`centroid_index` of ``s``, when the caller has it (the local backend uses it)."""
    z = np.ascontiguousarray(z, dtype=np.float64)
    n = len(z)
    rep = AbsorbReport(states=n)
    if n == 0:
        return s, -np.ones(0, np.int64), rep
    micro = _absorbing_micro_clusters(s, z, cap, backend, rep, index)
    rep.absorbed = int((micro >= 0).sum())
    rest = np.flatnonzero(micro < 0)
    new = Summary.empty(s.radius)
    if len(rest):
        ids = state_id if isinstance(state_id, pa.Array) else pa.array(np.asarray(state_id, object), pa.string())
        new, leaf = _new_micro_clusters(s.radius, z[rest], day[rest], ids.take(pa.array(rest)))
        micro[rest] = s.m + leaf
        rep.new_micro_clusters = new.m
    out = _with_absorbed(s, z, day, micro, rep, new)
    return out, micro, rep


def _absorbing_micro_clusters(s: Summary, z: np.ndarray, cap: float, backend: str, rep: AbsorbReport,
                              index: CentroidIndex | None = None) -> np.ndarray:
    """(n,) the existing micro-cluster each state joins, -1 for none: the nearest centroid in d
    within the radius, unless the micro-cluster's bound would pass ``cap · radius`` (centroids
    frozen for the night)."""
    n, m0 = len(z), s.m
    micro = -np.ones(n, np.int64)
    if not m0:
        return micro
    C = Centroids.of(s)
    if backend == "ray" and n >= RAY_MIN_STATES:
        from curation.backends import map_pieces, ray_workers

        bounds = np.linspace(0, n, 2 * ray_workers() + 1).astype(np.int64)
        parts = map_pieces(_assign_piece, [z[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a],
                           {"C": C, "radius": s.radius}, backend)
        cand = np.concatenate(parts)
    else:
        cand = nearest_within(C, z, s.radius, index=index)
    ok = cand >= 0
    if s.radius > 0 and ok.any():
        # the touched micro-clusters' features after the night, for them alone (memory: the night's size)
        touched, jt = np.unique(cand[ok], return_inverse=True)
        jt = jt.ravel()
        t = len(touched)
        Wn = s.weight[touched] + np.bincount(jt, minlength=t)
        Cn = (s.linear[touched] + _group_sum(jt, t, z[ok])) / Wn[:, None]
        shift = _d_rows(C.rows(touched), Cn)
        far = np.zeros(t)
        np.maximum.at(far, jt, _d_rows(z[ok], Cn[jt]))
        bad = np.maximum(s.rmax[touched] + shift, far) > cap * s.radius
        keep = ~bad[jt]
        rep.rejected_by_cap = int((~keep).sum())
        idx_ok = np.flatnonzero(ok)
        ok[idx_ok[~keep]] = False
    micro[ok] = cand[ok]
    return micro


def _grown(a: np.ndarray, b: np.ndarray, room: bool) -> np.ndarray:
    """``np.vstack([a, b])``; with ``room`` (``a`` is the start of a larger array reserved for more
    rows, :attr:`Summary.room`) and room enough, ``b`` is written into it and no row of ``a`` is
    copied: the result then shares ``a``'s memory."""
    base = a.base
    if (room and isinstance(base, np.ndarray) and base.ndim == 2 and base.flags.c_contiguous and a.flags.c_contiguous
            and base.shape[1] == a.shape[1] == b.shape[1] and base.dtype == a.dtype
            and a.ctypes.data == base.ctypes.data and base.shape[0] >= len(a) + len(b)):
        out = base[: len(a) + len(b)]
        out[len(a):] = b
        return out
    return np.vstack([a, b])


def _with_absorbed(s: Summary, z: np.ndarray, day: np.ndarray, micro: np.ndarray, rep: AbsorbReport,
                   new: Summary) -> Summary:
    """The summary after the night: the existing micro-clusters with the absorbed states' features
    added, then ``new`` (one copy of the arrays, updated in place; the sums are not copied when
    ``s`` has room for ``new``, and ``s`` must then not be used after: its sums are the result's)."""
    m0 = s.m
    out = Summary(s.radius, np.concatenate([s.weight, new.weight]), _grown(s.linear, new.linear, s.room),
                  _grown(s.square, new.square, s.room), np.concatenate([s.rmax, new.rmax]),
                  np.concatenate([s.first_day, new.first_day]), np.concatenate([s.last_day, new.last_day]),
                  pa.concat_arrays([s.representative, new.representative]))
    a = np.flatnonzero((micro >= 0) & (micro < m0))
    if len(a):
        j = micro[a]
        touched, jt = np.unique(j, return_inverse=True)   # only touched rows change (memory: the night's size)
        jt = jt.ravel()
        t = len(touched)
        rep.touched_micro_clusters = int(t)
        C_old = s.linear[touched] / np.maximum(s.weight[touched], 1e-300)[:, None]
        out.weight[touched] += np.bincount(jt, minlength=t)
        out.linear[touched] += _group_sum(jt, t, z[a])
        out.square[touched] += _group_sum(jt, t, squares(z[a]))
        Cn = out.linear[touched] / out.weight[touched, None]
        bound = out.rmax[touched] + _d_rows(C_old, Cn)
        far = np.zeros(t)
        np.maximum.at(far, jt, _d_rows(z[a], Cn[jt]))
        out.rmax[touched] = np.maximum(bound, far) if s.radius > 0 else 0.0
        np.minimum.at(out.first_day, j, day[a].astype(np.int32))
        np.maximum.at(out.last_day, j, day[a].astype(np.int32))
    return out


def _new_micro_clusters(radius: float, zr: np.ndarray, day: np.ndarray, state_id: pa.Array
                        ) -> tuple[Summary, np.ndarray]:
    """New micro-clusters of max d-radius ``radius`` (the bisection tree; radius 0: one per distinct
    vector) of the states ``zr``, numbered by their first state. Returns (them, (n,) each state's)."""
    U, inv, w = dedup(zr)
    if radius > 0:
        mc = micro_clusters(U, w, radius)
        leaf, k = mc[0], len(mc[2])
    else:                          # the exact summary: one micro-cluster per distinct vector
        leaf, k = np.arange(len(U)), len(U)
    state_leaf = leaf[inv]
    n = len(zr)
    first = np.full(k, n, np.int64)
    np.minimum.at(first, state_leaf, np.arange(n))
    order = np.argsort(first, kind="stable")
    renum = np.empty(k, np.int64)
    renum[order] = np.arange(k)
    state_leaf = renum[state_leaf]
    lin = _group_sum(state_leaf, k, zr)
    wt = np.bincount(state_leaf, minlength=k).astype(np.float64)
    cen = lin / wt[:, None]
    d = _d_rows(zr, cen[state_leaf])
    rmx = np.zeros(k)
    np.maximum.at(rmx, state_leaf, d)
    by = np.lexsort((np.arange(n), d, state_leaf))
    firsts = by[np.r_[0, np.flatnonzero(np.diff(state_leaf[by])) + 1]]
    dr = day.astype(np.int32)
    fd = np.full(k, np.iinfo(np.int32).max, np.int32)
    ld = np.full(k, np.iinfo(np.int32).min, np.int32)
    np.minimum.at(fd, state_leaf, dr)
    np.maximum.at(ld, state_leaf, dr)
    new = Summary(radius, wt, lin, _group_sum(state_leaf, k, squares(zr)), rmx if radius > 0 else np.zeros(k),
                  fd, ld, state_id.take(pa.array(firsts)))
    return new, state_leaf


@dataclass
class MacroReport:
    """How one run clustered the summary."""

    points: int = 0                    # micro-clusters clustered
    macro_points: int = 0              # points average linkage ran on (after macro grouping)
    macro_radius: float = 0.0          # grouping radius of this run (0: the summary itself)
    pairs: int = 0                     # point pairs within tau held
    components: int = 0
    largest_component: int = 0
    exact: bool = False                # every point one distinct state, no grouping: exact UPGMA
    linkage: str = "full"              # 'full': over the whole summary; 'incremental': see cluster_summary_incremental
    blobs: int = 0                     # incremental: previous clusters entered as one blob each
    reopened: int = 0                  # incremental: previous clusters re-linked micro-cluster by micro-cluster
    seconds: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _sparse_piece(piece: tuple[np.ndarray, ...], tau: float) -> np.ndarray:
    """Ray task: sparse UPGMA over a group of whole τ-components (no pair joins two groups)."""
    P, V, w, li, lj, ld = piece
    return sparse_upgma(P, V, w, li, lj, ld, tau, build_rows(li, lj, len(P)))[0]


def _linkage_on_ray(C: np.ndarray, V: np.ndarray, W: np.ndarray, ii: np.ndarray, jj: np.ndarray, dd: np.ndarray,
                    tau: float, comp: np.ndarray, backend: str) -> np.ndarray:
    """Sparse UPGMA as Ray tasks: the τ-components are packed into about two pieces per worker
    (largest first, each to the piece with the fewest pairs so far); no pair crosses a piece, so the
    result is the local one. Returns (m,) root of each point."""
    from curation.backends import map_pieces, ray_workers

    m = len(C)
    ncomp = int(comp.max()) + 1
    pairs = np.bincount(comp[ii], minlength=ncomp) + np.bincount(comp, minlength=ncomp)
    k = max(1, min(ncomp, 2 * ray_workers()))
    load = np.zeros(k)
    piece_of = np.empty(ncomp, np.int64)
    for c in np.argsort(-pairs, kind="stable"):
        j = int(np.argmin(load))
        piece_of[c] = j
        load[j] += pairs[c]
    point_piece = piece_of[comp]
    members = [np.flatnonzero(point_piece == j) for j in range(k)]
    loc = np.empty(m, np.int64)
    for mem in members:
        loc[mem] = np.arange(len(mem))
    epiece = point_piece[ii]
    pieces, keep = [], []
    for j, mem in enumerate(members):
        if len(mem) == 0:
            continue
        e = np.flatnonzero(epiece == j)
        pieces.append((np.ascontiguousarray(C[mem]), np.ascontiguousarray(V[mem]), W[mem], loc[ii[e]], loc[jj[e]], dd[e]))
        keep.append(mem)
    root = np.empty(m, np.int64)
    for mem, r in zip(keep, map_pieces(_sparse_piece, pieces, {"tau": tau}, backend), strict=True):
        root[mem] = mem[r]
    return root


def _macro_points(C: np.ndarray, V: np.ndarray, W: np.ndarray, tau: float, max_pairs: float,
                  rep: MacroReport, group_radius: float | None = None, edges: float | None = None
                  ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, np.ndarray]:
    """Group the micro-clusters for this run when their pairs within tau exceed ``max_pairs`` (or
    at ``group_radius`` when given: to measure the agreement at a run's grouping); ``edges``: those
    pairs, when the caller has estimated them on these points.

    Returns (group of each micro-cluster or None, centroids, spreads, weights) of the points to
    cluster. A group's spread is its members' mean spread plus the spread of their centroids."""
    if group_radius:
        leaf, R, Wg, _, Vb, eps = micro_clusters(C, W, group_radius)
    elif max_pairs <= 0 or len(C) < 2 or (estimate_edges(C, tau) if edges is None else edges) <= max_pairs:
        return None, C, V, W
    else:
        leaf, R, Wg, _, Vb, eps = micro_clusters(C, W, 0.02 * tau, 0.0, max_points=None, eps_max=0.3 * tau,
                                                 max_edges=max_pairs, tau=tau)
    k = len(Wg)
    within = _group_sum(leaf, k, V * W[:, None]) / Wg[:, None]
    rep.macro_radius = float(eps)
    log.info("summary: %d micro-clusters grouped into %d for this run (radius %.3g)", len(C), k, eps)
    return leaf, R, Vb + within, Wg


def _linkage(C: np.ndarray, V: np.ndarray, W: np.ndarray, tau: float, backend: str, rep: MacroReport) -> np.ndarray:
    """Sparse average linkage of the blobs (centroids C, spreads V, weights W) cut at tau: the
    centroid pairs within tau, their spread-corrected distances, the τ-components, UPGMA (as Ray
    tasks over whole components with ``backend='ray'``). Returns (m,) root point of each point."""
    import time

    m = len(C)
    t0 = time.perf_counter()
    ii, jj, dd = radius_pairs_d(C, tau)
    ii = np.asarray(ii, np.int64)
    jj = np.asarray(jj, np.int64)
    if bool((V > 0).any()):
        dd = np.empty(len(ii))
        K.pairs_c_nb(C, V, ii, jj, dd)
        keep = dd <= tau
        ii, jj, dd = ii[keep], jj[keep], dd[keep]
    rep.pairs = int(len(ii))
    rep.seconds["neighbours"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ncomp, comp = K.components_nb(m, ii, jj)
    csize = np.bincount(comp, weights=W, minlength=int(ncomp))
    rep.components = int(ncomp)
    rep.largest_component = int(round(csize.max()))
    if backend == "ray" and m > 1:
        root = _linkage_on_ray(C, V, W, ii, jj, dd, tau, comp, backend)
    else:
        root, *_ = sparse_upgma(C, V, W, ii, jj, dd, tau, build_rows(ii, jj, m))
    rep.seconds["upgma"] = time.perf_counter() - t0
    return root


def _first_seen_labels(lab: np.ndarray) -> np.ndarray:
    """Labels 0..k-1 numbered in order of first occurrence."""
    _, first, inv = unique_ints(lab, return_index=True, return_inverse=True)
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    return np.asarray(rank[inv.ravel()], np.int64)


def cluster_summary(s: Summary, tau: float, *, max_pairs: float = 30e6, backend: str = "local",
                    group_radius: float | None = None) -> tuple[np.ndarray, MacroReport]:
    """Flat average-linkage clusters of the summary's micro-clusters cut at tau (grouped for this
    run when their pairs exceed ``max_pairs``, or at ``group_radius``).

    Returns ((M,) labels 0..k-1 in order of first micro-cluster, report)."""
    import time

    rep = MacroReport(points=s.m)
    if s.m == 0:
        return np.zeros(0, np.int64), rep
    t0 = time.perf_counter()
    group, C, V, W = _macro_points(s.centroids(), s.spreads(), s.weight, tau, max_pairs, rep, group_radius)
    rep.macro_points = len(C)
    rep.seconds["group"] = time.perf_counter() - t0
    root = _linkage(C, V, W, tau, backend, rep)
    rep.exact = group is None and s.radius == 0
    return _first_seen_labels(root if group is None else root[group]), rep


def cluster_summary_incremental(s: Summary, previous: np.ndarray, tau: float, *, max_pairs: float = 30e6,
                                blob_min_states: int = 10, reopen_share: float = 0.25,
                                fresh: np.ndarray | None = None, backend: str = "local"
                                ) -> tuple[np.ndarray, MacroReport]:
    """Average linkage cut at tau that continues from the previous night's clusters.

    ``previous`` (M,) is each micro-cluster's cluster in the previous run (any integer labels), -1
    for the micro-clusters created since; ``fresh`` (M,) the states each micro-cluster took in
    tonight (None: none counted). Each previous cluster of at least ``blob_min_states`` states
    enters as one blob — its weight, centroid and spread summed from its micro-clusters, so
    tonight's absorbed states count — unless tonight's states in it are at least ``reopen_share``
    of those it had before (0: never): such a cluster is *re-opened*. The micro-clusters of
    re-opened clusters, of smaller clusters (singletons, pairs: the novel tail, where one blob would
    stand for too few states to model) and the new micro-clusters (grouped for this run when their
    pairs exceed ``max_pairs``) enter as blobs of their own. Average linkage over these blobs, cut
    at tau, lets new micro-clusters join clusters or form new ones and lets clusters merge; only a
    re-opened or small cluster may split, so the boundaries drawn while a cluster held few of its
    states are drawn again once tonight's states are a large part of it. The linkage's size follows
    the number of clusters and of the night's new or re-opened micro-clusters — the states of the
    re-opened clusters are at most tonight's states / ``reopen_share`` — not the summary's
    (docs/decisions/0018).

    Returns ((M,) labels 0..k-1 in order of first micro-cluster, report)."""
    import time

    rep = MacroReport(points=s.m, linkage="incremental")
    if s.m == 0:
        return np.zeros(0, np.int64), rep
    t0 = time.perf_counter()
    old, edges = _blob_members(s, previous, blob_min_states, reopen_share, fresh, tau, max_pairs, rep)
    _, blob = unique_ints(previous[old], return_inverse=True)
    blob = blob.ravel()
    k = int(blob.max()) + 1 if len(blob) else 0
    Wb = np.bincount(blob, weights=s.weight[old], minlength=k)
    blob_of = np.full(s.m, -1, np.int64)     # the sums run over the summary's rows: no (M, 27) copy of them
    blob_of[old] = blob
    Lb = _group_sum(blob_of, k, s.linear)
    Vb = spreads_of(Wb, Lb, _group_sum(blob_of, k, s.square))
    new = np.flatnonzero(~old)
    sn = s.take(new)
    group, Cn, Vn, Wn = _macro_points(sn.centroids(), sn.spreads(), sn.weight, tau, max_pairs, rep, edges=edges)
    C = np.vstack([Lb / np.maximum(Wb, 1e-300)[:, None], Cn])
    V = np.vstack([Vb, Vn])
    W = np.concatenate([Wb, Wn])
    rep.blobs = k
    rep.macro_points = len(C)
    rep.seconds["group"] = time.perf_counter() - t0
    root = _linkage(C, V, W, tau, backend, rep)
    lab = np.empty(s.m, np.int64)
    lab[old] = root[blob]
    lab[new] = root[k + (np.arange(len(new)) if group is None else group)]
    return _first_seen_labels(lab), rep


#: re-opening may always take the linkage to this many τ-pairs (about a second of linkage)
REOPEN_MIN_PAIRS = 1e6


def _blob_members(s: Summary, previous: np.ndarray, blob_min_states: int, reopen_share: float,
                  fresh: np.ndarray | None, tau: float, max_pairs: float, rep: MacroReport
                  ) -> tuple[np.ndarray, float | None]:
    """((M,) bool: the micro-clusters that enter tonight's linkage inside their previous cluster's
    blob — not new, not of a cluster under ``blob_min_states`` states, not of a re-opened one
    (:func:`cluster_summary_incremental`; the re-opened count goes to ``rep``). The clusters grown
    the most re-open first, and only as many as keep the linkage's estimated τ-pairs within twice
    those of the night's other free points (or :data:`REOPEN_MIN_PAIRS`) and within ``max_pairs``:
    re-opening at most doubles the night's linkage and never makes the run group its points.
    Also returns the estimated τ-pairs of the other micro-clusters when re-opening estimated them.)"""
    old = previous >= 0
    edges: float | None = None
    if not old.any():
        return old, edges
    rows = np.flatnonzero(old)
    _, inv = unique_ints(previous[rows], return_inverse=True)
    inv = inv.ravel()
    size = np.bincount(inv, weights=s.weight[rows])
    drop = size < blob_min_states
    if reopen_share > 0 and fresh is not None:
        grew = np.bincount(inv, weights=np.asarray(fresh, np.float64)[rows], minlength=len(size))
        share = grew / np.maximum(size - grew, 1e-300)
        cand = np.flatnonzero(~drop & (grew > 0) & (share >= reopen_share))
        cand = cand[np.argsort(-share[cand], kind="stable")]
        free = ~old
        free[rows[drop[inv]]] = True
        k, edges = _reopened_within(s, free, rows, inv, cand, tau, max_pairs)
        drop[cand[:k]] = True
        rep.reopened = k
    old[rows[drop[inv]]] = False
    return old, edges


def _reopened_within(s: Summary, free: np.ndarray, rows: np.ndarray, inv: np.ndarray, cand: np.ndarray,
                     tau: float, max_pairs: float) -> tuple[int, float | None]:
    """How many of the candidate clusters ``cand`` (in order) may re-open: the longest prefix whose
    micro-clusters, with the linkage's other free ones (``free``), keep the estimated τ-pairs within
    twice those of the free ones alone (or :data:`REOPEN_MIN_PAIRS`, if more) and within ``max_pairs``
    (0: no cap; bisection). Returns (that many, the estimated pairs of the linkage's free points
    with them: what ``_macro_points`` would estimate again, or None)."""
    if len(cand) == 0:
        return 0, None
    rank = np.full(int(inv.max()) + 1, len(cand))
    rank[cand] = np.arange(len(cand))
    rank_of = rank[inv]
    known: dict[int, float] = {}

    def pairs(k: int) -> float:
        if k not in known:
            pts = free.copy()
            pts[rows[rank_of < k]] = True
            idx = np.flatnonzero(pts)
            known[k] = estimate_edges(s.linear[idx] / np.maximum(s.weight[idx], 1e-300)[:, None], tau)
        return known[k]

    cap = max_pairs if max_pairs > 0 else np.inf
    if pairs(len(cand)) <= min(REOPEN_MIN_PAIRS, cap):
        return len(cand), known[len(cand)]
    budget = min(max(2.0 * pairs(0), REOPEN_MIN_PAIRS), cap)
    if pairs(len(cand)) <= budget:
        return len(cand), known[len(cand)]
    lo, hi = 0, len(cand)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if pairs(mid) <= budget else (lo, mid)
    log.info("summary: %d of %d grown clusters re-opened (the rest would pass the pair budget)", lo, len(cand))
    return lo, known[lo]


def summary_typicality(s: Summary, k: int = 20, rows: np.ndarray | None = None,
                       index: CentroidIndex | None = None) -> np.ndarray:
    """Typicality (Hacohen et al.: 1 / mean d to the k nearest other states) of a state of each
    micro-cluster in ``rows`` (default: all), from the summary: the k nearest states are taken from
    the micro-clusters nearest in L2 (own members first), each at its expected blob distance
    (``dist_c``); exact distances where micro-clusters are single state vectors. ``index``:
    :func:`centroid_index` of ``s``, when the caller has it (else it is built)."""
    m = s.m
    rows = np.arange(m) if rows is None else np.asarray(rows, np.int64)
    out = np.full(len(rows), np.nan)
    if m == 0 or len(rows) == 0 or s.states <= 1:
        return out
    C, W = Centroids.of(s), s.weight
    kk = min(m, k + 1)
    _, idx = (index if index is not None else centroid_index(C)).query(C.rows(rows), k=kk, workers=-1)
    idx = np.asarray(idx).reshape(len(rows), kk)
    # the spreads of the rows and their neighbours alone (the summary's are linear in M)
    used, inv = unique_ints(np.concatenate([rows, idx.reshape(-1)]), return_inverse=True)
    inv = inv.ravel()
    Cu, Vu = np.empty((len(used), DIM)), np.empty((len(used), N_SPREAD))
    K.centroids_spreads_nb(np.asarray(W, np.float64), s.linear, s.square, np.asarray(used, np.int64), Cu, Vu)
    ii = np.repeat(inv[: len(rows)], kk)
    jj = inv[len(rows):]
    flat = np.empty(len(ii))
    K.pairs_c_nb(Cu, Vu, ii.astype(np.int64), jj.astype(np.int64), flat)
    d = flat.reshape(len(rows), kk)
    wt = W[idx].copy()
    wt[idx == rows[:, None]] -= 1.0        # a state is not its own neighbour
    order = np.argsort(d, axis=1, kind="stable")
    d = np.take_along_axis(d, order, 1)
    wt = np.take_along_axis(wt, order, 1)
    need = float(min(k, s.states - 1))
    cum = np.cumsum(wt, axis=1)
    take = np.clip(np.minimum(wt, need - (cum - wt)), 0.0, None)
    mean = (take * d).sum(1) / np.maximum(take.sum(1), 1e-300)
    return np.where(mean > 0, 1.0 / np.maximum(mean, 1e-12), np.inf)


def absorb_within_budget(s: Summary, z: np.ndarray, day: np.ndarray, state_id: np.ndarray | pa.Array, cfg: StreamConfig,
                         backend: str = "local", index: CentroidIndex | None = None
                         ) -> tuple[Summary, np.ndarray, AbsorbReport, np.ndarray | None]:
    """:func:`absorb`, then, when an exact summary has outgrown the exact budget
    (``cfg.exact_max_states`` distinct states and ``cfg.exact_max_pairs`` τ-pairs), :func:`coarsen`
    it to ``cfg.radius`` for good. Returns (summary, (n,) micro-cluster of each new state, report,
    the (M_before,) remap of the earlier micro-clusters when this call coarsened, else None)."""
    s2, micro, rep = absorb(s, z, day, state_id, cap=cfg.absorb_cap, backend=backend, index=index)
    if s2.radius > 0 or s2.m <= cfg.exact_max_states:
        return s2, micro, rep, None
    if cfg.exact_max_pairs > 0 and estimate_edges(s2.centroids(), cfg.tau) <= cfg.exact_max_pairs:
        return s2, micro, rep, None
    log.info("summary: %d distinct states exceed the exact budget: coarsened to radius %.3g", s2.m, cfg.radius)
    s3, remap = coarsen(s2, cfg.radius)
    return s3, remap[micro], rep, remap[: s.m]


def coarsen(s: Summary, radius: float) -> tuple[Summary, np.ndarray]:
    """Group the micro-clusters of ``s`` into micro-clusters of d-radius ``radius`` (the bisection
    tree of the engine over their centroids). Returns (the coarser summary, (M,) new id of each old
    micro-cluster). New ids are numbered by their first old micro-cluster, so the order is kept."""
    if s.m == 0:
        return Summary.empty(radius), np.zeros(0, np.int64)
    C = s.centroids()
    leaf, *_ = micro_clusters(C, s.weight, radius)
    k = int(leaf.max()) + 1
    first = np.full(k, s.m, np.int64)
    np.minimum.at(first, leaf, np.arange(s.m))
    renum = np.empty(k, np.int64)
    renum[np.argsort(first, kind="stable")] = np.arange(k)
    g = renum[leaf]
    weight = np.bincount(g, weights=s.weight, minlength=k)
    linear = _group_sum(g, k, s.linear)
    cen = linear / weight[:, None]
    d = _d_rows(C, cen[g])
    rmax = np.zeros(k)
    np.maximum.at(rmax, g, d + s.rmax)
    fd = np.full(k, np.iinfo(np.int32).max, np.int32)
    ld = np.full(k, np.iinfo(np.int32).min, np.int32)
    np.minimum.at(fd, g, s.first_day)
    np.maximum.at(ld, g, s.last_day)
    by = np.lexsort((np.arange(s.m), d, g))
    firsts = by[np.r_[0, np.flatnonzero(np.diff(g[by])) + 1]]
    out = Summary(float(radius), weight, linear, _group_sum(g, k, s.square), rmax, fd, ld,
                  s.representative.take(pa.array(firsts)))
    return out, g
