-- name: labels_from_windows
-- grain: one row per trajectory-state covered by at least one imported label window
-- inputs: states (state_id, log_id, timestamp_us), windows (log_id, start_us, end_us)
-- parameters: none
-- Used by `curation labels import` for files of log time windows: every state of the log with
-- start_us <= timestamp_us <= end_us is labeled (both ends included).
SELECT DISTINCT
    s.state_id,
    s.log_id,
    s.timestamp_us
FROM states AS s
JOIN windows AS w
    ON s.log_id = w.log_id
   AND s.timestamp_us BETWEEN w.start_us AND w.end_us
ORDER BY s.log_id, s.timestamp_us, s.state_id
