-- name: segments
-- grain: one row per scene segment: a maximal run of overlapping or touching annotation windows of
--        one log (gaps and islands)
-- inputs: manifest (log_id, state_id, window_start_us, window_end_us), one row per selected state
-- parameters: none
-- A window starts a new island when it begins after the furthest end seen so far in its log;
-- a window starting exactly where the previous ones end (touching) is merged.
WITH ordered AS (
    SELECT
        log_id,
        state_id,
        window_start_us,
        window_end_us,
        max(window_end_us) OVER (
            PARTITION BY log_id ORDER BY window_start_us, window_end_us, state_id
            ROWS BETWEEN UNBOUNDED PRECEDING AND 1 PRECEDING
        ) AS reach_us
    FROM manifest
), islands AS (
    SELECT
        *,
        sum(CASE WHEN reach_us IS NULL OR window_start_us > reach_us THEN 1 ELSE 0 END) OVER (
            PARTITION BY log_id ORDER BY window_start_us, window_end_us, state_id
            ROWS UNBOUNDED PRECEDING
        ) AS island
    FROM ordered
)
SELECT
    log_id,
    min(window_start_us)                                   AS start_us,
    max(window_end_us)                                     AS end_us,
    (max(window_end_us) - min(window_start_us)) / 1e6      AS seconds,
    count(*)                                               AS states
FROM islands
GROUP BY log_id, island
ORDER BY log_id, start_us
