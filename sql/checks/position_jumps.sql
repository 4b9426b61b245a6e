-- name: position_jumps
-- grain: one row per position jump (teleport) found in the good rows (audit)
-- inputs: pose_intervals
-- parameters: getvariable('jump_m')
-- Two kinds: between two buckets (the first sample of a bucket is far from where the previous
-- bucket's motion puts it) and inside a bucket (its samples do not lie on one smooth line).
SELECT
    date,
    NULL::VARCHAR                                 AS source_file,
    log_id,
    f_ts                                          AS timestamp_us,
    'position_jump'                               AS reason,
    CASE
        WHEN boundary_jump THEN printf('jump of %.1f m in %.3f s after the sample at %d',
                                       sqrt((f.x - p_x) ** 2 + (f.y - p_y) ** 2), gap_us * 1e-6, p_ts)
        ELSE printf('samples between %d and %d stray %.2f m (RMS) from a smooth path', f_ts, l_ts, sqrt(rss / n))
    END                                           AS detail
FROM pose_intervals
WHERE boundary_jump OR inner_jump
ORDER BY date, log_id, timestamp_us
