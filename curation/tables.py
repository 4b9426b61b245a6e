"""Arrow schemas of the curated Delta tables (SPEC §7). Column names are the public contract."""

from __future__ import annotations

import pyarrow as pa

XY = pa.list_(pa.float64())  # one [x, y] pair, metres

TRAJECTORY_STATES = pa.schema(
    [
        pa.field("state_id", pa.string(), nullable=False),  # "{log_id}@{timestamp_us}"
        pa.field("date", pa.date32(), nullable=False),  # drive-log partition the state came from
        pa.field("log_id", pa.string(), nullable=False),
        pa.field("vehicle_id", pa.string()),
        pa.field("timestamp_us", pa.int64(), nullable=False),  # keyframe, on the 500-ms grid
        pa.field("x", pa.float64()),  # pose at the keyframe, map frame (m, m, rad)
        pa.field("y", pa.float64()),
        pa.field("yaw", pa.float64()),
        pa.field("v", pa.float64()),  # m/s
        pa.field("a", pa.float64()),  # m/s², longitudinal
        pa.field("h", pa.float64()),  # rad/s, heading change rate
        pa.field("kinematics_source", pa.string()),  # 'log' | 'derived' | 'mixed'
        pa.field("fut_xy", pa.list_(XY)),  # (12, 2) at +0.5 … +6 s, vehicle frame [forward, left]
        pa.field("past_xy", pa.list_(XY)),  # (4, 2) at -2 … -0.5 s, vehicle frame
        pa.field("extra", pa.string()),  # JSON of the log's extra columns at the keyframe
        pa.field("states_run_id", pa.string()),  # run that built the state
        # tag columns (SPEC §5), NULL until the clustering/tagging stages have run
        pa.field("cluster_id", pa.int64()),
        pa.field("cluster_size", pa.int64()),
        pa.field("is_singleton", pa.bool_()),
        pa.field("is_novel", pa.bool_()),
        pa.field("novelty", pa.float64()),
        pa.field("typicality", pa.float64()),
        pa.field("tag_run_id", pa.string()),
    ]
)

QUARANTINE = pa.schema(
    [
        pa.field("run_id", pa.string(), nullable=False),
        pa.field("stage", pa.string(), nullable=False),
        pa.field("date", pa.date32()),  # partition the data came from (NULL if unknown)
        pa.field("source_file", pa.string()),  # path relative to the lake
        pa.field("log_id", pa.string()),
        pa.field("timestamp_us", pa.int64()),
        pa.field("reason", pa.string(), nullable=False),
        pa.field("detail", pa.string()),
        pa.field("rows", pa.int64(), nullable=False),  # raw rows this record stands for
    ]
)

RUNS = pa.schema(
    [
        pa.field("run_id", pa.string(), nullable=False),
        pa.field("command", pa.string(), nullable=False),
        pa.field("status", pa.string(), nullable=False),  # 'success' | 'failed'
        pa.field("started_at", pa.timestamp("us", tz="UTC"), nullable=False),
        pa.field("finished_at", pa.timestamp("us", tz="UTC"), nullable=False),
        pa.field("params", pa.string()),  # JSON
        # partitions consumed: date and a fingerprint of its files (the watermark)
        pa.field(
            "partitions",
            pa.list_(pa.struct([("date", pa.date32()), ("fingerprint", pa.string()), ("files", pa.int64())])),
        ),
        pa.field("counts", pa.string()),  # JSON: rows, states, quarantined by reason, …
        pa.field("timings", pa.string()),  # JSON: seconds per step
        pa.field("error", pa.string()),
        pa.field("curation_version", pa.string()),
    ]
)

SCHEMAS: dict[str, pa.Schema] = {
    "trajectory_states": TRAJECTORY_STATES,
    "quarantine": QUARANTINE,
    "runs": RUNS,
}

PARTITION_BY: dict[str, list[str]] = {
    "trajectory_states": ["date"],
}
