-- name: labeled_coverage
-- question: which part of the behaviour space do the labels cover — small clusters and singletons
--           (the rare behaviour) or the big, common ones?
-- grain: one row per cluster size bucket (1, 2-4, 5-19, 20-99, 100+)
-- inputs: state_labels (trajectory_states, labels)
-- parameters: none
-- cluster_share: clusters with at least one labeled member / clusters; state_share: labeled
-- states / states. Sizes are counted over trajectory_states (labeled and unlabeled members).
WITH c AS (
    SELECT cluster_id, count(*) AS size, count(*) FILTER (WHERE labeled) AS n_labeled
    FROM state_labels
    WHERE cluster_id IS NOT NULL
    GROUP BY cluster_id
), b AS (
    SELECT
        *,
        CASE WHEN size = 1 THEN 1 WHEN size < 5 THEN 2 WHEN size < 20 THEN 5 WHEN size < 100 THEN 20
             ELSE 100 END AS bucket_min
    FROM c
)
SELECT
    CASE bucket_min WHEN 1 THEN '1' WHEN 2 THEN '2-4' WHEN 5 THEN '5-19' WHEN 20 THEN '20-99'
         ELSE '100+' END                                        AS size_bucket,
    bucket_min,
    count(*)                                                    AS clusters,
    count(*) FILTER (WHERE n_labeled > 0)                       AS clusters_labeled,
    count(*) FILTER (WHERE n_labeled > 0)::DOUBLE / count(*)    AS cluster_share,
    sum(size)::BIGINT                                           AS states,
    sum(n_labeled)::BIGINT                                      AS states_labeled,
    sum(n_labeled)::DOUBLE / sum(size)                          AS state_share
FROM b
GROUP BY bucket_min
ORDER BY bucket_min
