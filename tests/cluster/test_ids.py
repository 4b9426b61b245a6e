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
