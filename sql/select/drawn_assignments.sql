-- name: drawn_assignments
-- question: which states lie in the micro-clusters of the clusters a selection drew from, and on which date
-- grain: one row per assignment of a state to a micro-cluster in `drawn`
-- inputs: the assignments table's data files (getvariable('files')) and their partition date
--         (`files`: file, value); `drawn` (micro_id)
-- parameters: getvariable('files')
SELECT a.state_id, f.value AS date, a.micro_id
FROM read_parquet(getvariable('files'), filename = true, hive_partitioning = false) AS a
JOIN files AS f ON f.file = a.filename
WHERE a.micro_id IN (SELECT micro_id FROM drawn)
