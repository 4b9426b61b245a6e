-- name: state_extra
-- grain: one row per trajectory-state, in the order of the input
-- inputs: state_extra_rows (gextra: the extra columns of each state's first sample at or after the
--         keyframe, registered by curation.states.build)
-- The same text as the extra column of trajectory_states.sql: JSON with NULL-valued keys dropped
-- (a merge patch removes them), so a state's extra does not depend on which other files share
-- the run.
SELECT nullif(json_merge_patch('{}', to_json(gextra))::VARCHAR, '{}') AS extra
FROM state_extra_rows
