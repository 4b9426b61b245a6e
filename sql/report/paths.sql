-- name: paths
-- grain: one row per drawn vertex of a drive-log path: every getvariable('step')-th keyframe of
--        each log, and its last
-- inputs: states (date, log_id, timestamp_us, x, y)
-- parameters: getvariable('step') (keep one keyframe in step)
SELECT date, log_id, timestamp_us, x, y
FROM (
    SELECT
        date, log_id, timestamp_us, x, y,
        row_number() OVER (PARTITION BY log_id ORDER BY timestamp_us) - 1 AS k,
        count(*) OVER (PARTITION BY log_id)                            AS n
    FROM states
    WHERE x IS NOT NULL AND y IS NOT NULL
)
WHERE k % getvariable('step') = 0 OR k = n - 1
ORDER BY date, log_id, timestamp_us
