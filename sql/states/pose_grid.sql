-- name: pose_grid
-- grain: one row per (date, log_id, m): the pose at grid time G = m·step (500 ms), interpolated
--        between the two samples around G (linear position, shortest-arc yaw); never extrapolated
-- inputs: pose_intervals
-- parameters: getvariable('step_us')
-- brk = 1 when the stretch of log from grid point m-1 to m cannot be trusted (a gap, a jump, or
-- m-1 missing); a trajectory-state may not span such an edge.
WITH g AS (
    SELECT
        *,
        unnest(CASE
            WHEN interval_ok THEN range(pb + 1, b + 1)
            WHEN f_ts = b * getvariable('step_us') THEN [b]
            ELSE []::BIGINT[]
        END) AS m
    FROM pose_intervals
), wt AS (
    SELECT
        *,
        m * getvariable('step_us') AS gt,
        CASE WHEN interval_ok THEN (gt - p_ts)::DOUBLE / (f_ts - p_ts) ELSE 1.0 END AS w
    FROM g
)
SELECT
    date,
    log_id,
    vehicle_id,
    m,
    gt,
    CASE WHEN w = 1.0 THEN f.x ELSE p_x + w * (f.x - p_x) END                           AS gx,
    CASE WHEN w = 1.0 THEN f.y ELSE p_y + w * (f.y - p_y) END                           AS gy,
    CASE WHEN w = 1.0 THEN f.yaw ELSE p_yaw + w * wrap_angle(f.yaw - p_yaw) END         AS gyaw,
    CASE WHEN w = 1.0 THEN f.speed ELSE p_speed + w * (f.speed - p_speed) END           AS gspeed,
    CASE WHEN w = 1.0 THEN f.accel ELSE p_accel + w * (f.accel - p_accel) END           AS gaccel,
    CASE WHEN w = 1.0 THEN f.yaw_rate ELSE p_yaw_rate + w * (f.yaw_rate - p_yaw_rate) END AS gyaw_rate,
    -- extra columns of the first sample at or after G (at most max_gap_s later)
    f.extra                                                                               AS gextra,
    CASE
        WHEN NOT interval_ok THEN 1
        WHEN m = pb + 1 AND prev_inner_jump THEN 1
        ELSE 0
    END                                                                                   AS brk
FROM wt
