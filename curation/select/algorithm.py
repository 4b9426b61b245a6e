"""Budgeted selection, Algorithm 1 of the paper as SPEC §6 states it: a pure function over arrays.

The draws are fully specified so that a selection can be replayed by hand (see
``docs/decisions/0004-selection.md``). With ``rng = numpy.random.default_rng(seed)`` and the states
sorted canonically by (cluster_id, state_id):

1. novel phase (only when its target > 0): ``perm = rng.permutation(K)`` over the novel candidates
   sorted by cluster id; for each candidate in ``perm`` order until the target is met: a singleton
   gives its state; a cluster gives ``members[rng.choice(len(members), take, replace=False)]``
   with ``take = min(cap, remaining)`` and members in state-id order;
2. if the target is still not met: ``pool[rng.choice(len(pool), remaining, replace=False)]`` over
   the unlabeled, unselected states in canonical order (reason ``random_fill``);
3. familiar phase (only when its target > 0): the same with the familiar clusters that still have
   unlabeled, unselected members, ``take = min(cap, available, remaining)``; then the fill of 2.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from curation.errors import ConfigError, CurationError
from curation.settings import setting, validate

NOVEL_CLUSTER = "novel_cluster"
NOVEL_SINGLETON = "novel_singleton"
FAMILIAR = "familiar"
RANDOM_FILL = "random_fill"
REASONS = (NOVEL_CLUSTER, NOVEL_SINGLETON, FAMILIAR, RANDOM_FILL)

#: absorbs binary rounding in ⌈α·B⌉ and ⌊β·|c|⌋ (0.7·10 = 7.000000000000001, 0.29·100 = 28.999…)
ROUNDING_EPS = 1e-9


class NotClusteredError(CurationError):
    """Some states have no ``cluster_id`` yet: selection needs every state clustered."""


@dataclass(frozen=True)
class SelectConfig:
    """Parameters of one selection (SPEC §6).

    The settings (their defaults are the nightly job's) are validated on construction.
    """

    SECTION: ClassVar[str] = "select"  # its name in the nightly job's TOML and in error messages

    budget: int = setting(1000, "B, the number of states to select", ge=0)
    alpha: float = setting(0.5, "share of the budget for novel data", ge=0, le=1)
    beta: float = setting(0.4, "depth: one cluster gives at most max(1, ⌊β·|c|⌋) states per phase", gt=0, le=1)
    seed: int = setting(0, "seed of the PCG64 generator (numpy.random.default_rng)", ge=0)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def novel_target(self) -> int:
        """⌈α·B⌉, capped by B."""
        return min(self.budget, math.ceil(self.alpha * self.budget - ROUNDING_EPS))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def depth_cap(sizes: np.ndarray, beta: float) -> np.ndarray:
    """max(1, ⌊β·|c|⌋) per cluster; sizes: (K,) total cluster sizes (labeled members included)."""
    return np.maximum(1, np.floor(beta * np.asarray(sizes, np.float64) + ROUNDING_EPS)).astype(np.int64)


@dataclass(frozen=True)
class Selection:
    """The result of :func:`select`.

    indices: (k,) int64 positions into the input arrays, in selection order (rank = position).
    reasons: (k,) str, one of :data:`REASONS` per pick.
    novel_target: ⌈α·B⌉ capped by B; familiar_target: what was left for the familiar phase.
    """

    indices: np.ndarray
    reasons: np.ndarray
    novel_target: int
    familiar_target: int

    def __len__(self) -> int:
        return int(self.indices.size)

    def counts(self) -> dict[str, int]:
        return {r: int((self.reasons == r).sum()) for r in REASONS}


def canonical_order(cluster_ids: np.ndarray, state_ids: Any) -> np.ndarray:
    """(n,) int64 permutation sorting the states by (cluster_id, state_id)."""
    t = pa.table({"c": pa.array(cluster_ids, pa.int64()), "s": _as_string_array(state_ids)})
    return np.asarray(pc.sort_indices(t, sort_keys=[("c", "ascending"), ("s", "ascending")]), np.int64)


def select(
    state_ids: Any,
    cluster_ids: Any,
    is_singleton: Any,
    labeled: Any,
    budget: int,
    alpha: float,
    beta: float,
    seed: int = 0,
) -> Selection:
    """Select min(B, #unlabeled) distinct unlabeled states (SPEC §6, Algorithm 1).

    state_ids: (n,) unique strings; cluster_ids: (n,) int64 (no NULL); is_singleton: (n,) bool,
    True exactly for the states alone in their cluster; labeled: (n,) bool, the labeled pool.
    The result depends only on the values, not on the row order of the inputs.
    """
    cfg = SelectConfig(budget=budget, alpha=alpha, beta=beta, seed=seed)
    order, bounds, labeled_in = canonical_clusters(state_ids, cluster_ids, is_singleton, labeled)
    sizes = np.diff(bounds)
    group = np.repeat(np.arange(sizes.size), sizes)
    avail = ~labeled_in  # unlabeled and not yet selected, in canonical order
    n_labeled = np.bincount(group, weights=~avail, minlength=sizes.size).astype(np.int64)
    p = plan(sizes, n_labeled, cfg)
    pos, why = resolve(p, bounds[:-1], bounds[1:], avail)
    return Selection(order[pos], why, p.novel_target, p.familiar_target)


def canonical_clusters(state_ids: Any, cluster_ids: Any, is_singleton: Any, labeled: Any
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The inputs of :func:`select`, checked and in canonical order: (the (n,) permutation sorting
    the states by (cluster_id, state_id), the (K + 1,) bounds of each cluster's run in it, the
    (n,) labeled flags in that order)."""
    cid = _cluster_array(cluster_ids)
    n = cid.size
    single_in = _bool_array("is_singleton", is_singleton, n)
    labeled_in = _bool_array("labeled", labeled, n)
    if len(state_ids) != n:
        raise ConfigError(f"state_ids has {len(state_ids)} entries, cluster_ids has {n}")
    order = canonical_order(cid, state_ids)
    c_sorted = cid[order]
    starts = np.flatnonzero(np.r_[True, c_sorted[1:] != c_sorted[:-1]]) if n else np.zeros(0, np.int64)
    bounds = np.r_[starts, n].astype(np.int64)
    sizes = np.diff(bounds)
    bad = np.flatnonzero(single_in[order] != np.repeat(sizes == 1, sizes))
    if bad.size:
        raise ConfigError(f"is_singleton disagrees with the cluster sizes (cluster_id {int(c_sorted[bad[0]])}); "
                          "re-run `curation cluster`")
    return order, bounds, labeled_in[order]


@dataclass(frozen=True)
class Draw:
    """One step of a selection: picks from the clusters ``cluster`` (indices into the clusters in
    id order), each the ``rank``-th (0-based) of its cluster's available members (unlabeled, not
    picked by an earlier draw) in state-id order, all ranks of a draw taken against the members
    available before it."""

    reason: str
    cluster: np.ndarray  # (k,) int64
    rank: np.ndarray     # (k,) int64


@dataclass(frozen=True)
class Plan:
    """Every draw of a selection, from the clusters' counts alone (:func:`plan`)."""

    draws: list[Draw]
    novel_target: int
    familiar_target: int
    total: int

    def clusters(self) -> np.ndarray:
        """The clusters (indices) any draw takes from, sorted."""
        parts = [d.cluster for d in self.draws]
        return np.unique(np.concatenate(parts)) if parts else np.zeros(0, np.int64)


def plan(sizes: np.ndarray, n_labeled: np.ndarray, cfg: SelectConfig) -> Plan:
    """The draws of Algorithm 1 (SPEC §6; the order of random draws of the module doc) from the
    clusters' sizes (K,) and labeled members (K,), clusters in id order. Which states the draws
    give needs each picked cluster's members only (:func:`resolve`)."""
    sizes = np.asarray(sizes, np.int64)
    avail = sizes - np.asarray(n_labeled, np.int64)   # available members per cluster
    caps = depth_cap(sizes, cfg.beta)
    rng = np.random.default_rng(cfg.seed)
    draws: list[Draw] = []

    def take(reason: str, g: np.ndarray, rank: np.ndarray) -> int:
        draws.append(Draw(reason, g.astype(np.int64), np.asarray(rank, np.int64)))
        np.subtract.at(avail, g, 1)
        return int(g.size)

    def fill(remaining: int) -> int:
        if remaining <= 0:
            return 0
        pool = int(avail.sum())
        idx = np.asarray(rng.choice(pool, size=min(remaining, pool), replace=False), np.int64)
        cum = np.cumsum(avail)
        g = np.searchsorted(cum, idx, side="right")
        return take(RANDOM_FILL, g, idx - (cum[g] - avail[g]))

    total = min(cfg.budget, int(avail.sum()))
    # 1. novel phase
    novel_target = min(cfg.novel_target, total)
    remaining = novel_target
    if remaining > 0:
        cand = np.flatnonzero(np.asarray(n_labeled) == 0)
        for g in cand[rng.permutation(cand.size)].tolist():
            if remaining == 0:
                break
            if sizes[g] == 1:
                remaining -= take(NOVEL_SINGLETON, np.array([g]), np.zeros(1, np.int64))
            else:
                m = min(int(caps[g]), remaining)
                remaining -= take(NOVEL_CLUSTER, np.full(m, g), rng.choice(int(sizes[g]), size=m, replace=False))
        remaining -= fill(remaining)
    # 2.-3. familiar phase: every pick so far counts as labeled
    familiar_target = total - (novel_target - remaining)
    remaining = familiar_target
    if remaining > 0:
        n_avail = avail.copy()
        cand = np.flatnonzero((sizes - n_avail > 0) & (n_avail > 0))   # has a labeled or selected member
        for g in cand[rng.permutation(cand.size)].tolist():
            if remaining == 0:
                break
            m = min(int(caps[g]), int(n_avail[g]), remaining)
            remaining -= take(FAMILIAR, np.full(m, g), rng.choice(int(n_avail[g]), size=m, replace=False))
        remaining -= fill(remaining)
    return Plan(draws, novel_target, familiar_target, total)


def resolve(p: Plan, start: np.ndarray, end: np.ndarray, avail: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(positions, reasons) of the plan's picks in member arrays sorted by (cluster, state id):
    cluster g's members are ``start[g]:end[g]`` (needed only for the clusters the plan takes from);
    ``avail`` (bool, changed in place) marks the unlabeled members."""
    picks: list[np.ndarray] = []
    for d in p.draws:
        pos = np.empty(d.cluster.size, np.int64)
        for g in np.unique(d.cluster).tolist():
            at = np.flatnonzero(d.cluster == g)
            s, e = int(start[g]), int(end[g])
            pos[at] = s + np.flatnonzero(avail[s:e])[d.rank[at]]
        avail[pos] = False
        picks.append(pos)
    if not picks:
        return np.zeros(0, np.int64), np.zeros(0, dtype=object)
    why = np.repeat(np.array([d.reason for d in p.draws], dtype=object), [d.cluster.size for d in p.draws])
    pos_all = np.concatenate(picks)
    assert pos_all.size == p.total, (pos_all.size, p.total)
    return pos_all, why


def _as_string_array(values: Any) -> pa.Array:
    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks()
    if isinstance(values, pa.Array):
        return values.cast(pa.string())
    return pa.array(np.asarray(values, dtype=object), pa.string())


def _cluster_array(values: Any) -> np.ndarray:
    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks()
    if isinstance(values, pa.Array):
        nulls = values.null_count
        if nulls:
            raise NotClusteredError(f"{nulls} states have no cluster_id: run `curation cluster` first")
        return np.asarray(values.cast(pa.int64()), np.int64)
    arr = np.asarray(values)
    if arr.dtype.kind == "f":
        if np.isnan(arr).any():
            raise NotClusteredError(f"{int(np.isnan(arr).sum())} states have no cluster_id: "
                                    "run `curation cluster` first")
    elif arr.dtype.kind not in "iu" and arr.size:
        if any(v is None for v in arr.tolist()):
            raise NotClusteredError("some states have no cluster_id: run `curation cluster` first")
    return arr.astype(np.int64)


def _bool_array(name: str, values: Any, n: int) -> np.ndarray:
    if isinstance(values, (pa.Array, pa.ChunkedArray)):
        values = pc.fill_null(values, False).to_numpy(zero_copy_only=False)
    arr = np.asarray(values, dtype=bool)
    if arr.shape != (n,):
        raise ConfigError(f"{name} must have shape ({n},), got {arr.shape}")
    return arr
