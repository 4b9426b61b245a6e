"""Delta tables: open, read and write one table of the contract schemas (``curation.tables``).

Functions of a table URI and deltalake storage options; :class:`~curation.lake.Lake` gives them the
lake's paths and options and turns object-store errors into one-line :class:`LakeError`\\ s.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
from deltalake import ColumnProperties, CommitProperties, DeltaTable, WriterProperties, write_deltalake
from deltalake.exceptions import DeltaError, TableNotFoundError

from curation.errors import LakeError
from curation.lake.locations import Location, join, name_of
from curation.lake.panics import quiet_panics


def open_table(uri: str, storage_options: dict[str, str] | None) -> DeltaTable | None:
    """The Delta table at ``uri``, or None when it has never been written."""
    try:
        return DeltaTable(uri, storage_options=storage_options)
    except TableNotFoundError:
        return None


def read_table(table: DeltaTable | None, schema: pa.Schema, columns: Sequence[str] | None = None,
               filters: Any = None, dictionary: Sequence[str] = ()) -> pa.Table:
    """Read a table (optionally some columns / a pyarrow filter expression) in partition order;
    the string columns ``dictionary`` come dictionary-encoded, as the files hold them (no string
    per row: a column of few distinct values reads several times faster).

    A table that was never written (None) reads as an empty table of its contract ``schema``.
    """
    if table is None:
        empty = schema.empty_table()
        return empty.select(list(columns)) if columns else empty
    if dictionary:
        import pyarrow.dataset as pads

        options = pads.ParquetReadOptions(dictionary_columns=set(dictionary))
        ds = in_partition_order(table.to_pyarrow_dataset(parquet_read_options=options))
    else:
        ds = in_partition_order(table.to_pyarrow_dataset())
    return ds.to_table(columns=list(columns) if columns else None, filter=filters)


#: prefix of the keys of a commit's metadata that ``curation`` writes (``Lake.write(metadata=...)``)
METADATA_PREFIX = "curation."

#: Parquet settings per table where the defaults do not suit it: the bulk of the clustering
#: summary's rows (the sums: 42 floats a row) and its novelty neither compress nor
#: dictionary-encode, so they are written plain (a quarter faster to write, 15 % larger)
WRITER_PROPERTIES: dict[str, dict[str, Any]] = {
    "micro_cluster_versions": {"compression": "UNCOMPRESSED", "plain": ["linear", "square", "radius_max", "typicality"]},
    "micro_novelty": {"compression": "UNCOMPRESSED", "plain": ["novelty"]},
}


def writer_properties(name: str) -> WriterProperties | None:
    """deltalake's :class:`WriterProperties` for table ``name`` (None: the defaults)."""
    p = WRITER_PROPERTIES.get(name)
    if p is None:
        return None
    return WriterProperties(compression=p["compression"],
                            column_properties={c: ColumnProperties(dictionary_enabled=False) for c in p["plain"]})


def write_table(
    uri: str,
    data: pa.Table,
    *,
    name: str,
    mode: str = "append",
    predicate: str | None = None,
    partition_by: list[str] | None = None,
    description: str | None = None,
    storage_options: dict[str, str] | None = None,
    schema_mode: str | None = None,
    metadata: Mapping[str, str] | None = None,
) -> None:
    """Write ``data`` (in its contract schema: :func:`conform`) to the table at ``uri`` as ONE Delta
    commit. ``mode='overwrite'`` with a ``predicate`` replaces only the matching rows (replaceWhere);
    ``schema_mode='overwrite'`` replaces the table's schema too.

    A panic of deltalake's Rust core raises as usual, but its panic report is not printed
    (:func:`~curation.lake.panics.quiet_panics`; other output to stderr still is)."""
    with quiet_panics():
        write_deltalake(  # type: ignore[call-overload,misc]
            uri,
            data,
            mode=mode,
            predicate=predicate,
            partition_by=partition_by,
            commit_properties=CommitProperties(custom_metadata=dict(metadata)) if metadata else None,
            configuration=None,
            name=name,
            description=description,
            storage_options=storage_options,
            schema_mode=schema_mode,
            writer_properties=writer_properties(name),
        )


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


