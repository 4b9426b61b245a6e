"""The ``metrics`` Delta table: one row per run × model × metric (SPEC §9).

The schema is ``curation.tables.METRICS``; one append commit per retraining run.
"""

from __future__ import annotations

import pyarrow as pa

from curation import tables
from curation.lake import Lake, Location

METRICS_TABLE = "metrics"

METRICS = tables.METRICS


def metrics_path(lake: Lake) -> Location:
    return lake.table_path(METRICS_TABLE)


def write_metrics(lake: Lake, rows: pa.Table) -> int:
    """Append ``rows`` to ``<lake>/tables/metrics`` as one Delta commit; returns the new version."""
    return lake.write(METRICS_TABLE, rows, mode="append", description="retraining metrics (SPEC §9)")


def read_metrics(lake: Lake) -> pa.Table:
    """The whole ``metrics`` table (empty with the schema when never written)."""
    return lake.read(METRICS_TABLE)
