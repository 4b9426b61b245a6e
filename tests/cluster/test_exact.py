import numpy as np
import pytest
from scipy.cluster.hierarchy import linkage, fcluster

from curation.cluster.distance import condensed
from curation.cluster.exact import exact_labels, ExactTooLarge
from curation.cluster.testing import generate_states
from cluster_helpers import same_partition


@pytest.mark.parametrize("seed", [0, 1])
def test_matches_scipy(seed):
    z = generate_states(600, seed=seed)
    ref = fcluster(linkage(condensed(z), method="average"), 10.0, criterion="distance")
    assert same_partition(exact_labels(z, 10.0), ref)


def test_memory_error_names_n():
    z = np.zeros((5000, 27))
    with pytest.raises(ExactTooLarge, match=r"n=5000.*GiB"):
        exact_labels(z, 10.0, memory_limit=1 << 20)
