-- name: trajectory_states
-- grain: one row per trajectory-state: (log_id, keyframe) on the 500-ms grid with 6 s of future and
--        2 s of past that span no gap or jump (SPEC §2); rows come out grouped by log, in time
--        order within a log (the window's order; not sorted further, which costs more than the rest)
-- inputs: pose_grid
-- parameters: getvariable('step_us')
-- fut_xy: the 12 positions at +0.5 … +6 s, past_xy: the 4 at -2 … -0.5 s, vehicle frame at the
-- keyframe (x forward, y left, metres), as flat fixed-size arrays [x1, y1, x2, y2, …];
-- curation.states.build reshapes them into (12, 2) and (4, 2) list columns without a copy. v, a, h come from the log's own
-- speed, accel and yaw_rate columns where present, else from finite differences over the previous
-- keyframe (signed along the heading; nuScenes' PredictHelper uses the unsigned norm).
WITH k AS (
    SELECT
        date, log_id, vehicle_id, m, gt, gx, gy, gyaw, gspeed, gaccel, gyaw_rate, gextra,
        lead(m, 12) OVER k AS m_fut,
        lag(m, 4)   OVER k AS m_past,
        sum(brk)    OVER (k ROWS BETWEEN 3 PRECEDING AND 12 FOLLOWING) AS n_brk,
        lag(gyaw, 1) OVER k AS gyaw_m1,
        lead(gx, 1) OVER k AS x1, lead(gy, 1) OVER k AS y1,
        lead(gx, 2) OVER k AS x2, lead(gy, 2) OVER k AS y2,
        lead(gx, 3) OVER k AS x3, lead(gy, 3) OVER k AS y3,
        lead(gx, 4) OVER k AS x4, lead(gy, 4) OVER k AS y4,
        lead(gx, 5) OVER k AS x5, lead(gy, 5) OVER k AS y5,
        lead(gx, 6) OVER k AS x6, lead(gy, 6) OVER k AS y6,
        lead(gx, 7) OVER k AS x7, lead(gy, 7) OVER k AS y7,
        lead(gx, 8) OVER k AS x8, lead(gy, 8) OVER k AS y8,
        lead(gx, 9) OVER k AS x9, lead(gy, 9) OVER k AS y9,
        lead(gx, 10) OVER k AS x10, lead(gy, 10) OVER k AS y10,
        lead(gx, 11) OVER k AS x11, lead(gy, 11) OVER k AS y11,
        lead(gx, 12) OVER k AS x12, lead(gy, 12) OVER k AS y12,
        lag(gx, 1) OVER k AS xm1, lag(gy, 1) OVER k AS ym1,
        lag(gx, 2) OVER k AS xm2, lag(gy, 2) OVER k AS ym2,
        lag(gx, 3) OVER k AS xm3, lag(gy, 3) OVER k AS ym3,
        lag(gx, 4) OVER k AS xm4, lag(gy, 4) OVER k AS ym4
    FROM pose_grid
    WINDOW k AS (PARTITION BY date, log_id ORDER BY m)
), valid AS (
    SELECT
        *,
        cos(gyaw) AS c,
        sin(gyaw) AS s,
        getvariable('step_us') * 1e-6 AS dt
    FROM k
    WHERE m_fut = m + 12 AND m_past = m - 4 AND n_brk = 0
), kin AS (
    SELECT
        *,
        -- finite differences over the previous keyframe (speed signed along the heading)
        sqrt((gx - xm1) ** 2 + (gy - ym1) ** 2) / dt
            * CASE WHEN (gx - xm1) * c + (gy - ym1) * s < 0 THEN -1 ELSE 1 END       AS v_fd,
        sqrt((xm1 - xm2) ** 2 + (ym1 - ym2) ** 2) / dt
            * CASE WHEN (xm1 - xm2) * cos(gyaw_m1) + (ym1 - ym2) * sin(gyaw_m1) < 0 THEN -1 ELSE 1 END
                                                                                     AS v_fd_m1,
        wrap_angle(gyaw - gyaw_m1) / dt                                              AS h_fd
    FROM valid
)
SELECT
    log_id || '@' || CAST(gt AS VARCHAR)                AS state_id,
    date,
    log_id,
    vehicle_id,
    gt                                                  AS timestamp_us,
    gx                                                  AS x,
    gy                                                  AS y,
    atan2(s, c)                                         AS yaw,
    coalesce(gspeed, v_fd)                              AS v,
    coalesce(gaccel, (v_fd - v_fd_m1) / dt)             AS a,
    coalesce(gyaw_rate, h_fd)                           AS h,
    CASE
        WHEN gspeed IS NOT NULL AND gaccel IS NOT NULL AND gyaw_rate IS NOT NULL THEN 'log'
        WHEN gspeed IS NULL AND gaccel IS NULL AND gyaw_rate IS NULL THEN 'derived'
        ELSE 'mixed'
    END                                                 AS kinematics_source,
    -- fut_xy: x1, y1, …, x12, y12 (forward, left) at +0.5 … +6 s
    [
        c * (x1 - gx) + s * (y1 - gy),
        c * (y1 - gy) - s * (x1 - gx),
        c * (x2 - gx) + s * (y2 - gy),
        c * (y2 - gy) - s * (x2 - gx),
        c * (x3 - gx) + s * (y3 - gy),
        c * (y3 - gy) - s * (x3 - gx),
        c * (x4 - gx) + s * (y4 - gy),
        c * (y4 - gy) - s * (x4 - gx),
        c * (x5 - gx) + s * (y5 - gy),
        c * (y5 - gy) - s * (x5 - gx),
        c * (x6 - gx) + s * (y6 - gy),
        c * (y6 - gy) - s * (x6 - gx),
        c * (x7 - gx) + s * (y7 - gy),
        c * (y7 - gy) - s * (x7 - gx),
        c * (x8 - gx) + s * (y8 - gy),
        c * (y8 - gy) - s * (x8 - gx),
        c * (x9 - gx) + s * (y9 - gy),
        c * (y9 - gy) - s * (x9 - gx),
        c * (x10 - gx) + s * (y10 - gy),
        c * (y10 - gy) - s * (x10 - gx),
        c * (x11 - gx) + s * (y11 - gy),
        c * (y11 - gy) - s * (x11 - gx),
        c * (x12 - gx) + s * (y12 - gy),
        c * (y12 - gy) - s * (x12 - gx)
    ]::DOUBLE[24]                                      AS fut_xy,
    -- past_xy: x1, y1, …, x4, y4 at -2 … -0.5 s
    [
        c * (xm4 - gx) + s * (ym4 - gy),
        c * (ym4 - gy) - s * (xm4 - gx),
        c * (xm3 - gx) + s * (ym3 - gy),
        c * (ym3 - gy) - s * (xm3 - gx),
        c * (xm2 - gx) + s * (ym2 - gy),
        c * (ym2 - gy) - s * (xm2 - gx),
        c * (xm1 - gx) + s * (ym1 - gy),
        c * (ym1 - gy) - s * (xm1 - gx)
    ]::DOUBLE[8]                                       AS past_xy,
    -- extra columns as JSON, NULL-valued keys dropped (a merge patch removes them), so a state's
    -- extra does not depend on which other files share the run
    nullif(json_merge_patch('{}', to_json(gextra))::VARCHAR, '{}')  AS extra
FROM kin
