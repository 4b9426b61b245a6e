-- name: novel_states_by_date_vehicle
-- question: how many not-yet-covered (novel) trajectory-states did each vehicle record each day?
-- grain: one row per (date, vehicle_id)
-- inputs: state_labels (trajectory_states, labels)
-- parameters: none
-- Novelty relative to the labels table as it is now (see state_labels); states without a
-- cluster_id yet are counted apart (unclustered_states).
SELECT
    s.date,
    s.vehicle_id,
    count(*)                                                                AS states,
    count(*) FILTER (WHERE s.is_novel)                                      AS novel_states,
    count(*) FILTER (WHERE s.is_novel AND NOT s.is_singleton)               AS in_novel_clusters,
    count(*) FILTER (WHERE s.is_novel AND s.is_singleton)                   AS novel_singletons,
    count(*) FILTER (WHERE s.labeled)                                       AS labeled_states,
    count(*) FILTER (WHERE s.cluster_id IS NULL)                            AS unclustered_states
FROM state_labels AS s
GROUP BY s.date, s.vehicle_id
ORDER BY s.date, s.vehicle_id
