-- name: cluster_sizes_by_date
-- grain: one row per (cluster, drive-log date) for the clusters the report's browser shows
-- inputs: states (state_id, date, cluster_id), shown (cluster_id)
-- parameters: none
-- size: members from that date; cumulative: members from that date and before (the size the
-- cluster had once that night's states were in).
SELECT
    cluster_id,
    date,
    count(*)                                                                   AS size,
    sum(count(*)) OVER (PARTITION BY cluster_id ORDER BY date)::BIGINT         AS cumulative
FROM states
WHERE cluster_id IN (SELECT cluster_id FROM shown)
GROUP BY cluster_id, date
ORDER BY cluster_id, date
