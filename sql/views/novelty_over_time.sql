-- name: novelty_over_time
-- question: is the fleet still finding new driving behaviour, day by day?
-- grain: one row per drive-log date
-- inputs: state_labels (trajectory_states, labels)
-- parameters: none
-- novel_share: novel states / clustered states, novelty relative to the labels table now (SPEC §5);
-- mean_novelty: mean of the continuous `novelty` tag (NULL until the tagging stage has run).
SELECT
    s.date,
    count(*)                                                                AS states,
    count(*) FILTER (WHERE s.is_novel)                                      AS novel_states,
    count(*) FILTER (WHERE s.is_novel)::DOUBLE
        / nullif(count(*) FILTER (WHERE s.cluster_id IS NOT NULL), 0)       AS novel_share,
    avg(s.novelty)                                                          AS mean_novelty
FROM state_labels AS s
GROUP BY s.date
ORDER BY s.date
