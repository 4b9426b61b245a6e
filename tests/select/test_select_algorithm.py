"""The pure selection (SPEC §6): invariants on generated pools, exact results on tiny ones."""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import pytest

from curation.errors import ConfigError
from curation.select import NotClusteredError, SelectConfig, depth_cap, select


def pool(sizes: list[int], labeled_share: float = 0.0, seed: int = 0, shuffle: bool = True):
    """States of clusters with the given sizes (cluster id = position), some of them labeled."""
    rng = np.random.default_rng(seed)
    cid = np.repeat(np.arange(len(sizes), dtype=np.int64), sizes)
    n = cid.size
    sid = np.array([f"log{i % 7}@{1_000_000 + i:09d}" for i in range(n)], dtype=object)
    perm = rng.permutation(n) if shuffle else np.arange(n)
    cid, sid = cid[perm], sid[perm]
    single = np.bincount(cid)[cid] == 1
    labeled = rng.random(n) < labeled_share
    return sid, cid, single, labeled


GENERATED = {
    "cold-start": dict(sizes=[1] * 30 + [2] * 10 + [5] * 6 + [40, 120], labeled=0.0),
    "some-labeled": dict(sizes=[1] * 30 + [2] * 10 + [5] * 6 + [40, 120], labeled=0.15),
    "mostly-labeled": dict(sizes=[1] * 10 + [3] * 10 + [50] * 3, labeled=0.8),
    "one-giant": dict(sizes=[1] * 5 + [400], labeled=0.05),
}


@pytest.mark.parametrize("case", GENERATED.values(), ids=GENERATED.keys())
@pytest.mark.parametrize("budget,alpha,beta", [(25, 0.5, 0.3), (60, 0.2, 1.0), (150, 0.8, 0.1), (1000, 0.5, 0.5)],
                         ids=["B25", "B60", "B150", "B1000-over"])
def test_invariants(case, budget, alpha, beta):
    sid, cid, single, labeled = pool(case["sizes"], case["labeled"])
    sel = select(sid, cid, single, labeled, budget, alpha, beta, seed=3)
    idx = sel.indices
    assert len(idx) == min(budget, int((~labeled).sum()))  # exactly min(B, |unlabeled|)
    assert len(np.unique(idx)) == len(idx)  # distinct
    assert not labeled[idx].any()  # none already labeled
    # per phase, the candidate draws of one cluster give at most its depth cap (fills excluded)
    sizes = np.bincount(cid)
    caps = depth_cap(sizes, beta)
    for reason in ("novel_cluster", "familiar"):
        got = np.bincount(cid[idx[sel.reasons == reason]], minlength=sizes.size)
        assert (got <= caps).all(), reason
    # novel-singleton picks are singletons, novel-cluster picks are from clusters without labels
    n_lab = np.bincount(cid[labeled], minlength=sizes.size)
    assert single[idx[sel.reasons == "novel_singleton"]].all()
    assert (n_lab[cid[idx[sel.reasons == "novel_cluster"]]] == 0).all()
    assert (~single[idx[sel.reasons == "novel_cluster"]]).all()
    # ⌈α·B⌉ novel picks whenever the novel candidates' capacity allows it
    novel = n_lab == 0
    capacity = int(np.minimum(caps, sizes)[novel].sum())
    target = min(math.ceil(alpha * budget), len(idx))
    n_novel = int(np.isin(sel.reasons, ["novel_cluster", "novel_singleton"]).sum())
    if capacity >= target:
        assert n_novel == target
    else:
        assert n_novel == capacity


@pytest.mark.parametrize("alpha", [0.0, 1.0], ids=["alpha0", "alpha1"])
def test_alpha_extremes(alpha):
    sid, cid, single, labeled = pool([1] * 20 + [4] * 10 + [30] * 2, labeled_share=0.2, seed=1)
    sel = select(sid, cid, single, labeled, 30, alpha, 0.5, seed=0)
    c = sel.counts()
    assert len(sel) == 30
    if alpha == 0.0:
        assert c["novel_cluster"] == c["novel_singleton"] == 0 and sel.novel_target == 0
        assert c["familiar"] > 0
    else:
        assert c["familiar"] == 0 and sel.familiar_target == 0
        assert c["novel_cluster"] + c["novel_singleton"] + c["random_fill"] == 30


