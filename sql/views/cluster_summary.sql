-- name: cluster_summary
-- question: what does each cluster look like — how big, how much of it is labeled, which state
--           represents it, and when was it first and last seen?
-- grain: one row per active cluster
-- inputs: clusters, state_labels (trajectory_states, labels)
-- parameters: none
WITH members AS (
    SELECT
        cluster_id,
        count(*)                                   AS states,
        count(*) FILTER (WHERE labeled)            AS n_labeled,
        min(date)                                  AS first_date,
        max(date)                                  AS last_date
    FROM state_labels
    WHERE cluster_id IS NOT NULL
    GROUP BY cluster_id
)
SELECT
    c.cluster_id,
    c.size,
    c.is_singleton,
    coalesce(m.n_labeled, 0)                                        AS n_labeled,
    coalesce(m.n_labeled, 0)::DOUBLE / c.size                       AS labeled_share,
    coalesce(m.n_labeled, 0) = 0                                    AS is_novel,
    c.representative_state_id,
    c.mean_radius,
    coalesce(m.first_date, c.first_date)                            AS first_date,
    coalesce(m.last_date, c.last_date)                              AS last_date,
    c.first_seen_at,
    c.last_seen_at
FROM clusters AS c
LEFT JOIN members AS m USING (cluster_id)
WHERE c.active
ORDER BY c.cluster_id
