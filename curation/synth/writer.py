"""Parquet writer for the drive-log lake (SPEC section 1 layout)."""

from __future__ import annotations

import datetime
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from curation.lake import Lake, is_url, join

from .maneuvers import MANEUVERS
from .sensor import LogArrays

__all__ = ["write_vehicle_day", "schema", "partition_dir"]

_BASE = [("log_id", pa.string()), ("timestamp_us", pa.int64()), ("x", pa.float64()),
         ("y", pa.float64()), ("yaw", pa.float64())]
_CAN = [("speed", pa.float64()), ("accel", pa.float64()), ("yaw_rate", pa.float64())]
_LABELS = pa.array(MANEUVERS, type=pa.string())


def schema(with_can: bool) -> pa.Schema:
    """Arrow schema of a drive-log file, with or without the CAN columns."""
    return pa.schema(_BASE + (_CAN if with_can else []) + [("maneuver", pa.string())])


def partition_dir(lake_dir: str | os.PathLike, date: datetime.date, vehicle: str) -> Path:
    """``<lake>/drive_logs/date=YYYY-MM-DD/vehicle_id=<vehicle>``."""
    return Path(lake_dir) / "drive_logs" / f"date={date.isoformat()}" / f"vehicle_id={vehicle}"


def write_vehicle_day(lake_dir: str | os.PathLike | Lake, date: datetime.date, vehicle: str,
                      logs: list[LogArrays]) -> str:
    """Write one vehicle-day (logs in order) as ``part-00000.parquet``; returns its path (a URL on an
    object store).

    Log ids are ``f"{vehicle}-{date}-{k:03d}"``; rows are sorted by
    (log_id, timestamp_us) because logs are written in order of ``k``.
    """
    table = _vehicle_day_table(date, vehicle, logs)
    if is_url(lake_dir) or (isinstance(lake_dir, Lake) and not lake_dir.local):
        lake = lake_dir if isinstance(lake_dir, Lake) else Lake(lake_dir)
        url = join(lake.drive_logs, f"date={date.isoformat()}", f"vehicle_id={vehicle}", "part-00000.parquet")
        lake.write_parquet(url, table, compression="snappy")  # an object appears whole, never in part
        return str(url)
    d = partition_dir(lake_dir.root if isinstance(lake_dir, Lake) else lake_dir, date, vehicle)
    d.mkdir(parents=True, exist_ok=True)
    path = d / "part-00000.parquet"
    tmp = d / ".part-00000.parquet.tmp"
    pq.write_table(table, tmp, compression="snappy")
    os.replace(tmp, path)
    return str(path)


def _vehicle_day_table(date: datetime.date, vehicle: str, logs: list[LogArrays]) -> pa.Table:
    with_can = bool(logs) and logs[0].speed is not None
    ids = pa.array([f"{vehicle}-{date.isoformat()}-{k:03d}" for k in range(len(logs))], type=pa.string())
    lens = np.array([len(lg.timestamp_us) for lg in logs], dtype=np.int64)
    idx = np.repeat(np.arange(len(logs), dtype=np.int32), lens)

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(lg, name) for lg in logs]) if logs else np.zeros(0)

    cols = {
        "log_id": pc.take(ids, pa.array(idx)),
        "timestamp_us": pa.array(cat("timestamp_us").astype(np.int64)),
        "x": pa.array(cat("x")), "y": pa.array(cat("y")), "yaw": pa.array(cat("yaw")),
    }
    if with_can:
        cols.update(speed=pa.array(cat("speed")), accel=pa.array(cat("accel")),
                    yaw_rate=pa.array(cat("yaw_rate")))
    lab = cat("label").astype(np.int32) if logs else np.zeros(0, dtype=np.int32)
    cols["maneuver"] = pc.take(_LABELS, pa.array(lab))
    return pa.Table.from_pydict(cols, schema=schema(with_can))
