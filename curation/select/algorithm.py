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
    k = sizes.size
    group = np.repeat(np.arange(k), sizes)
    single = single_in[order]
    bad = np.flatnonzero(single != (sizes == 1)[group])
    if bad.size:
        raise ConfigError(f"is_singleton disagrees with the cluster sizes (cluster_id {int(c_sorted[bad[0]])}); "
                          "re-run `curation cluster`")
    avail = ~labeled_in[order]  # unlabeled and not yet selected, in canonical order
    n_labeled = np.bincount(group, weights=~avail, minlength=k).astype(np.int64)
    caps = depth_cap(sizes, cfg.beta)
    rng = np.random.default_rng(cfg.seed)

    total = min(cfg.budget, int(avail.sum()))
    picks: list[np.ndarray] = []
    reasons: list[str] = []
    reason_len: list[int] = []

    def take(pos: np.ndarray, reason: str) -> int:
        avail[pos] = False
        picks.append(pos)
        reasons.append(reason)
        reason_len.append(pos.size)
        return int(pos.size)

    def fill(remaining: int) -> int:
        if remaining <= 0:
            return 0
        pool = np.flatnonzero(avail)
        r = min(remaining, pool.size)
        return take(pool[rng.choice(pool.size, size=r, replace=False)], RANDOM_FILL)

    # 1. novel phase
    novel_target = min(cfg.novel_target, total)
    remaining = novel_target
    if remaining > 0:
        cand = np.flatnonzero(n_labeled == 0)
        for g in cand[rng.permutation(cand.size)].tolist():
            if remaining == 0:
                break
            s, e = int(bounds[g]), int(bounds[g + 1])
            if e - s == 1:
                remaining -= take(np.array([s], np.int64), NOVEL_SINGLETON)
            else:
                m = min(int(caps[g]), remaining)
                remaining -= take(s + rng.choice(e - s, size=m, replace=False), NOVEL_CLUSTER)
        remaining -= fill(remaining)

    # 2.-3. familiar phase: every pick so far counts as labeled
    familiar_target = total - (novel_target - remaining)
    remaining = familiar_target
    if remaining > 0:
        n_avail = np.bincount(group, weights=avail, minlength=k).astype(np.int64)
        familiar = sizes - n_avail > 0  # has a labeled or an already selected member
        cand = np.flatnonzero(familiar & (n_avail > 0))
        for g in cand[rng.permutation(cand.size)].tolist():
            if remaining == 0:
                break
            s, e = int(bounds[g]), int(bounds[g + 1])
            members = s + np.flatnonzero(avail[s:e])
            m = min(int(caps[g]), members.size, remaining)
            remaining -= take(members[rng.choice(members.size, size=m, replace=False)], FAMILIAR)
        remaining -= fill(remaining)

    pos = np.concatenate(picks) if picks else np.zeros(0, np.int64)
    why = np.repeat(np.array(reasons, dtype=object), reason_len) if picks else np.zeros(0, dtype=object)
    assert pos.size == total, (pos.size, total)
    return Selection(order[pos], why, novel_target, familiar_target)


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
