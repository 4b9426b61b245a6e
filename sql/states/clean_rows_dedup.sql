-- name: clean_rows (with de-duplication)
-- grain: one row per (date, log_id, timestamp) among good raw rows
-- inputs: typed_rows, dirty_logs (hash(log_id) of logs whose timestamps are not strictly
--         increasing in file order; registered by curation.states.build)
-- Logs not in dirty_logs pass straight through; dirty logs keep the first row of each timestamp
-- (file name, then row number in the file); the others are returned by
-- checks/duplicate_timestamps.sql and quarantined.
SELECT date, log_id, ts, x, y, yaw, vehicle_id, speed, accel, yaw_rate, extra, n_bad_optional
FROM typed_rows
WHERE ok AND hash(log_id) NOT IN (SELECT h FROM dirty_logs)
UNION ALL
SELECT date, log_id, ts, x, y, yaw, vehicle_id, speed, accel, yaw_rate, extra, n_bad_optional
FROM typed_rows
WHERE ok AND hash(log_id) IN (SELECT h FROM dirty_logs)
QUALIFY row_number() OVER (PARTITION BY date, log_id, ts ORDER BY filename, file_row_number) = 1
