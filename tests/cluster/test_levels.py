"""Exact UPGMA by levels (curation/cluster/levels.py): equal to scipy state for state, in a bounded
number of node pairs per level, and how the engine routes to it."""
import numpy as np
import pytest

from curation.cluster import levels as L
from curation.cluster.distance import DistanceWeights, state_vectors
from curation.cluster.engine import ClusterConfig, cluster, dedup
from curation.cluster.exact import exact_labels
from curation.cluster.testing import generate_raw, generate_states
from cluster_helpers import same_partition


def _levels(z, tau, budget):
    U, inv, w = dedup(z)
    lab, rep = L.levels_upgma(U, w, tau, budget)
    return lab[inv], rep


CASES = [
    # (what, n, seed, tau, edge budget per level)
    ("generated", 3000, 0, 10.0, 2e4),
    ("generated", 3000, 1, 5.0, 5e3),
    ("generated", 2500, 2, 20.0, 3e4),
    ("weighted", 2500, 3, 10.0, 1e4),
    ("blobs", 2000, 4, 10.0, 5e3),
    ("duplicates", 3000, 5, 10.0, 1e4),
    ("stopped, 1 mm noise", 3000, 6, 10.0, 2e4),
    ("stopped, 1 µm noise", 3000, 7, 10.0, 2e4),
]


def _case(what, n, seed):
    if what.startswith("stopped"):      # the stopped vehicles' states packed far below 0.01 tau
        return generate_states(n, seed=seed, noise=1e-3 if "mm" in what else 1e-6)
    if what == "generated":
        return generate_states(n, seed=seed)
    if what == "weighted":
        raw = generate_raw(n, seed=seed)
        return state_vectors(raw["fut_xy"], raw["v"], raw["a"], raw["h"], DistanceWeights(k_a=1.0, k_v=1.0, k_h=5.0))
    if what == "blobs":
        rng = np.random.default_rng(seed)
        centres = rng.normal(0, 0.9, size=(n // 40, 27))
        return centres[rng.integers(0, len(centres), n)] + rng.normal(0, 0.15, size=(n, 27))
    z = generate_states(n // 2, seed=seed)          # every state twice or more: weighted nodes
    return np.vstack([z, z[: n // 2], z[: n // 4]])


@pytest.mark.parametrize("what,n,seed,tau,budget", CASES)
def test_levels_equal_scipy(what, n, seed, tau, budget):
    z = _case(what, n, seed)
    lab, rep = _levels(z, tau, budget)
    assert same_partition(lab, exact_labels(z, tau))
    assert len(rep["levels"]) >= 2                     # the budget made it cut below tau first
    assert rep["levels"][-1]["cut"] == tau
    cuts = [lv["cut"] for lv in rep["levels"]]
    assert cuts == sorted(cuts) and len(set(cuts)) == len(cuts)
    # a level holds about the budget (its count is estimated from a row sample), never the tau-pairs
    assert rep["peak_edges"] <= L._OVER_BUDGET * budget


def test_first_level_goes_below_the_usual_start_for_tight_stopped_states():
    z = generate_states(3000, seed=6, noise=1e-3)
    lab, rep = _levels(z, 10.0, 2e4)
    assert rep["levels"][0]["cut"] < L._FIRST * 10.0
    assert same_partition(lab, exact_labels(z, 10.0))


def test_levels_hold_far_fewer_pairs_than_exact_mode():
    z = generate_states(6000, seed=7)
    full = cluster(z, 10.0, ClusterConfig(exact_max_states=100))
    tau_pairs = full.report["sparse_edges"]
    lab, rep = _levels(z, 10.0, tau_pairs / 20)
    assert same_partition(lab, full.labels)
    assert rep["peak_edges"] < tau_pairs / 5


def test_one_row_and_empty():
    lab, rep = L.levels_upgma(np.zeros((1, 27)), np.ones(1), 10.0, 100)
    assert lab.tolist() == [0] and rep["levels"] == []


def test_no_level_fits_raises():
    z = np.random.default_rng(0).normal(0, 0.01, size=(400, 27))     # one clique far below tau
    U, inv, w = dedup(z)
    with pytest.raises(L.LevelsOverBudget, match="budget"):
        L.levels_upgma(U, w, 10.0, 5)


def test_engine_routes_to_levels_and_back():
    z = generate_states(3000, seed=8)
    ref = exact_labels(z, 10.0)
    base = dict(exact_max_states=100, scale_above=1000)
    est = cluster(z, 10.0, ClusterConfig(**base)).report["exact_pairs_estimate"]
    r = cluster(z, 10.0, ClusterConfig(**base, exact_max_edges=est / 4, max_edges=est / 20))
    assert r.report["mode"] == "levels" and r.exact.all() and r.report["states_exact"] == len(z)
    assert same_partition(r.labels, ref)
    assert (r.component == 0).all() and r.report["components"] == 1
    # no level fits: the scale mode, and the reason in the report
    s = cluster(np.random.default_rng(0).normal(0, 0.01, size=(1500, 27)), 10.0,
                ClusterConfig(**base, exact_max_edges=1, max_edges=5))
    assert s.report["mode"] == "scale" and "levels_fallback" in s.report


def test_member_sums_equal_the_scalar_double_loop():
    """Each edge's member-pair sum, done by the row of its larger node with that node's rows as the
    inner (vectorised) loop, equals the plain double loop in that order bit for bit; sizes from 1 to
    70 rows (both kernels' paths), equal-size ties included, nodes chunked over the threads."""
    from curation.cluster.kernels import dist
    from curation.cluster.sparse_upgma import build_rows

    rng = np.random.default_rng(7)
    sizes = np.concatenate([np.ones(40, int), rng.integers(2, 9, 40), rng.integers(9, 71, 20), [30, 30, 30]])
    rng.shuffle(sizes)
    ss = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    U = rng.normal(0, 3, size=(ss[-1], 27))
    w = rng.integers(1, 4, ss[-1]).astype(np.float64)
    k = len(sizes)
    iu, ju = np.triu_indices(k, 1)
    keep = rng.random(len(iu)) < 0.3
    ei, ej = iu[keep].astype(np.int64), ju[keep].astype(np.int64)
    got = L.member_sums(U, w, ss, build_rows(ei, ej, k), len(ei), seed=3)
    for e in range(len(ei)):
        a, b = int(ei[e]), int(ej[e])
        if sizes[a] > sizes[b] or (sizes[a] == sizes[b] and a > b):
            a, b = b, a                        # b: the owner, the inner loop
        s = 0.0
        for x in range(ss[a], ss[a + 1]):
            for y in range(ss[b], ss[b + 1]):
                s += w[x] * w[y] * dist.py_func(U, x, U, y)
        assert got[e] == s, (e, got[e], s)
