-- name: novelty_over_time
-- question: is the fleet still finding new driving behaviour, day by day?
-- grain: one row per drive-log date
-- inputs: trajectory_states, labels (needs the labels table; see novel_states_by_date_vehicle)
-- parameters: none
-- novel_share: novel states / clustered states, novelty relative to the labels table now (SPEC §5);
-- mean_novelty: mean of the continuous `novelty` tag (NULL until the tagging stage has run).
WITH labeled AS (
    SELECT DISTINCT state_id FROM labels
), s AS (
    SELECT t.date, t.cluster_id, t.novelty, l.state_id IS NOT NULL AS labeled
    FROM trajectory_states AS t
    LEFT JOIN labeled AS l USING (state_id)
), c AS (
    SELECT cluster_id, bool_or(labeled) AS has_labeled
    FROM s
    WHERE cluster_id IS NOT NULL
    GROUP BY cluster_id
)
SELECT
    s.date,
    count(*)                                                                AS states,
    count(*) FILTER (WHERE s.cluster_id IS NOT NULL AND NOT c.has_labeled)  AS novel_states,
    count(*) FILTER (WHERE s.cluster_id IS NOT NULL AND NOT c.has_labeled)::DOUBLE
        / nullif(count(*) FILTER (WHERE s.cluster_id IS NOT NULL), 0)       AS novel_share,
    avg(s.novelty)                                                          AS mean_novelty
FROM s
LEFT JOIN c USING (cluster_id)
GROUP BY s.date
ORDER BY s.date
