-- name: tagged_states
-- question: every trajectory-state with its cluster and novelty tags
-- grain: one row per trajectory-state
-- inputs: trajectory_states
-- parameters: none
-- Query tags through this view: where the clustering stage keeps them is its own business.
SELECT * FROM trajectory_states
