-- name: quarantine
-- grain: one row per (stage, reason) of the quarantine table
-- inputs: quarantine
-- parameters: none
-- records: quarantine rows; rows: the raw drive-log rows they stand for.
SELECT
    stage,
    reason,
    count(*)                          AS records,
    sum(rows)::BIGINT                 AS rows,
    count(DISTINCT log_id)            AS logs,
    count(DISTINCT source_file)       AS files,
    min(date)                         AS first_date,
    max(date)                         AS last_date,
    count(DISTINCT run_id)            AS runs
FROM quarantine
GROUP BY stage, reason
ORDER BY rows DESC, stage, reason
