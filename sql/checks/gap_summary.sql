-- name: gap_summary
-- grain: one row (totals over the run's input)
-- inputs: pose_intervals
-- parameters: getvariable('max_gap_us')
-- Gaps are not bad data (the rows are kept) but no keyframe window spans one; counted in runs.
SELECT
    count(*) FILTER (WHERE p_ts IS NOT NULL AND gap_us > getvariable('max_gap_us')) AS gaps,
    coalesce(sum(gap_us) FILTER (WHERE p_ts IS NOT NULL AND gap_us > getvariable('max_gap_us')), 0) * 1e-6
                                                                                   AS gap_seconds,
    count(DISTINCT (date, log_id))                                                 AS logs,
    count(*)                                                                       AS buckets,
    coalesce(sum(n_bad_optional), 0)                                               AS optional_values_nulled
FROM pose_intervals
