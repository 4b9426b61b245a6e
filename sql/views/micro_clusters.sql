-- name: micro_clusters
-- question: the clustering summary: one row per micro-cluster, with its novelty
-- grain: one row per micro-cluster
-- inputs: micro_cluster_versions, micro_novelty
-- parameters: none
-- The summary is stored as versions of its rows (a night appends the micro-clusters it changed;
-- a compaction rewrites one row each): a micro-cluster's row is its version of the highest
-- revision. Novelty, which moves on most rows every night, is kept apart and joined here.
SELECT
    v.micro_id, v.cluster_id, v.weight, v.linear, v.square, v.radius_max, v.n_labeled, v.n_test,
    n.novelty, v.typicality, v.representative_state_id, v.first_date, v.last_date, v.created_run,
    v.updated_run
FROM micro_cluster_versions AS v
LEFT JOIN micro_novelty AS n USING (micro_id)
QUALIFY row_number() OVER (PARTITION BY v.micro_id ORDER BY v.revision DESC) = 1
