-- name: pose_rows
-- grain: one row per raw drive-log row of the consumed files (typed_rows), in scan order
-- inputs: typed_rows
-- The one pass over the raw rows of the default state builder: curation.states.build fetches these
-- fixed-width columns into numpy for the order check and the bucket / grid / keyframe passes of
-- curation/states/_kernels.py (which compute what pose_buckets.sql … trajectory_states.sql
-- compute; see docs/decisions/0002-state-building.md). NULL is spelled NaN (or 0 for the
-- timestamp): no good row holds a NaN, since typed_rows turns non-finite optional values into NULL
-- and marks rows without a finite pose not ok. h identifies the log (as in clean_rows_dedup.sql);
-- file_index (the file's position in the list read; its rank and date are per-file values the
-- builder holds) and file_row_number order duplicates as clean_rows_dedup.sql does. log_id,
-- extra and the files' own vehicle_id column are fetched too, and only read back at the rows
-- that become states; a vehicle_id from the partition path is taken per file (it wins over the
-- column, as in drive_rows). Columns that are one constant because no file has their source (an
-- absent optional value, its n_bad_optional, vehicle_id_file) are excluded by the builder
-- (SELECT * EXCLUDE over this query) and filled in numpy.
SELECT
    hash(log_id)                        AS h,
    file_index,
    file_row_number,
    coalesce(ts, 0)                     AS ts,
    coalesce(x, 'NaN'::DOUBLE)          AS x,
    coalesce(y, 'NaN'::DOUBLE)          AS y,
    coalesce(yaw, 'NaN'::DOUBLE)        AS yaw,
    coalesce(speed, 'NaN'::DOUBLE)      AS speed,
    coalesce(accel, 'NaN'::DOUBLE)      AS accel,
    coalesce(yaw_rate, 'NaN'::DOUBLE)   AS yaw_rate,
    n_bad_optional,
    ok,
    log_id,
    vehicle_id_file,
    extra
FROM typed_rows
