-- name: nights
-- grain: one row per drive-log date
-- inputs: states (state_id, date, cluster_id, is_singleton, is_novel, novelty, labeled)
-- parameters: none
-- What each night brought, with the novelty tags as they are now (relative to today's labels):
-- states in familiar clusters, in novel clusters and as novel singletons; the clusters whose first
-- member is from that date (new behaviour, which does not depend on labels) and their states.
WITH first_seen AS (
    SELECT cluster_id, min(date) AS first_date
    FROM states
    WHERE cluster_id IS NOT NULL
    GROUP BY cluster_id
)
SELECT
    s.date,
    count(*)                                                                   AS states,
    count(*) FILTER (WHERE s.cluster_id IS NULL)                               AS unclustered,
    count(*) FILTER (WHERE s.is_novel IS NOT NULL AND NOT s.is_novel)          AS familiar_states,
    count(*) FILTER (WHERE s.is_novel AND NOT s.is_singleton)                  AS novel_cluster_states,
    count(*) FILTER (WHERE s.is_novel AND s.is_singleton)                      AS novel_singleton_states,
    count(*) FILTER (WHERE s.labeled)                                          AS labeled_states,
    count(DISTINCT s.cluster_id)                                               AS clusters,
    count(DISTINCT s.cluster_id) FILTER (WHERE f.first_date = s.date)          AS new_clusters,
    count(*) FILTER (WHERE f.first_date = s.date)                              AS new_cluster_states,
    avg(s.novelty)                                                             AS mean_novelty,
    avg(s.novelty) FILTER (WHERE s.novelty > 0)                                AS mean_novelty_of_novel
FROM states AS s
LEFT JOIN first_seen AS f USING (cluster_id)
GROUP BY s.date
ORDER BY s.date
