-- name: quarantine_examples
-- grain: up to getvariable('examples') rows per (stage, reason) of the quarantine table
-- inputs: quarantine
-- parameters: getvariable('examples') (rows kept per reason)
-- The examples are the first records by date, file, log and time, so a rerun shows the same ones.
SELECT stage, reason, date, source_file, log_id, timestamp_us, detail, rows
FROM (
    SELECT
        *,
        row_number() OVER (PARTITION BY stage, reason
                           ORDER BY date NULLS LAST, source_file, log_id, timestamp_us, detail) AS k
    FROM quarantine
)
WHERE k <= getvariable('examples')
ORDER BY stage, reason, k
