-- name: precheck
-- grain: one row per raw drive-log row, in file order (files sorted by path, rows as written)
-- inputs: typed_rows
-- Feeds the order check of the SQL engine (engine='sql' in curation.states.build; the default
-- engine reads pose_rows.sql instead): a log whose good rows are not strictly increasing in time in
-- file order may hold duplicates and goes through clean_rows_dedup.sql. ok is exactly
-- reason IS NULL (tests/states/test_engines.py checks the two agree).
SELECT hash(log_id) AS h, ts, ok
FROM typed_rows