def test_random_fill_when_familiar_clusters_are_exhausted():
    # two clusters of 10, one labeled member each, depth cap 1: the familiar phase gives 2, fill 3
    sid, cid, single, labeled = pool([10, 10], shuffle=False)
    labeled[[0, 10]] = True
    sel = select(sid, cid, single, labeled, 5, 0.0, 0.1, seed=4)
    assert sel.counts() == {"novel_cluster": 0, "novel_singleton": 0, "familiar": 2, "random_fill": 3}
    assert sorted(cid[sel.indices[sel.reasons == "familiar"]].tolist()) == [0, 1]
    assert list(sel.reasons[:2]) == ["familiar", "familiar"]  # fills come after the phase's draws


def test_random_fill_when_novel_candidates_run_out():
    # one novel singleton and a familiar cluster: α·B = 3 novel slots, one candidate → 2 filled
    sid, cid, single, labeled = pool([1, 6], shuffle=False)
    labeled[1] = True
    sel = select(sid, cid, single, labeled, 4, 0.75, 1.0, seed=0)
    assert list(sel.reasons) == ["novel_singleton", "random_fill", "random_fill", "familiar"]


def test_cold_start_alpha0_is_all_random_fill():
    sid, cid, single, labeled = pool([1] * 5 + [10] * 3)
    sel = select(sid, cid, single, labeled, 12, 0.0, 0.5, seed=2)
    assert sel.counts()["random_fill"] == 12  # no familiar cluster exists before anything is labeled


@pytest.mark.parametrize("budget", [0, 7, 8, 100], ids=["B0", "B-below", "B-equal", "B-above"])
def test_budget_edges(budget):
    sid, cid, single, labeled = pool([1, 3, 6], shuffle=False)
    labeled[[1, 4]] = True  # 8 unlabeled
    sel = select(sid, cid, single, labeled, budget, 0.5, 0.5, seed=0)
    assert len(sel) == min(budget, 8)
    if budget >= 8:
        assert sorted(sel.indices.tolist()) == sorted(np.flatnonzero(~labeled).tolist())


def test_independent_of_row_order_and_seed_matters():
    sid, cid, single, labeled = pool([1] * 30 + [5] * 20 + [50], labeled_share=0.1, seed=9, shuffle=False)
    a = select(sid, cid, single, labeled, 40, 0.5, 0.4, seed=11)
    perm = np.random.default_rng(0).permutation(len(sid))
    b = select(sid[perm], cid[perm], single[perm], labeled[perm], 40, 0.5, 0.4, seed=11)
    assert sid[a.indices].tolist() == sid[perm][b.indices].tolist()
    assert a.reasons.tolist() == b.reasons.tolist()
    c = select(sid, cid, single, labeled, 40, 0.5, 0.4, seed=12)
    assert sid[c.indices].tolist() != sid[a.indices].tolist()


# ---- tiny examples with known results -----------------------------------------------------------
# cluster 10: a0..a3 (novel), cluster 20: b0 b1 b2 (b0 labeled → familiar), cluster 30: s0 (singleton)
TINY_SID = np.array(["a0", "a1", "a2", "a3", "b0", "b1", "b2", "s0"], dtype=object)
TINY_CID = np.array([10, 10, 10, 10, 20, 20, 20, 30])
TINY_SINGLE = TINY_CID == 30
TINY_LABELED = TINY_SID == "b0"


