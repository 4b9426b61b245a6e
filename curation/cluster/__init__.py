"""Trajectory-state clustering: exact UPGMA reference and a scalable engine.

Public API::

    from curation.cluster import (DistanceWeights, state_vectors, pairwise, condensed,
                                  exact_labels, ClusterConfig, ClusterResult, cluster,
                                  ClusterState, cluster_incremental, assign_stable_ids)
"""
from .distance import DistanceWeights, state_vectors, pairwise, condensed, distance_to_point
from .exact import exact_labels, ExactTooLarge, exact_memory_bytes
from .engine import ClusterConfig, ClusterResult, cluster
from .incremental import ClusterState, cluster_incremental, assign_stable_ids

__all__ = [
    "DistanceWeights", "state_vectors", "pairwise", "condensed", "distance_to_point",
    "exact_labels", "ExactTooLarge", "exact_memory_bytes",
    "ClusterConfig", "ClusterResult", "cluster",
    "ClusterState", "cluster_incremental", "assign_stable_ids",
]
