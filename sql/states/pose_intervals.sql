-- name: pose_intervals
-- grain: one row per pose bucket (date, log_id, b), joined to the bucket before it in the same log
-- inputs: pose_buckets
-- parameters: getvariable('max_gap_us'), getvariable('jump_m'), getvariable('max_speed_mps')
-- The interval between the previous bucket's last sample (p_*) and this bucket's first sample (f)
-- is the only stretch of log that 500-ms grid points can fall into (grid time m·step lies in
-- bucket m). It is usable when it is no longer than the gap tolerance and the pose does not jump
-- across it.
WITH co AS (
    -- centred co-moments of the bucket's samples (t in s, positions in m)
    SELECT
        *,
        s_tt - s_t * s_t / n AS c_tt,
        s_xt - s_x * s_t / n AS c_xt,
        s_yt - s_y * s_t / n AS c_yt,
        s_xx - s_x * s_x / n AS c_xx,
        s_yy - s_y * s_y / n AS c_yy
    FROM pose_buckets
), fit AS (
    -- velocity of the line fit (m/s; NULL for a single sample) and its residual sum of squares (m²).
    -- Rounding: with map coordinates up to 1e7 m the co-moments carry absolute errors below 0.1 m²,
    -- far under the jump threshold n·(jump_m/4)².
    SELECT
        *,
        CASE WHEN c_tt > 1e-12 THEN c_xt / c_tt END                   AS vx,
        CASE WHEN c_tt > 1e-12 THEN c_yt / c_tt END                   AS vy,
        CASE WHEN c_tt > 1e-12 THEN greatest(c_xx - c_xt * c_xt / c_tt, 0) + greatest(c_yy - c_yt * c_yt / c_tt, 0)
             ELSE 0 END                                               AS rss
    FROM co
), w AS (
    SELECT
        *,
        lag(b)          OVER s AS pb,
        lag(l_ts)       OVER s AS p_ts,
        lag(l_x)        OVER s AS p_x,
        lag(l_y)        OVER s AS p_y,
        lag(l_yaw)      OVER s AS p_yaw,
        lag(l_speed)    OVER s AS p_speed,
        lag(l_accel)    OVER s AS p_accel,
        lag(l_yaw_rate) OVER s AS p_yaw_rate,
        lag(vx)         OVER s AS pvx,
        lag(vy)         OVER s AS pvy,
        lag(rss)        OVER s AS prss,
        lag(n)          OVER s AS pn
    FROM fit
    WINDOW s AS (PARTITION BY date, log_id ORDER BY b)
)
SELECT
    date, log_id, f.vehicle_id AS vehicle_id, b, n, pb, f_ts, l_ts, p_ts, f, p_x, p_y, p_yaw, p_speed, p_accel, p_yaw_rate,
    rss, n_bad_optional,
    f_ts - p_ts                                                    AS gap_us,
    -- a jump inside this bucket: RMS residual of its line fit above a quarter of the jump
    -- tolerance (a step of J between two halves of a bucket leaves an RMS residual of J/4)
    sqrt(rss / n) > getvariable('jump_m') / 4                     AS inner_jump,
    coalesce(sqrt(prss / pn) > getvariable('jump_m') / 4, false)  AS prev_inner_jump,
    -- a jump between the buckets: the first sample here against the previous bucket's motion
    CASE
        WHEN p_ts IS NULL THEN false
        -- the previous bucket's line is only trusted when that bucket holds no jump itself
        WHEN pvx IS NOT NULL AND NOT coalesce(sqrt(prss / pn) > getvariable('jump_m') / 4, false) THEN
            sqrt((f.x - p_x - pvx * (gap_us * 1e-6)) ** 2 + (f.y - p_y - pvy * (gap_us * 1e-6)) ** 2)
                > getvariable('jump_m') + 5.0 * (gap_us * 1e-6) ** 2
        ELSE
            sqrt((f.x - p_x) ** 2 + (f.y - p_y) ** 2)
                > getvariable('jump_m') + getvariable('max_speed_mps') * (gap_us * 1e-6)
    END                                                            AS boundary_jump,
    p_ts IS NOT NULL AND gap_us <= getvariable('max_gap_us') AND NOT boundary_jump AS interval_ok
FROM w