def tiny(budget, alpha, beta, seed=0):
    # rows deliberately reversed: the result must not depend on the input order
    r = slice(None, None, -1)
    sel = select(TINY_SID[r], TINY_CID[r], TINY_SINGLE[r], TINY_LABELED[r], budget, alpha, beta, seed)
    return list(zip(TINY_SID[r][sel.indices].tolist(), sel.reasons.tolist(), strict=True))


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_tiny_whole_novel_pool(seed):
    # β = 1: cluster 10 gives all 4, the singleton its state; that is the whole novel capacity
    got = tiny(5, 1.0, 1.0, seed)
    assert sorted(got) == [("a0", "novel_cluster"), ("a1", "novel_cluster"), ("a2", "novel_cluster"),
                           ("a3", "novel_cluster"), ("s0", "novel_singleton")]


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_tiny_familiar_only(seed):
    # α = 0, β = 1: the only familiar cluster is 20; its 2 unlabeled members are exactly the budget
    assert sorted(tiny(2, 0.0, 1.0, seed)) == [("b1", "familiar"), ("b2", "familiar")]


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 42])
def test_tiny_replayed_draws(seed):
    """B = 4, α = .5, β = .5: replay the documented draw sequence by hand."""
    rng = np.random.default_rng(seed)
    members = {10: ["a0", "a1", "a2", "a3"], 20: ["b0", "b1", "b2"], 30: ["s0"]}
    caps = {10: 2, 20: 1, 30: 1}  # max(1, ⌊.5·|c|⌋) with |c| = 4, 3, 1
    taken: list[tuple[str, str]] = []
    done = {"b0"}
    remaining = 2  # ⌈.5·4⌉
    for c in np.array([10, 30])[rng.permutation(2)].tolist():  # novel candidates sorted by id
        if remaining == 0:
            break
        if c == 30:
            taken.append(("s0", "novel_singleton"))
            remaining -= 1
        else:
            m = min(caps[10], remaining)
            for j in rng.choice(4, size=m, replace=False).tolist():
                taken.append((members[10][j], "novel_cluster"))
            remaining -= m
    done |= {s for s, _ in taken}
    remaining = 2
    fam = [c for c in (10, 20, 30) if any(s in done for s in members[c]) and any(s not in done for s in members[c])]
    for c in np.array(fam)[rng.permutation(len(fam))].tolist():
        if remaining == 0:
            break
        avail = [s for s in members[c] if s not in done]
        m = min(caps[c], len(avail), remaining)
        for j in rng.choice(len(avail), size=m, replace=False).tolist():
            taken.append((avail[j], "familiar"))
            done.add(avail[j])
        remaining -= m
    if remaining:
        pool_ = [s for s in TINY_SID.tolist() if s not in done]
        for j in rng.choice(len(pool_), size=remaining, replace=False).tolist():
            taken.append((pool_[j], "random_fill"))
    assert tiny(4, 0.5, 0.5, seed) == taken


# ---- validation ---------------------------------------------------------------------------------
BAD = {
    "alpha-negative": (dict(alpha=-0.1), "alpha"),
    "alpha-above-1": (dict(alpha=1.5), "alpha"),
    "alpha-nan": (dict(alpha=float("nan")), "alpha"),
    "beta-zero": (dict(beta=0.0), "beta"),
    "beta-above-1": (dict(beta=1.01), "beta"),
    "budget-negative": (dict(budget=-1), "budget"),
    "budget-float": (dict(budget=2.5), "budget"),
    "budget-bool": (dict(budget=True), "budget"),
    "seed-negative": (dict(seed=-3), "seed"),
    "seed-float": (dict(seed=1.5), "seed"),
    "alpha-text": (dict(alpha="0.5"), "alpha"),
}


@pytest.mark.parametrize("override,field", BAD.values(), ids=BAD.keys())
def test_bad_config(override, field):
    params = dict(budget=10, alpha=0.5, beta=0.5, seed=0) | override
    with pytest.raises(ConfigError, match=field) as exc:
        SelectConfig(**params)
    assert repr(override[field])[:3] in str(exc.value)


def test_rounding_of_targets_and_caps():
    assert SelectConfig(budget=10, alpha=0.7, beta=1.0).novel_target == 7  # 0.7·10 = 7.000000000000001
    assert depth_cap(np.array([100, 1, 3]), 0.29).tolist() == [29, 1, 1]  # 0.29·100 = 28.999…


def test_null_cluster_ids_are_refused():
    cid = pa.array([1, None, 2], pa.int64())
    with pytest.raises(NotClusteredError, match="curation cluster"):
        select(["a", "b", "c"], cid, [True, True, True], [False] * 3, 2, 0.5, 0.5)


def test_inconsistent_singleton_flag_is_refused():
    with pytest.raises(ConfigError, match="is_singleton.*cluster_id 1"):
        select(["a", "b"], [1, 1], [True, True], [False, False], 1, 0.5, 0.5)
