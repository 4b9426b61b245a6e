-- name: pose_buckets
-- grain: one row per (date, log_id, b) where b = timestamp_us // grid step (500 ms) holds a good row
-- inputs: clean_rows
-- parameters: getvariable('step_us')
-- No sort of the raw rows: each bucket keeps its first (f) and last (l_*) sample and a
-- least-squares line of position over time, whose residual reveals a position jump inside the
-- bucket. Timestamps are unique within a log here (clean_rows), so arg_min/arg_max are exact.
WITH r AS (
    SELECT *, (ts % getvariable('step_us')) * 1e-6 AS t_s
    FROM clean_rows
)
SELECT
    date,
    log_id,
    ts // getvariable('step_us') AS b,
    count(*)                   AS n,
    min(ts)                    AS f_ts,
    max(ts)                    AS l_ts,
    -- first sample of the bucket, with the extra columns
    arg_min(struct_pack(x, y, yaw, speed, accel, yaw_rate, vehicle_id, extra), ts) AS f,
    -- last sample (plain columns: arg_max replaces its value on nearly every row of a
    -- time-ordered file, which is cheap only for fixed-size values; arg_max_null keeps the last
    -- sample's NULL, where arg_max would take an earlier sample's value)
    arg_max(x, ts)             AS l_x,
    arg_max(y, ts)             AS l_y,
    arg_max(yaw, ts)           AS l_yaw,
    arg_max_null(speed, ts)    AS l_speed,
    arg_max_null(accel, ts)    AS l_accel,
    arg_max_null(yaw_rate, ts) AS l_yaw_rate,
    -- sums for a least-squares line of position over time inside the bucket (t in seconds from
    -- the bucket start; plain sums are exact enough: see pose_intervals.sql)
    sum(t_s)                   AS s_t,
    sum(t_s * t_s)             AS s_tt,
    sum(x)                     AS s_x,
    sum(y)                     AS s_y,
    sum(x * t_s)               AS s_xt,
    sum(y * t_s)               AS s_yt,
    sum(x * x)                 AS s_xx,
    sum(y * y)                 AS s_yy,
    sum(n_bad_optional)        AS n_bad_optional
FROM r
GROUP BY date, log_id, b
