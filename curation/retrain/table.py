"""The ``metrics`` Delta table: one row per run × model × metric (SPEC §9).

The schema is ``curation.tables.METRICS``; one append commit per retraining run.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
from deltalake import DeltaTable, write_deltalake
from deltalake.exceptions import TableNotFoundError

from curation import tables
from curation.lake import Lake, conform

METRICS_TABLE = "metrics"

METRICS = tables.METRICS


def metrics_path(lake: Lake) -> Path:
    return lake.tables_dir / METRICS_TABLE


def write_metrics(lake: Lake, rows: pa.Table) -> int:
    """Append ``rows`` to ``<lake>/tables/metrics`` as one Delta commit; returns the new version."""
    path = metrics_path(lake)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_deltalake(str(path), conform(rows, METRICS), mode="append", name=METRICS_TABLE,
                    description="retraining metrics (SPEC §9)")
    return DeltaTable(str(path)).version()


def read_metrics(lake: Lake) -> pa.Table:
    """The whole ``metrics`` table (empty with the schema when never written)."""
    try:
        return DeltaTable(str(metrics_path(lake))).to_pyarrow_dataset().to_table()
    except TableNotFoundError:
        return METRICS.empty_table()
