-- name: drawn_states
-- question: the trajectory-state rows of the states a selection may pick from
-- grain: one row per row of trajectory_states whose state_id is in `members`
-- inputs: the trajectory_states table's data files of the members' dates (getvariable('files'));
--         `members` (state_id)
-- parameters: getvariable('files')
SELECT s.state_id, s.log_id, s.timestamp_us, s.vehicle_id
FROM read_parquet(getvariable('files'), hive_partitioning = false) AS s
WHERE s.state_id IN (SELECT state_id FROM members)
