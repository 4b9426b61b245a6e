-- name: bad_rows
-- grain: one row per raw row that cannot be used (audit: returns the offending rows)
-- inputs: typed_rows
SELECT
    date,
    filename                                   AS source_file,
    log_id,
    ts                                         AS timestamp_us,
    reason,
    'row ' || CAST(file_row_number AS VARCHAR) AS detail
FROM typed_rows
WHERE reason IS NOT NULL
ORDER BY source_file, file_row_number
