"""Incremental re-clustering (DESIGN fact 4) and stable cluster ids.

Rule for the region that is re-clustered when new states arrive:
  * a previous flat cluster is *touched* if some new state lies within tau of one of its
    members (found conservatively: d(new, centroid) <= tau + radius of the cluster);
  * a touched cluster pulls in its whole (conservative tau-) component: the touched components
    are re-clustered with the new states, the others keep their labels. New states cannot change
    an untouched component (DESIGN fact 4), so in exact mode (lakes up to
    `ClusterConfig.scale_above` states, or whose exact tau-pairs fit `exact_max_edges`) day-by-day clustering equals a from-scratch run, state for
    state; in scale mode the re-clustered part gets its own micro-clusters (measured agreement
    in docs/benchmarks/clustering.md);
  * when the touched components hold at least `ClusterConfig.full_recluster_share` of the
    previous states (on fleet data one giant component holds nearly all of them), the whole
    lake is re-clustered: the same cost, and then the result equals `--full` by construction.
    Measured before this rule: re-clustering only the touched clusters of a giant component
    cost more than a full run (113 s vs 92 s at 500k + 100k) and agreed with it at ARI 0.946.

Stable ids (assign_stable_ids): each new cluster inherits the previous id that has the
largest member overlap with it; conflicts are resolved greedily by (overlap desc,
previous id asc, smallest member index asc); one previous id goes to at most one new
cluster; unmatched clusters get fresh ids from a counter (max previous id + 1 upward, in
order of their smallest member index).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from . import _kernels as K
from .engine import ClusterConfig, cluster, Progress

log = logging.getLogger(__name__)


def assign_stable_ids(prev_ids_per_state: np.ndarray, new_labels: np.ndarray,
                      next_id: Optional[int] = None) -> np.ndarray:
    """prev_ids_per_state: (n,) previous cluster id of each state, -1 for new states.
    new_labels: (n,) labels of the new clustering. Returns (n,) int64 stable ids."""
    prev = np.asarray(prev_ids_per_state, dtype=np.int64)
    lab = np.asarray(new_labels, dtype=np.int64)
    n = len(lab)
    if n == 0:
        return np.zeros(0, np.int64)
    _, lab = np.unique(lab, return_inverse=True)
    lab = lab.ravel()
    k = int(lab.max()) + 1
    first = np.full(k, n, np.int64)
    np.minimum.at(first, lab, np.arange(n))
    if next_id is None:
        next_id = int(prev.max()) + 1 if (prev >= 0).any() else 0
    out_c = np.full(k, -1, np.int64)
    has = prev >= 0
    if has.any():
        pairs = lab[has] * (int(prev[has].max()) + 1) + prev[has]
        up, cnt = np.unique(pairs, return_counts=True)
        base = int(prev[has].max()) + 1
        cl = up // base
        pid = up % base
        order = np.lexsort((first[cl], pid, -cnt))
        used_prev = set()
        for t in order:
            c, p = cl[t], pid[t]
            if out_c[c] >= 0 or p in used_prev:
                continue
            out_c[c] = p
            used_prev.add(p)
    fresh = np.flatnonzero(out_c < 0)
    fresh = fresh[np.argsort(first[fresh], kind="stable")]
    out_c[fresh] = np.arange(next_id, next_id + len(fresh))
    return out_c[lab]


@dataclass
class ClusterState:
    """Everything a nightly run needs from the previous night (all arrays are per state)."""
    z: np.ndarray
    labels: np.ndarray
    ids: np.ndarray          # stable cluster ids
    exact: np.ndarray
    component: np.ndarray    # conservative tau-component id
    tau: float = 10.0
    config: ClusterConfig = field(default_factory=ClusterConfig)
    next_id: int = 0
    report: dict = field(default_factory=dict)

    @classmethod
    def from_scratch(cls, z, tau=None, config: ClusterConfig | None = None, progress: Progress = None,
                     backend: str = "local"):
        cfg = config or ClusterConfig()
        tau = cfg.tau if tau is None else float(tau)
        r = cluster(z, tau, cfg, progress, backend=backend)
        ids = r.labels.copy()
        return cls(np.ascontiguousarray(z, dtype=np.float64), r.labels, ids, r.exact, r.component,
                   tau, cfg, int(ids.max()) + 1 if len(ids) else 0, r.report)

    @property
    def n(self):
        return len(self.z)


def _cluster_geometry(z, labels):
    k = int(labels.max()) + 1
    cnt = np.bincount(labels, minlength=k).astype(np.float64)
    C = np.empty((k, z.shape[1]))
    for j in range(z.shape[1]):
        C[:, j] = np.bincount(labels, weights=z[:, j], minlength=k) / cnt
    dd = np.empty(len(z))
    K.pairs_nb(np.vstack([z, C]), np.arange(len(z), dtype=np.int64), (labels + len(z)).astype(np.int64), dd)
    R = np.zeros(k)
    np.maximum.at(R, labels, dd)
    return C, R, cnt


def _touched_clusters(C, R, q, tau, chunk=20000, enough=None):
    """clusters with d(q_i, C_c) <= tau + R_c for some i (superset of clusters within tau).

    ``enough(hit)``, if given, is asked after every chunk of q; True stops the search early (the
    caller has learnt what it needs: e.g. that the whole lake will be re-clustered anyway)."""
    tree = cKDTree(C)
    rad = tau + float(R.max())
    hit = np.zeros(len(C), bool)
    for s in range(0, len(q), chunk):
        if s and enough is not None and enough(hit):
            break
        sub = cKDTree(q[s:s + chunk])
        rec = sub.sparse_distance_matrix(tree, rad, output_type="ndarray")
        qi = rec["i"].astype(np.int64) + s
        cj = rec["j"].astype(np.int64)
        dd = np.empty(len(qi))
        K.pairs_nb(np.vstack([q, C]), qi, cj + len(q), dd)
        hit[cj[dd <= tau + R[cj]]] = True
    return hit


def cluster_incremental(prev: ClusterState, new_z: np.ndarray, tau: float | None = None,
                        config: ClusterConfig | None = None, ring: int = 0,
                        progress: Progress = None, backend: str = "local") -> tuple[ClusterState, dict]:
    """Add new states to a previous clustering; returns (new state, report).

    States are ordered previous states first, then new_z."""
    cfg = config or prev.config
    tau = prev.tau if tau is None else float(tau)
    t_all = time.perf_counter()
    new_z = np.ascontiguousarray(new_z, dtype=np.float64)
    n0, n1 = prev.n, len(new_z)
    rep: dict = {"prev_states": n0, "new_states": n1, "seconds": {}}
    sec = rep["seconds"]
    z = np.vstack([prev.z, new_z])
    if n0 == 0:
        st = ClusterState.from_scratch(new_z, tau, cfg, progress, backend=backend)
        return st, st.report

    t0 = time.perf_counter()
    C, R, csize = _cluster_geometry(prev.z, prev.labels)
    comp = prev.component
    ncomp_prev = int(comp.max()) + 1
    comp_size = np.bincount(comp, minlength=ncomp_prev)
    comp_of_cluster = np.zeros(len(C), np.int64)
    comp_of_cluster[prev.labels] = comp        # a cluster never spans two components

    def enough(hit):   # the touched components already hold enough of the lake to rebuild it
        touched = np.zeros(ncomp_prev, bool)
        touched[comp_of_cluster[hit]] = True
        return comp_size[touched].sum() >= cfg.full_recluster_share * n0 and ring == 0

    hit = _touched_clusters(C, R, new_z, tau, enough=enough)
    # ring: clusters touched by touched clusters
    for _ in range(ring):
        sel = np.flatnonzero(hit)
        hit2 = _touched_clusters(C, R, C[sel], tau + float(R[sel].max()) if len(sel) else tau)
        hit |= hit2
    sec["touched"] = time.perf_counter() - t0
    state_hit = hit[prev.labels]
    touched_comp = np.zeros(ncomp_prev, bool)
    touched_comp[comp[state_hit]] = True
    # every touched component is re-clustered whole (DESIGN fact 4: new states change only the
    # components they touch, and nothing less than a whole component is exact); when those hold
    # most of the lake, the whole lake is re-clustered instead (the same cost, and then
    # incremental == --full by construction)
    whole = touched_comp
    partial = np.zeros(ncomp_prev, bool)
    touched_share = float(comp_size[touched_comp].sum()) / n0
    rep["touched_share"] = touched_share
    rep["rebuilt"] = touched_share >= cfg.full_recluster_share
    if rep["rebuilt"]:
        sel_old = np.arange(n0)
    else:
        sel_old = np.flatnonzero(whole[comp])
    # (when rebuilt, the search may have stopped early: the counts below are then lower bounds)
    rep["touched_clusters"] = int(hit.sum())
    rep["touched_components"] = int(touched_comp.sum())
    rep["reclustered_prev_states"] = int(len(sel_old))

    t0 = time.perf_counter()
    sub_idx = np.concatenate([sel_old, np.arange(n0, n0 + n1)])
    sub = cluster(z[sub_idx], tau, cfg, progress, backend=backend)
    sec["recluster"] = time.perf_counter() - t0
    rep["recluster_report"] = sub.report

    # combine labels
    labels = np.empty(n0 + n1, np.int64)
    keep = np.ones(n0, bool)
    keep[sel_old] = False
    labels[:n0][keep] = prev.labels[keep]
    off = int(prev.labels.max()) + 1
    labels[sub_idx] = sub.labels + off
    _, labels = np.unique(labels, return_inverse=True)
    labels = labels.ravel().astype(np.int64)

    # exact flags: sub-run exact only where no part of a partially re-clustered component is in it
    exact = np.zeros(n0 + n1, bool)
    exact[:n0] = prev.exact & ~partial[comp]
    part_state = np.zeros(len(sub_idx), np.float64)
    part_state[: len(sel_old)] = partial[comp[sel_old]]
    sub_comp = sub.component
    comp_partial = np.bincount(sub_comp, weights=part_state, minlength=int(sub_comp.max()) + 1) > 0
    exact[sub_idx] = sub.exact & ~comp_partial[sub_comp]

    # components: union old components with the sub-run components that overlap them
    ns = int(sub_comp.max()) + 1
    old_of_sub = np.concatenate([comp[sel_old], -np.ones(n1, np.int64)])
    m = old_of_sub >= 0
    g = coo_matrix((np.ones(int(m.sum())), (old_of_sub[m], ncomp_prev + sub_comp[m])),
                   shape=(ncomp_prev + ns, ncomp_prev + ns))
    _, cc = connected_components(g, directed=False)
    component = np.empty(n0 + n1, np.int64)
    component[:n0] = cc[comp]
    component[sub_idx] = cc[ncomp_prev + sub_comp]
    _, component = np.unique(component, return_inverse=True)
    component = component.ravel()

    prev_ids = np.concatenate([prev.ids, -np.ones(n1, np.int64)])
    ids = assign_stable_ids(prev_ids, labels, next_id=prev.next_id)
    sec["total"] = time.perf_counter() - t_all
    rep["clusters"] = int(labels.max()) + 1
    st = ClusterState(z, labels, ids, exact, component, tau, cfg,
                      max(prev.next_id, int(ids.max()) + 1), rep)
    return st, rep
