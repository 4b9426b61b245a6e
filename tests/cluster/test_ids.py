import numpy as np

from curation.cluster.ids import assign_stable_ids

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



def test_stable_ids_weighted_majority():
    # micro-clusters as elements: the heavy element decides which previous id the cluster keeps
    prev = np.array([1, 2, 2, -1])
    new = np.array([0, 0, 0, 1])
    w = np.array([10.0, 1.0, 1.0, 3.0])
    assert assign_stable_ids(prev, new, next_id=50, weights=w).tolist() == [1, 1, 1, 50]
    assert assign_stable_ids(prev, new, next_id=50).tolist() == [2, 2, 2, 50]


def _ids_by_sort(prev, lab, next_id, w):
    """The rule of assign_stable_ids written with np.unique over (cluster, previous id) keys."""
    _, lab = np.unique(lab, return_inverse=True)
    k = lab.max() + 1
    first = np.array([np.flatnonzero(lab == c)[0] for c in range(k)])
    out = np.full(k, -1)
    has = prev >= 0
    base = prev[has].max() + 1
    up, inv = np.unique(lab[has] * base + prev[has], return_inverse=True)
    cnt = np.bincount(inv, weights=w[has])
    cl, pid = up // base, up % base
    used = set()
    for t in np.lexsort((first[cl], pid, -cnt)):
        if out[cl[t]] < 0 and pid[t] not in used:
            out[cl[t]] = pid[t]
            used.add(pid[t])
    fresh = np.flatnonzero(out < 0)
    out[fresh[np.argsort(first[fresh], kind="stable")]] = np.arange(next_id, next_id + len(fresh))
    return out[lab]


def test_stable_ids_equal_the_rule_written_with_a_sort():
    rng = np.random.default_rng(7)
    for _ in range(20):
        n = int(rng.integers(1, 400))
        lab = rng.integers(0, int(rng.integers(1, 30)), n) * 11
        prev = np.where(rng.random(n) < 0.8, rng.integers(0, int(rng.integers(1, 40)), n) * 5, -1)
        prev[0] = max(prev[0], 0)
        w = rng.integers(1, 4, n).astype(np.float64)
        assert np.array_equal(assign_stable_ids(prev, lab, next_id=1000, weights=w), _ids_by_sort(prev, lab, 1000, w))
