"""The τ-neighbour search against brute force: every pair, the reference's d bit for bit.

The sets mix moving states with a dense stopped-vehicle blob, so the search takes both its scalar
sweep (where the bounding coordinates reject) and its vectorised windows (where they reject
nothing)."""
import numpy as np
import pytest

from curation.cluster.radius_pairs import Grid, radius_pairs_d
from curation.cluster.distance import condensed
from curation.cluster.testing import generate_raw, generate_states
from curation.cluster.distance import state_vectors


def _blobby(n, seed):
    raw = generate_raw(n, seed=seed)
    z = state_vectors(raw["fut_xy"], raw["v"], raw["a"], raw["h"])
    stopped = z[raw["kind"] == "stopped"]
    # three times as many stopped states as the mix has: long candidate windows
    return np.concatenate([z, stopped, stopped + 1e-3])


def _brute(z, thr, rad=None):
    n = len(z)
    d = condensed(z)
    i, j = np.triu_indices(n, 1)
    lim = thr if rad is None else thr + rad[i] + rad[j]
    keep = d <= lim
    return i[keep], j[keep], d[keep]


def _sorted(i, j, d):
    o = np.lexsort((j, i))
    return i[o], j[o], d[o]


@pytest.mark.parametrize("thr", [0.3, 0.453, 2.0, 10.0])
def test_pairs_equal_brute_force_bit_for_bit(thr):
    z = _blobby(2500, 5)
    bi, bj, bd = _brute(z, thr)
    i, j, d = _sorted(*radius_pairs_d(z, thr))
    assert len(bi) > 1000
    np.testing.assert_array_equal(i, bi)
    np.testing.assert_array_equal(j, bj)
    # no radii: the distances are the reference matrix's, not merely close
    np.testing.assert_array_equal(d, bd)


def test_pairs_with_radii_equal_brute_force():
    z = _blobby(2000, 6)
    rad = np.random.default_rng(0).uniform(0.0, 0.3, len(z))
    bi, bj, bd = _brute(z, 1.5, rad)
    i, j, d = _sorted(*radius_pairs_d(z, 1.5, rad))
    np.testing.assert_array_equal(i, bi)
    np.testing.assert_array_equal(j, bj)
    np.testing.assert_allclose(d, bd, rtol=1e-12)


def test_threads_give_the_same_arrays():
    z = np.concatenate([generate_states(3000, 7), _blobby(1500, 8)])
    g = Grid(z, 0.8)
    one = g.pairs()
    many = g.pairs_threaded(threads=2)
    for a, b in zip(one, many, strict=True):
        np.testing.assert_array_equal(a, b)
