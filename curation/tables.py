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
    ]
)

CLUSTERS = pa.schema(
    [
        pa.field("cluster_id", pa.int64(), nullable=False),  # stable across runs (see decisions/0003)
        pa.field("active", pa.bool_(), nullable=False),  # False: the cluster no longer exists
        pa.field("size", pa.int64(), nullable=False),
        pa.field("n_labeled", pa.int64()),  # labeled members as of the clustering run (views count live)
        pa.field("is_singleton", pa.bool_()),
        pa.field("exact", pa.bool_()),  # every member's cluster is exact
        pa.field("representative_state_id", pa.string()),  # the member nearest the centroid
        pa.field("centroid_fut_xy", pa.list_(XY)),  # (12, 2) mean future path, vehicle frame
        pa.field("centroid_v", pa.float64()),
        pa.field("centroid_a", pa.float64()),
        pa.field("centroid_h", pa.float64()),
        pa.field("mean_radius", pa.float64()),  # mean SPEC §3 distance of the members to the centroid
        pa.field("first_seen_run", pa.string()),
        pa.field("first_seen_at", pa.timestamp("us", tz="UTC")),
        pa.field("last_seen_run", pa.string()),
        pa.field("last_seen_at", pa.timestamp("us", tz="UTC")),
        pa.field("first_date", pa.date32()),  # earliest drive-log date among the members
        pa.field("last_date", pa.date32()),
    ]
)

#: where every trajectory-state sits in the clustering summary (companion of ``trajectory_states``,
#: joined by ``state_id``; appended once per state, so a night never rewrites history)
ASSIGNMENTS = pa.schema(
    [
        pa.field("state_id", pa.string(), nullable=False),
        pa.field("date", pa.date32(), nullable=False),  # the state's drive-log partition
        pa.field("micro_id", pa.int64(), nullable=False),  # row of ``micro_clusters``
        pa.field("states_run_id", pa.string()),  # the states run that built the state (detects rebuilt dates)
        pa.field("run_id", pa.string(), nullable=False),  # the cluster run that placed it
    ]
)

#: the clustering summary (BIRCH / CluStream clustering features) as its readers see it: one row per
#: micro-cluster (the ``micro_clusters`` view, :func:`curation.cluster.store.read_micro_clusters`);
#: its size follows the diversity of driving, not the lake. Stored as the two tables below.
MICRO_CLUSTERS = pa.schema(
    [
        pa.field("micro_id", pa.int64(), nullable=False),  # stable, dense 0..M-1
        pa.field("cluster_id", pa.int64(), nullable=False),  # the flat UPGMA cluster it belongs to
        pa.field("weight", pa.int64(), nullable=False),  # states it holds
        pa.field("linear", pa.list_(pa.float64())),  # (27,) sum of the members' state vectors
        pa.field("square", pa.list_(pa.float64())),  # (15,) sums of squares (x²+y² per point, scalars²)
        pa.field("radius_max", pa.float64()),  # bound of any member's d to the centroid (m)
        pa.field("n_labeled", pa.int64()),  # labeled members as of the run
        pa.field("n_test", pa.int64()),  # members in the fixed test split (curation.splits, default share)
        pa.field("novelty", pa.float64()),  # SPEC §5 novelty of its members (at the centroid)
        pa.field("typicality", pa.float64()),
        pa.field("representative_state_id", pa.string()),
        pa.field("first_date", pa.date32()),
        pa.field("last_date", pa.date32()),
        pa.field("created_run", pa.string()),
        pa.field("updated_run", pa.string()),  # the run that last changed the row (its novelty aside)
    ]
)

#: every version of a micro-cluster's row that a write left: a night appends the rows it changed,
#: a rebuild rewrites one row per micro-cluster, a compaction one row per micro-cluster of a
#: ``segment``; a micro-cluster's row is its row of the highest ``revision`` (curation.cluster.store)
MICRO_CLUSTER_VERSIONS = pa.schema(
    [f for f in MICRO_CLUSTERS if f.name != "novelty"]
    + [pa.field("revision", pa.int64(), nullable=False),  # the summary write that left the row
       pa.field("segment", pa.int32(), nullable=False)]  # micro_id // cluster.compact_segment: the partition
)

