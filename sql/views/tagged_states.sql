-- name: tagged_states
-- question: every trajectory-state with its current cluster and novelty tags
-- grain: one row per trajectory-state
-- inputs: trajectory_states, assignments, micro_clusters, micro_novelty, clusters
-- parameters: none
-- Tags are not stored on the states: each state has a micro-cluster (assignments), each
-- micro-cluster a cluster, novelty and typicality (micro_clusters; novelty and the run that
-- computed it: micro_novelty), each cluster its size and
-- labeled members (clusters). States not clustered yet have NULL tags. is_novel follows SPEC §5:
-- the state's cluster (for a singleton, the state itself) has no labeled member.
SELECT
    s.*,
    c.cluster_id,
    c.size AS cluster_size,
    c.size = 1 AS is_singleton,
    c.n_labeled = 0 AS is_novel,
    m.novelty,
    m.typicality,
    a.micro_id,
    c.exact AS cluster_exact,
    n.run_id AS tag_run_id
FROM trajectory_states AS s
LEFT JOIN assignments AS a USING (state_id)
LEFT JOIN micro_clusters AS m ON m.micro_id = a.micro_id
LEFT JOIN micro_novelty AS n ON n.micro_id = a.micro_id
LEFT JOIN clusters AS c ON c.cluster_id = m.cluster_id AND c.active
