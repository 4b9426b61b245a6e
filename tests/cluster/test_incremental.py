import numpy as np
import pytest

from curation.cluster.engine import ClusterConfig, cluster
from curation.cluster.incremental import ClusterState, assign_stable_ids, cluster_incremental
from curation.cluster.testing import generate_states
from cluster_helpers import same_partition


def test_stable_ids_rule():
    prev = np.array([5, 5, 5, 7, 7, 9, -1, -1])
    new = np.array([0, 0, 1, 1, 1, 2, 2, 3])
    # cluster 0 {0,1}: overlap 2 with id 5; cluster 1 {2,3,4}: overlap 2 with 7, 1 with 5
    # cluster 2 {5,6}: overlap 1 with 9; cluster 3 {7}: new -> counter from 10
    ids = assign_stable_ids(prev, new)
    assert ids.tolist() == [5, 5, 7, 7, 7, 9, 9, 10]


def test_stable_ids_ties_and_split():
    prev = np.array([3, 3, 3, 3])
    new = np.array([1, 1, 0, 0])        # split in two equal halves: tie -> smallest member index
    ids = assign_stable_ids(prev, new, next_id=100)
    assert ids.tolist() == [3, 3, 100, 100]
    # relabelling the new clustering does not change the result
    assert assign_stable_ids(prev, new + 7, next_id=100).tolist() == ids.tolist()


def test_stable_ids_persist_unchanged():
    rng = np.random.default_rng(0)
    lab = rng.integers(0, 50, 1000)
    prev = rng.permutation(50)[lab] * 3
    assert np.array_equal(assign_stable_ids(prev, lab), prev)


def _split(n, seed, frac):
    z = generate_states(n, seed=seed)
    k = int(n * (1 - frac))
    return z[:k], z[k:]


@pytest.mark.parametrize("seed", [0, 1])
def test_incremental_small_components_exact(seed):
    # exact_max_states above n: every component is re-clustered whole -> equal to scratch
    z0, z1 = _split(2500, seed, 0.2)
    cfg = ClusterConfig(exact_max_states=5000)
    st = ClusterState.from_scratch(z0, 10.0, cfg)
    st2, rep = cluster_incremental(st, z1)
    full = cluster(np.vstack([z0, z1]), 10.0, cfg)
    assert same_partition(st2.labels, full.labels)
    assert st2.exact.all()


def test_incremental_leaves_untouched_alone():
    z0 = generate_states(1500, seed=3)
    # new states far from everything: nothing old is re-clustered
    z1 = z0[:20].copy(); z1[:, :24] += 500.0
    cfg = ClusterConfig(exact_max_states=5000)
    st = ClusterState.from_scratch(z0, 10.0, cfg)
    st2, rep = cluster_incremental(st, z1)
    assert rep["reclustered_prev_states"] == 0
    assert np.array_equal(st2.ids[:1500], st.ids)
    assert same_partition(st2.labels[:1500], st.labels)


def test_incremental_exact_lake_equals_full():
    # a giant component above exact_max_states, but a lake small enough for exact mode: the
    # touched components are re-clustered whole, so day by day == from scratch, state for state
    z0, z1 = _split(4000, 5, 0.1)
    cfg = ClusterConfig(exact_max_states=100, snap_fraction=0.0, noise_sigma=0.0)
    st = ClusterState.from_scratch(z0, 10.0, cfg)
    assert st.report["largest_component"] > cfg.exact_max_states
    st2, rep = cluster_incremental(st, z1)
    full = cluster(np.vstack([z0, z1]), 10.0, cfg)
    assert same_partition(st2.labels, full.labels)
    assert st2.exact.all() and full.exact.all()
    # persisting clusters keep their ids
    assert (st2.ids[: len(z0)] == st.ids).mean() > 0.9


def test_incremental_rebuilds_when_the_giant_component_is_touched():
    # scale mode (lake above scale_above), one giant component touched by the new states: the
    # whole lake is re-clustered, so the result equals a from-scratch run on the same states
    z0, z1 = _split(4000, 5, 0.1)
    cfg = ClusterConfig(exact_max_states=100, scale_above=3000, exact_max_edges=0, levels_max_pairs=0, scale_snap_fraction=0.03)
    st = ClusterState.from_scratch(z0, 10.0, cfg)
    st2, rep = cluster_incremental(st, z1)
    assert rep["rebuilt"] and rep["touched_share"] >= cfg.full_recluster_share
    full = cluster(np.vstack([z0, z1]), 10.0, cfg)
    assert same_partition(st2.labels, full.labels)
    np.testing.assert_array_equal(st2.exact, full.exact)
    assert (st2.ids[: len(z0)] == st.ids).mean() > 0.9


def test_incremental_whole_components_scale_mode():
    from sklearn.metrics import adjusted_rand_score
    z0, z1 = _split(4000, 5, 0.1)
    # never rebuild: the touched components are re-clustered whole, with their own micro-clusters
    cfg = ClusterConfig(exact_max_states=100, scale_above=3000, exact_max_edges=0, levels_max_pairs=0, scale_snap_fraction=0.03,
                        full_recluster_share=2.0)
    st = ClusterState.from_scratch(z0, 10.0, cfg)
    st2, rep = cluster_incremental(st, z1)
    assert not rep["rebuilt"]
    full = cluster(np.vstack([z0, z1]), 10.0, cfg)
    assert rep["reclustered_prev_states"] <= len(z0)
    assert adjusted_rand_score(full.labels, st2.labels) > 0.97
    same = st2.ids[: len(z0)] == st.ids
    assert same.mean() > 0.9
