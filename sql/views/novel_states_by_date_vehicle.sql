-- name: novel_states_by_date_vehicle
-- question: how many not-yet-covered (novel) trajectory-states did each vehicle record each day?
-- grain: one row per (date, vehicle_id)
-- inputs: trajectory_states, labels (the view needs the labels table: it appears with the first
--         `curation labels` run)
-- parameters: none
-- Novelty is recomputed here against the labels table as it is now (SPEC §5): a clustered state is
-- novel when no member of its cluster is labeled (for a singleton: when it is not labeled itself).
-- States without a cluster_id yet are counted apart (unclustered_states).
WITH labeled AS (
    SELECT DISTINCT state_id FROM labels
), s AS (
    SELECT t.date, t.vehicle_id, t.cluster_id, t.is_singleton, l.state_id IS NOT NULL AS labeled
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
    s.vehicle_id,
    count(*)                                                                AS states,
    count(*) FILTER (WHERE s.cluster_id IS NOT NULL AND NOT c.has_labeled)  AS novel_states,
    count(*) FILTER (WHERE s.cluster_id IS NOT NULL AND NOT c.has_labeled AND NOT s.is_singleton)
                                                                            AS in_novel_clusters,
    count(*) FILTER (WHERE s.cluster_id IS NOT NULL AND NOT c.has_labeled AND s.is_singleton)
                                                                            AS novel_singletons,
    count(*) FILTER (WHERE s.labeled)                                       AS labeled_states,
    count(*) FILTER (WHERE s.cluster_id IS NULL)                            AS unclustered_states
FROM s
LEFT JOIN c USING (cluster_id)
GROUP BY s.date, s.vehicle_id
ORDER BY s.date, s.vehicle_id