#: each micro-cluster's novelty (SPEC §5), rewritten by every run: it moves with every familiar
#: cluster's centroid, on most rows every night
MICRO_NOVELTY = pa.schema(
    [
        pa.field("micro_id", pa.int64(), nullable=False),
        pa.field("novelty", pa.float64()),
        pa.field("run_id", pa.string()),  # the run that computed it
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

LABELS = pa.schema(
    [
        pa.field("state_id", pa.string(), nullable=False),  # an annotated trajectory-state
        pa.field("log_id", pa.string()),
        pa.field("timestamp_us", pa.int64()),
        pa.field("labeled_at", pa.timestamp("us", tz="UTC"), nullable=False),  # when it was recorded
        pa.field("manifest_run_id", pa.string()),  # the selection run whose manifest it came from
        pa.field("source", pa.string(), nullable=False),  # 'manifest' | 'import'
        pa.field("run_id", pa.string(), nullable=False),  # the `labels` command run that recorded it
    ]
)

SELECTIONS = pa.schema(
    [
        pa.field("run_id", pa.string(), nullable=False),  # the selection run
        pa.field("rank", pa.int64(), nullable=False),  # order of selection within the run (0-based)
        pa.field("state_id", pa.string(), nullable=False),
        pa.field("log_id", pa.string()),
        pa.field("timestamp_us", pa.int64()),
        pa.field("reason", pa.string(), nullable=False),  # novel_cluster | novel_singleton | familiar | random_fill
        pa.field("cluster_id", pa.int64()),
        pa.field("novelty", pa.float64()),
        pa.field("alpha", pa.float64()),
        pa.field("beta", pa.float64()),
        pa.field("budget", pa.int64()),
        pa.field("seed", pa.int64()),
        pa.field("selected_at", pa.timestamp("us", tz="UTC")),
    ]
)

METRICS = pa.schema(
    [
        pa.field("run_id", pa.string(), nullable=False),  # the retrain (or experiment) run
        pa.field("model", pa.string(), nullable=False),  # 'reference' | 'constant_velocity' | 'custom'
        pa.field("pool_size", pa.int64(), nullable=False),  # training states
        pa.field("manifest_run_id", pa.string()),  # the selection run whose labels triggered it
        pa.field("metric", pa.string(), nullable=False),  # minADE_5, MissRate_2_10, …
        pa.field("value", pa.float64(), nullable=False),
        pa.field("test_states", pa.int64(), nullable=False),
        pa.field("seed", pa.int64()),
        pa.field("created_at", pa.timestamp("us", tz="UTC"), nullable=False),
    ]
)

SCHEMAS: dict[str, pa.Schema] = {
    "trajectory_states": TRAJECTORY_STATES,
    "quarantine": QUARANTINE,
    "runs": RUNS,
    "clusters": CLUSTERS,
    "micro_cluster_versions": MICRO_CLUSTER_VERSIONS,
    "micro_novelty": MICRO_NOVELTY,
    "assignments": ASSIGNMENTS,
    "labels": LABELS,
    "selections": SELECTIONS,
    "metrics": METRICS,
}

#: tables of earlier layouts that a lake may still hold, read once to carry their data over:
#: ``micro_clusters`` (one row per micro-cluster, novelty included, rewritten whole by every run)
#: became ``micro_cluster_versions`` and ``micro_novelty``
RETIRED: dict[str, pa.Schema] = {"micro_clusters": MICRO_CLUSTERS}

PARTITION_BY: dict[str, list[str]] = {
    "trajectory_states": ["date"],
    "assignments": ["date"],
    "micro_cluster_versions": ["segment"],
}
