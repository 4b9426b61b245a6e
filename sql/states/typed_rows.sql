-- name: typed_rows
-- grain: one row per raw drive-log row of the consumed files
-- inputs: drive_rows (the consumed Parquet files, one view, registered by curation.states.build;
--         file_rank: the rank of the file's path among them; file_index: its position in the
--         list read; vehicle_id_file: the files' own vehicle_id column, NULL where absent)
-- parameters: getvariable('ts_min_us'), getvariable('ts_max_us')  (plausible timestamp range, µs);
--             getvariable('xy_max_m'), getvariable('yaw_max_rad')  (plausible pose);
--             getvariable('speed_max_mps'), getvariable('accel_max_mps2'), getvariable('yaw_rate_max_rps')
--             (plausible optional values: beyond them a value is NULL and counted in n_bad_optional)
-- Casts every contract column to its type (a value that does not cast becomes NULL) and names
-- the first reason a row cannot be used; reason IS NULL marks a good row.
WITH cast_rows AS (
    SELECT
        TRY_CAST(date AS DATE)                    AS date,
        TRY_CAST(log_id AS VARCHAR)               AS log_id,
        TRY_CAST(timestamp_us AS BIGINT)          AS ts,
        TRY_CAST(x AS DOUBLE)                     AS x,
        TRY_CAST(y AS DOUBLE)                     AS y,
        TRY_CAST(yaw AS DOUBLE)                   AS yaw,
        TRY_CAST(vehicle_id AS VARCHAR)           AS vehicle_id,
        TRY_CAST(speed AS DOUBLE)                 AS speed_raw,
        TRY_CAST(accel AS DOUBLE)                 AS accel_raw,
        TRY_CAST(yaw_rate AS DOUBLE)              AS yaw_rate_raw,
        extra,
        filename,
        file_rank,
        file_row_number,
        file_index,
        vehicle_id_file
    FROM drive_rows
)
SELECT
    date, log_id, ts, x, y, yaw, vehicle_id,
    CASE WHEN speed_ok    THEN speed_raw    END AS speed,
    CASE WHEN accel_ok    THEN accel_raw    END AS accel,
    CASE WHEN yaw_rate_ok THEN yaw_rate_raw END AS yaw_rate,
    (speed_raw IS NOT NULL AND NOT speed_ok)::INT
      + (accel_raw IS NOT NULL AND NOT accel_ok)::INT
      + (yaw_rate_raw IS NOT NULL AND NOT yaw_rate_ok)::INT         AS n_bad_optional,
    extra, filename, file_rank, file_row_number, file_index, vehicle_id_file,
    -- the row is usable (exactly: reason IS NULL), cheap to evaluate for the order check
    coalesce(log_id <> '' AND ts >= getvariable('ts_min_us') AND ts < getvariable('ts_max_us')
             AND isfinite(x) AND isfinite(y) AND isfinite(yaw)
             AND abs(x) <= getvariable('xy_max_m') AND abs(y) <= getvariable('xy_max_m')
             AND abs(yaw) <= getvariable('yaw_max_rad'), false)
                                                                    AS ok,
    CASE
        WHEN log_id IS NULL OR log_id = ''                          THEN 'missing_log_id'
        WHEN ts IS NULL                                             THEN 'missing_timestamp'
        WHEN ts < getvariable('ts_min_us') OR ts >= getvariable('ts_max_us')
                                                                    THEN 'timestamp_out_of_range'
        WHEN x IS NULL OR y IS NULL OR yaw IS NULL                  THEN 'missing_pose'
        WHEN NOT (isfinite(x) AND isfinite(y) AND isfinite(yaw))    THEN 'non_finite_pose'
        WHEN abs(x) > getvariable('xy_max_m') OR abs(y) > getvariable('xy_max_m')
             OR abs(yaw) > getvariable('yaw_max_rad')               THEN 'pose_out_of_range'
    END AS reason
FROM (
    -- an optional value is used when it is finite and plausible (a float32-max sentinel is not):
    -- else it is NULL (the state falls back to finite differences) and counted
    SELECT *,
        coalesce(isfinite(speed_raw) AND abs(speed_raw) <= getvariable('speed_max_mps'), false)       AS speed_ok,
        coalesce(isfinite(accel_raw) AND abs(accel_raw) <= getvariable('accel_max_mps2'), false)      AS accel_ok,
        coalesce(isfinite(yaw_rate_raw) AND abs(yaw_rate_raw) <= getvariable('yaw_rate_max_rps'), false)
                                                                                                      AS yaw_rate_ok
    FROM cast_rows
)
