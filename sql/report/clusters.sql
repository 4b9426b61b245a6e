-- name: clusters
-- grain: one row per cluster of the lake (singletons included)
-- inputs: states (state_id, date, cluster_id, is_singleton, is_novel, novelty, labeled): every
--         clustered state with its tags and whether it is in the labeled pool;
--         picked (state_id, reason): the states of the report's selection run
-- parameters: none
-- novelty: the largest novelty tag of the members (NULL before anything is labeled; 0 when familiar)
SELECT
    s.cluster_id,
    count(*)                                                   AS size,
    count(*) FILTER (WHERE s.labeled)                          AS n_labeled,
    count(*) FILTER (WHERE s.labeled)::DOUBLE / count(*)       AS labeled_share,
    bool_or(s.is_singleton)                                    AS is_singleton,
    bool_or(s.is_novel)                                        AS is_novel,
    max(s.novelty)                                             AS novelty,
    min(s.date)                                                AS first_date,
    max(s.date)                                                AS last_date,
    count(DISTINCT s.date)                                     AS dates,
    count(p.state_id)                                          AS n_selected
FROM states AS s
LEFT JOIN picked AS p USING (state_id)
WHERE s.cluster_id IS NOT NULL
GROUP BY s.cluster_id
ORDER BY s.cluster_id
