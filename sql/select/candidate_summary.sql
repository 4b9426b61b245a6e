-- name: candidate_summary
-- grain: one row per kind of cluster (novel_cluster | novel_singleton | familiar) at selection time
-- inputs: clusters (cluster_id, size, n_labeled): per cluster, its selectable states and how many of
--         them are in the labeled pool
-- parameters: getvariable('beta') (depth), getvariable('eps') (rounding tolerance of the floor)
-- capacity: how many states the kind can give in one phase: Σ min(depth cap, unlabeled members).
WITH per_cluster AS (
    SELECT cluster_id, size, n_labeled, size = 1 AS is_singleton
    FROM clusters
), kinds AS (
    SELECT
        *,
        CASE
            WHEN n_labeled > 0 THEN 'familiar'
            WHEN is_singleton THEN 'novel_singleton'
            ELSE 'novel_cluster'
        END                                                                  AS kind,
        greatest(1, floor(getvariable('beta') * size + getvariable('eps')))::BIGINT AS depth_cap
    FROM per_cluster
)
SELECT
    kind,
    count(*)                                            AS clusters,
    sum(size)::BIGINT                                   AS states,
    sum(size - n_labeled)::BIGINT                       AS unlabeled_states,
    sum(least(depth_cap, size - n_labeled))::BIGINT     AS capacity
FROM kinds
GROUP BY kind
ORDER BY kind