def partition_files(table: DeltaTable, column: str) -> pa.Table | None:
    """The data files of the table's version with their value of partition ``column``: ``file``
    (the URI deltalake reads it from, as DuckDB's ``read_parquet(…, filename = true)`` names it),
    ``value``; in partition order. None when deltalake's file list and its add actions do not
    match file for file (the caller reads through deltalake instead)."""
    from urllib.parse import unquote

    uris = list(table.file_uris())
    adds = pa.table(table.get_add_actions(flatten=True))
    key = f"partition.{column}"
    if key not in adds.column_names or adds.num_rows != len(uris):
        return None
    paths = adds.column("path").to_pylist()
    if not all(u.endswith(unquote(p)) or u.endswith(p) for u, p in zip(uris, paths, strict=True)):
        return None
    out = pa.table({"file": pa.array(uris, pa.string()), "value": adds.column(key)})
    return out.take(pc.sort_indices(out, sort_keys=[("value", "ascending")]))


def in_partition_order(dataset: Any) -> Any:
    """A Delta table's pyarrow dataset with its files in partition order (stable: within a partition,
    the log's order), so a table reads in the same row order from every store. deltalake lists the
    files of one commit in the order they were written, which on an object store is the order in
    which the uploads finished; order-dependent float sums (centroids) would differ in the last bit."""
    import pyarrow.dataset as pads

    frags = list(dataset.get_fragments())
    keys = [str(f.partition_expression) for f in frags]
    order = sorted(range(len(frags)), key=keys.__getitem__)
    if order == list(range(len(frags))):
        return dataset
    return pads.FileSystemDataset([frags[i] for i in order], dataset.schema, dataset.format, dataset.filesystem)


_RUST_BACKTRACE = re.compile(r"^(?:\s*\d+: |\s*stack backtrace:|note: run with .RUST_BACKTRACE)", re.MULTILINE | re.IGNORECASE)


def is_store_failure(exc: BaseException) -> bool:
    """An error of deltalake or of the storage under it: an OSError (disk full, permissions), a
    DeltaError (a log that does not parse), or a panic of its Rust core (pyo3's PanicException, a
    BaseException that carries no more than the panic message)."""
    return isinstance(exc, (OSError, DeltaError)) or type(exc).__name__ == "PanicException"


def bad_commit_file(lake: Any, name: str) -> str | None:
    """The newest commit file of table ``name``'s ``_delta_log`` that is not JSON lines (truncated
    by a full disk, overwritten by hand), lake-relative; None when every one parses."""
    log_dir = join(lake.table_path(name), "_delta_log")
    try:
        listed: list[Location] = (sorted(Path(str(log_dir)).glob("*.json")) if lake.local else list(lake.find(log_dir)))
    except Exception:  # noqa: BLE001 - naming the file is a courtesy; the error is raised anyway
        return None
    found = [k for k in listed if str(k).endswith(".json") and name_of(k)[:-5].isdigit()]
    for loc in sorted(found, key=lambda k: int(name_of(k)[:-5]), reverse=True):
        try:
            lines = [ln for ln in lake.read_text(loc).splitlines() if ln.strip()]
            actions = [json.loads(ln) for ln in lines]
        except (ValueError, UnicodeDecodeError):
            return str(lake.relative(loc))
        except OSError:
            return None
        if not actions or not all(isinstance(a, dict) for a in actions):
            return str(lake.relative(loc))
    return None


def store_error(exc: BaseException, what: str, lake_url: str) -> LakeError:
    """An object-store error of deltalake as one line (its causes joined, terminal colours and any
    Rust backtrace dropped)."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))
    # with RUST_BACKTRACE set, deltalake appends the Rust backtrace to its messages: not for users
    text = _RUST_BACKTRACE.split(text, maxsplit=1)[0]
    parts = [ln.strip().lstrip("↳").strip() for ln in text.splitlines()]
    detail = ": ".join(p for p in parts if p)
    return LakeError(f"{what}: {detail}"[:1000], lake=lake_url)
