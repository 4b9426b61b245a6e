"""Tiny hand-built tagged lakes for tests and examples of the select / labels stages and the views.

``write_tagged_states(root, rows)`` writes ``trajectory_states`` with only the columns selection
and the views read, and the clustering tables that give them their tags (one micro-cluster per
state; ``cluster_size`` and ``is_singleton`` follow from ``cluster_id``), so ``tagged_states``
reads them as it reads a clustered lake.
"""

from __future__ import annotations

import datetime as dt
import os
from collections.abc import Sequence
from typing import Any

import pyarrow as pa

from curation.lake import Lake

#: a fixed instant for first/last seen columns, so expected rows are exact
SEEN_AT = dt.datetime(2024, 2, 1, tzinfo=dt.UTC)


def tagged_state(log_id: str, t_s: float, cluster_id: int | None, *, date: str = "2024-01-01",
                 vehicle_id: str = "v1", novelty: float | None = None, t0_us: int = 1_704_067_200_000_000
                 ) -> dict[str, Any]:
    """One state row: keyframe at ``t0_us + t_s`` seconds of log ``log_id``."""
    ts = t0_us + int(round(t_s * 1e6))
    return {"state_id": f"{log_id}@{ts}", "log_id": log_id, "timestamp_us": ts,
            "date": dt.date.fromisoformat(date), "vehicle_id": vehicle_id, "cluster_id": cluster_id,
            "novelty": novelty}


def write_tagged_states(root: str | os.PathLike[str], rows: Sequence[dict[str, Any]]) -> Lake:
    """Write ``rows`` (from :func:`tagged_state`) as the lake's ``trajectory_states`` and clustering
    tables (overwrite); rows with ``cluster_id`` None are states the clustering has not placed."""
    lake = Lake(root)
    table = pa.table({
        "state_id": [r["state_id"] for r in rows],
        "date": pa.array([r["date"] for r in rows], pa.date32()),
        "log_id": [r["log_id"] for r in rows],
        "vehicle_id": [r["vehicle_id"] for r in rows],
        "timestamp_us": pa.array([r["timestamp_us"] for r in rows], pa.int64()),
    })
    placed = [r for r in rows if r["cluster_id"] is not None]
    assignments = pa.table({
        "state_id": [r["state_id"] for r in placed],
        "date": pa.array([r["date"] for r in placed], pa.date32()),
        "micro_id": pa.array(range(len(placed)), pa.int64()),
        "run_id": ["test"] * len(placed),
    })
    micro = pa.table({
        "micro_id": pa.array(range(len(placed)), pa.int64()),
        "cluster_id": pa.array([r["cluster_id"] for r in placed], pa.int64()),
        "weight": pa.array([1] * len(placed), pa.int64()),
        "updated_run": ["test"] * len(placed),
        "revision": pa.array([0] * len(placed), pa.int64()),
        "segment": pa.array([0] * len(placed), pa.int32()),
    })
    novelty = pa.table({
        "micro_id": pa.array(range(len(placed)), pa.int64()),
        "novelty": pa.array([r["novelty"] for r in placed], pa.float64()),
        "run_id": ["test"] * len(placed),
    })
    for name, t in (("trajectory_states", table), ("assignments", assignments), ("micro_cluster_versions", micro),
                    ("micro_novelty", novelty)):
        lake.write(name, t, mode="overwrite" if lake.has_table(name) else "append")
    write_clusters_for(lake, rows)
    return lake


def write_clusters_for(lake: Lake, rows: Sequence[dict[str, Any]]) -> None:
    """A ``clusters`` table consistent with ``rows``: representative = smallest state id."""
    by: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        if r["cluster_id"] is not None:
            by.setdefault(r["cluster_id"], []).append(r)
    ids = sorted(by)
    table = pa.table({
        "cluster_id": pa.array(ids, pa.int64()),
        "active": [True] * len(ids),
        "size": pa.array([len(by[c]) for c in ids], pa.int64()),
        "n_labeled": pa.array([0] * len(ids), pa.int64()),
        "is_singleton": [len(by[c]) == 1 for c in ids],
        "exact": [True] * len(ids),
        "representative_state_id": [min(r["state_id"] for r in by[c]) for c in ids],
        "mean_radius": pa.array([0.5] * len(ids), pa.float64()),
        "first_seen_at": pa.array([SEEN_AT] * len(ids), pa.timestamp("us", tz="UTC")),
        "last_seen_at": pa.array([SEEN_AT] * len(ids), pa.timestamp("us", tz="UTC")),
        "first_date": pa.array([min(r["date"] for r in by[c]) for c in ids], pa.date32()),
        "last_date": pa.array([max(r["date"] for r in by[c]) for c in ids], pa.date32()),
    })
    lake.write("clusters", table, mode="overwrite" if lake.has_table("clusters") else "append")
