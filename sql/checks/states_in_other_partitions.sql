-- name: states_in_other_partitions
-- grain: one row per newly built state whose state_id also exists under an earlier date partition
--        (e.g. a partition copied under a second date); the earliest date keeps the state
-- inputs: new_states (this run's states), existing_states (state_id, date: the table's states
--         outside this run's dates, plus this run's states)
SELECT DISTINCT ON (n.state_id)
    n.date,
    NULL::VARCHAR                                       AS source_file,
    n.log_id,
    n.timestamp_us,
    'state_in_other_partition'                          AS reason,
    'already built from date=' || CAST(e.date AS VARCHAR) AS detail
FROM new_states n
JOIN existing_states e ON n.state_id = e.state_id AND e.date < n.date
ORDER BY n.state_id, e.date
