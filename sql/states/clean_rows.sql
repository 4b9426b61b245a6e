-- name: clean_rows
-- grain: one row per good raw row (no duplicates: every log here was checked to have strictly
--        increasing timestamps in file order, see curation.states.discover)
-- inputs: typed_rows
SELECT date, log_id, ts, x, y, yaw, vehicle_id, speed, accel, yaw_rate, extra, n_bad_optional
FROM typed_rows
WHERE ok
