-- name: state_labels
-- question: which states are labeled, and which are novel relative to the labels as they are now?
-- grain: one row per trajectory-state
-- inputs: tagged_states, labels
-- parameters: none
-- The other analyst views build on this one, so the SPEC §5 rule lives in one place: a clustered
-- state is novel when no member of its cluster is labeled (for a singleton: when it is not labeled
-- itself). States without a cluster_id yet have cluster_has_labeled and is_novel NULL.
WITH labeled AS (
    SELECT DISTINCT state_id FROM labels
), s AS (
    SELECT
        t.state_id, t.date, t.vehicle_id, t.cluster_id, t.is_singleton, t.novelty,
        l.state_id IS NOT NULL AS labeled
    FROM tagged_states AS t
    LEFT JOIN labeled AS l USING (state_id)
)
SELECT
    *,
    CASE WHEN cluster_id IS NOT NULL THEN bool_or(labeled) OVER (PARTITION BY cluster_id) END AS cluster_has_labeled,
    CASE WHEN cluster_id IS NOT NULL THEN NOT bool_or(labeled) OVER (PARTITION BY cluster_id) END AS is_novel
FROM s
