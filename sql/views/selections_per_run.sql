-- name: selections_per_run
-- question: what did each selection run pick, and with which parameters?
-- grain: one row per selection run
-- inputs: selections (needs the selections table: it appears with the first `curation select`)
-- parameters: none
SELECT
    run_id,
    min(selected_at)                                       AS selected_at,
    any_value(alpha)                                       AS alpha,
    any_value(beta)                                        AS beta,
    any_value(budget)                                      AS budget,
    any_value(seed)                                        AS seed,
    count(*)                                               AS selected,
    count(*) FILTER (WHERE reason = 'novel_cluster')       AS novel_cluster,
    count(*) FILTER (WHERE reason = 'novel_singleton')     AS novel_singleton,
    count(*) FILTER (WHERE reason = 'familiar')            AS familiar,
    count(*) FILTER (WHERE reason = 'random_fill')         AS random_fill,
    count(DISTINCT cluster_id)                             AS clusters
FROM selections
GROUP BY run_id
ORDER BY selected_at, run_id
