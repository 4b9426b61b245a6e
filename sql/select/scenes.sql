-- name: scenes
-- grain: one row per scene segment: a maximal run of overlapping or touching annotation windows of
--        one log (gaps and islands), with what the annotation and extraction jobs need
-- inputs: manifest (rank, state_id, log_id, vehicle_id, timestamp_us, reason, cluster_id,
--         window_start_us, window_end_us), one row per selected state of one selection run
-- parameters: none
-- A window starts a new island when it begins after the furthest end seen so far in its log;
-- a window starting exactly where the previous ones end (touching) is merged.
-- reason / cluster_id: those of the scene's first pick (lowest rank); reasons / cluster_ids: every
-- distinct one in the scene, in pick order.
WITH ordered AS (
    SELECT
        *,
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
), firsts AS (
    SELECT
        *,
        row_number() OVER (PARTITION BY log_id, island, reason ORDER BY rank)     AS reason_k,
        row_number() OVER (PARTITION BY log_id, island, cluster_id ORDER BY rank) AS cluster_k
    FROM islands
)
SELECT
    log_id,
    any_value(vehicle_id)                                                  AS vehicle_id,
    min(window_start_us)                                                   AS start_us,
    max(window_end_us)                                                     AS end_us,
    (max(window_end_us) - min(window_start_us)) / 1e6                      AS seconds,
    count(*)                                                               AS states,
    arg_min(reason, rank)                                                  AS reason,
    arg_min(cluster_id, rank)                                              AS cluster_id,
    list(reason ORDER BY rank) FILTER (WHERE reason_k = 1)                 AS reasons,
    list(cluster_id ORDER BY rank) FILTER (WHERE cluster_k = 1)            AS cluster_ids,
    list(state_id ORDER BY timestamp_us, state_id)                         AS state_ids,
    min(rank)                                                              AS first_rank
FROM firsts
GROUP BY log_id, island
ORDER BY log_id, start_us
