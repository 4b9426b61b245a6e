"""The lake: its folders, its Delta tables, and one commit per write.

Layout (SPEC §7)::

    <lake>/drive_logs/date=YYYY-MM-DD/...   raw input, Hive-partitioned Parquet
    <lake>/tables/<name>/                   curated Delta Lake tables
    <lake>/manifests/<run_id>/              annotation manifests
"""

from __future__ import annotations

import datetime as dt
import json
import os
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
from deltalake import DeltaTable, write_deltalake
from deltalake.exceptions import TableNotFoundError

from curation import tables
from curation.errors import LakeError


def new_run_id(now: dt.datetime | None = None) -> str:
    """A sortable, unique run id: ``YYYYMMDDTHHMMSSZ-<8 hex>``."""
    now = now or dt.datetime.now(dt.UTC)
    return now.strftime("%Y%m%dT%H%M%SZ") + "-" + uuid.uuid4().hex[:8]


class Lake:
    """A lake folder. Cheap to construct; nothing is read until asked for."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root).resolve()

    def __repr__(self) -> str:
        return f"Lake({str(self.root)!r})"

    # ---- paths -------------------------------------------------------------------------------
    @property
    def drive_logs(self) -> Path:
        return self.root / "drive_logs"

    @property
    def tables_dir(self) -> Path:
        return self.root / "tables"

    @property
    def manifests_dir(self) -> Path:
        return self.root / "manifests"

    def table_path(self, name: str) -> Path:
        if name not in tables.SCHEMAS:
            raise LakeError(f"unknown table {name!r}; known: {sorted(tables.SCHEMAS)}", table=name)
        return self.tables_dir / name

    def require_drive_logs(self) -> None:
        if not self.drive_logs.is_dir():
            raise LakeError(
                f"no drive logs at {self.drive_logs} (expected Hive-partitioned Parquet under "
                "drive_logs/date=YYYY-MM-DD/; `curation synth --lake DIR` generates a demo lake)",
                lake=str(self.root),
            )

    # ---- tables ------------------------------------------------------------------------------
    def delta(self, name: str) -> DeltaTable | None:
        """The Delta table, or None when it has never been written."""
        try:
            return DeltaTable(str(self.table_path(name)))
        except TableNotFoundError:
            return None

    def has_table(self, name: str) -> bool:
        return self.delta(name) is not None

    def version(self, name: str) -> int | None:
        t = self.delta(name)
        return None if t is None else t.version()

    def read(self, name: str, columns: Sequence[str] | None = None, filters: Any = None) -> pa.Table:
        """Read a whole table (optionally some columns / a pyarrow filter expression).

        A table that was never written reads as an empty table with the contract schema.
        """
        t = self.delta(name)
        schema = tables.SCHEMAS[name]
        if t is None:
            empty = schema.empty_table()
            return empty.select(list(columns)) if columns else empty
        ds = t.to_pyarrow_dataset()
        return ds.to_table(columns=list(columns) if columns else None, filter=filters)

    def write(
        self,
        name: str,
        data: pa.Table,
        *,
        mode: str = "append",
        predicate: str | None = None,
        description: str | None = None,
    ) -> int:
        """Write ``data`` to table ``name`` as ONE Delta commit and return the new version.

        ``mode='overwrite'`` with a ``predicate`` replaces only the matching rows (replaceWhere);
        readers see either the old or the new version, never a mix.
        """
        schema = tables.SCHEMAS[name]
        data = conform(data, schema)
        path = self.table_path(name)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_deltalake(
            str(path),
            data,
            mode=mode,  # type: ignore[arg-type]
            predicate=predicate,
            partition_by=tables.PARTITION_BY.get(name),
            commit_properties=None,
            configuration=None,
            name=name,
            description=description,
        )
        v = self.version(name)
        assert v is not None
        return v


def record_run(
    lake: Lake,
    run_id: str,
    command: str,
    status: str,
    started: dt.datetime,
    *,
    params: Any = None,
    counts: Any = None,
    timings: dict[str, float] | None = None,
    partitions: list[dict[str, Any]] | None = None,
    error: str | None = None,
) -> None:
    """Append one row to ``runs`` (one commit): what a stage did, with its parameters and counts."""
    from curation import __version__

    row = {
        "run_id": [run_id],
        "command": [command],
        "status": [status],
        "started_at": [started],
        "finished_at": [dt.datetime.now(dt.UTC)],
        "params": [dumps(params or {})],
        "partitions": [partitions or []],
        "counts": [dumps(counts or {})],
        "timings": [dumps({k: round(v, 4) for k, v in (timings or {}).items()})],
        "error": [error],
        "curation_version": [__version__],
    }
    lake.write("runs", pa.table(row, schema=tables.RUNS.remove_metadata()), mode="append")


def conform(data: pa.Table, schema: pa.Schema) -> pa.Table:
    """Cast ``data`` to the contract ``schema``: same column order, missing columns as NULL."""
    cols = []
    for field in schema:
        if field.name in data.column_names:
            col = data.column(field.name)
            if not col.type.equals(field.type):
                col = col.cast(field.type)
            cols.append(col)
        else:
            cols.append(pa.nulls(data.num_rows, type=field.type))
    return pa.Table.from_arrays(cols, schema=schema.remove_metadata())


def dumps(obj: Any) -> str:
    """Compact, deterministic JSON for the run record."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)
