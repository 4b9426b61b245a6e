-- name: duplicate_timestamps
-- grain: one row per good raw row that repeats an earlier row's (date, log_id, timestamp_us)
--        (audit: returns the rows set aside; the first by file name and row number is kept)
-- inputs: typed_rows, dirty_logs
SELECT
    date,
    filename                                   AS source_file,
    log_id,
    ts                                         AS timestamp_us,
    'duplicate_timestamp'                      AS reason,
    'row ' || CAST(file_row_number AS VARCHAR) AS detail
FROM typed_rows
WHERE ok AND hash(log_id) IN (SELECT h FROM dirty_logs)
QUALIFY row_number() OVER (PARTITION BY date, log_id, ts ORDER BY filename, file_row_number) > 1
ORDER BY source_file, file_row_number
