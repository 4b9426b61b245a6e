"""Trajectory-state clustering (SPEC §3–§4); how a lake is clustered is told in README.md here.

Public API::

    from curation.cluster import (
        DistanceWeights, state_vectors, pairwise, condensed,   # the distance d (SPEC §3)
        exact_labels,                                          # exact UPGMA, the small-lake reference
        ClusterConfig, ClusterResult, cluster,                 # the engine on an array of states
        StreamConfig, Summary, absorb, cluster_summary,        # the lake's streaming summary
        assign_stable_ids, compute_tags, micro_novelty,
    )
"""
from .config import StreamConfig
from .distance import DistanceWeights, condensed, distance_to_point, pairwise, state_vectors
from .engine import ClusterConfig, ClusterResult, cluster
from .exact import ExactTooLarge, exact_labels, exact_memory_bytes
from .ids import assign_stable_ids
from .novelty import compute_tags, micro_novelty
from .summary import Summary, absorb, cluster_summary, coarsen

__all__ = [
    "DistanceWeights", "state_vectors", "pairwise", "condensed", "distance_to_point",
    "exact_labels", "ExactTooLarge", "exact_memory_bytes",
    "ClusterConfig", "ClusterResult", "cluster",
    "StreamConfig", "Summary", "absorb", "cluster_summary", "coarsen",
    "assign_stable_ids", "compute_tags", "micro_novelty",
]
