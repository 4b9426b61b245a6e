import dataclasses

import numpy as np
import pytest
from scipy.spatial.distance import squareform

from curation.cluster.distance import DistanceWeights, state_vectors, pairwise, condensed, distance_to_point


def _two_states():
    fut = np.zeros((2, 12, 2))
    fut[1, 0] = (3.0, 4.0)      # 5 m
    fut[1, 1] = (1.0, 0.0)      # 1 m
    fut[1, 11] = (-6.0, 8.0)    # 10 m
    v = np.array([0.0, 4.0]); a = np.array([0.0, 2.0]); h = np.array([0.0, -0.5])
    return fut, v, a, h


def test_hand_computed_default_weights():
    z = state_vectors(*_two_states())
    assert z.shape == (2, 27) and z.dtype == np.float64
    # 5 + 1 + 10 + 2/20 + 4/40 + 0.5
    assert pairwise(z)[0, 1] == pytest.approx(16.7, abs=1e-12)
    assert pairwise(z)[1, 0] == pytest.approx(16.7, abs=1e-12)
    assert pairwise(z)[0, 0] == 0.0


def test_hand_computed_custom_weights():
    w = DistanceWeights(k_a=1.0, k_v=0.5, k_h=2.0)
    z = state_vectors(*_two_states(), weights=w)
    assert pairwise(z)[0, 1] == pytest.approx(16 + 2 * 1.0 + 4 * 0.5 + 0.5 * 2.0, abs=1e-12)
    with pytest.raises(dataclasses.FrozenInstanceError):
        w.k_a = 3.0  # frozen


def test_layout_and_bound():
    rng = np.random.default_rng(0)
    fut = rng.normal(size=(50, 12, 2)); v, a, h = rng.normal(size=(3, 50))
    z = state_vectors(fut, v, a, h)
    assert np.array_equal(z[:, :24], fut.reshape(50, 24))
    assert np.allclose(z[:, 24:], np.c_[a / 20, v / 40, h])
    D = pairwise(z)
    brute = np.array([[np.linalg.norm(fut[i] - fut[j], axis=1).sum() + abs(a[i] - a[j]) / 20
                       + abs(v[i] - v[j]) / 40 + abs(h[i] - h[j]) for j in range(50)] for i in range(50)])
    assert np.allclose(D, brute, atol=1e-12)
    L2 = np.linalg.norm(z[:, None] - z[None], axis=2)
    assert (D >= L2 - 1e-12).all()           # d >= ||z_i - z_j||_2 (SPEC §3)
    assert np.allclose(squareform(condensed(z)), D, atol=1e-12)
    assert np.allclose(pairwise(z[:7], z), D[:7])
    assert np.allclose(distance_to_point(z, z[3]), D[:, 3])


def test_state_vectors_shape_check():
    with pytest.raises(ValueError):
        state_vectors(np.zeros((3, 10, 2)), np.zeros(3), np.zeros(3), np.zeros(3))


def test_centroids_and_spreads_of_chosen_rows_equal_the_summary_arrays_bit_for_bit() -> None:
    from curation.cluster import kernels as K
    from curation.cluster.index import Centroids
    from curation.cluster.summary import spreads_of, squares

    rng = np.random.default_rng(7)
    m = 500
    w = rng.integers(1, 40, m).astype(np.float64)
    z = rng.normal(0, 3, (m, 27))
    linear = z * w[:, None]
    square = squares(z, w) + rng.uniform(0, 2, (m, 15)) * (w[:, None] > 1)   # some spread where w > 1
    square[::7] = squares(z[::7], w[::7])                                    # and rows with none (rounding)
    rows = rng.choice(m, 200, replace=False).astype(np.int64)
    C, V = np.empty((len(rows), 27)), np.empty((len(rows), 15))
    K.centroids_spreads_nb(w, linear, square, rows, C, V)
    assert np.array_equal(C, Centroids(linear, w).rows(rows))
    assert np.array_equal(V, spreads_of(w[rows], linear[rows], square[rows]))
