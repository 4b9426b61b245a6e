"""Memory-mapped copies of ``micro_cluster_versions`` beside the Delta table: the rows a night starts from.

Every night reads the whole summary. Read from the Delta table, that is a Parquet decode of every
row (4.4 s at 2.7M micro-clusters on the project's machine, plus 2.8 s to unpack it); the same
rows in Arrow's own file layout open memory-mapped, without reading anything, and unpack in 1.5 s.
So whoever writes the versions table writes the same rows as an Arrow IPC file too
(:func:`stage_snapshot`, :func:`publish_snapshot`): a write that replaced the table starts a new
list of files, a write that appended to it adds its file to the list
(:mod:`curation.cluster.store` reads the list as the table's parts, in revision order). The next
reader takes the files instead of the Delta table — but only while the Delta table's last write is
still the one the list was published with (a vacuum's commits since do not count), holding the same
data files. Any other writer, a restore, or a rewrite since makes the list stale and the reader goes
to the Delta table, which is the table of record: analysts, other engines and the tests read only
it. The files are a cache: failing to write or read them costs one Delta read, nothing else.

The list also names the digest of the sums it holds (:func:`~curation.cluster.index.summary_digest`,
computed when it was written), which identifies the saved centroid index of that summary without
hashing the loaded sums again, so the index can be read while the summary is.

Local lakes only (a memory map needs a local file); on an object store nothing is written and the
Delta table is always read. Layout: ``<lake>/index/snapshots/micro_cluster_versions.json`` (format,
Delta version, data files, digest, and the ``parts``: file and rows each) naming
``micro_cluster_versions-<uuid>.arrow`` files. A new file is written under a temporary name and
moved into place, then the JSON is replaced, then files it does not name are removed: a reader sees
the old list or the new one, and a mapped file stays readable after it is removed.
"""
from __future__ import annotations

import json
import logging
import os
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import pyarrow as pa
import pyarrow.compute as pc

from curation.tables import MICRO_CLUSTER_VERSIONS

if TYPE_CHECKING:
    from curation.lake import Lake

log = logging.getLogger("curation.cluster.snapshot")

#: where the snapshots lie, under the lake root
SNAPSHOT_DIR = "index/snapshots"
_FORMAT = 2
_TABLE = "micro_cluster_versions"


@dataclass
class Snapshot:
    """The versions table as the files hold it: one table per write since the last full one, in
    revision order (memory-mapped; the run-id columns dictionary-encoded), each file's (name, rows),
    and the digest of the sums (or None)."""

    parts: list[pa.Table]
    files: list[tuple[str, int]]
    digest: str | None
    version: int


def _folder(lake: Lake) -> Path:
    return Path(str(lake.root)) / SNAPSHOT_DIR


def _delta_state(lake: Lake) -> tuple[int, list[str]] | None:
    """(version of the last write, sorted data files, relative to the table: a copied lake keeps
    its snapshot) of ``micro_clusters`` now, or None when it does not exist. A vacuum's commits
    after that write do not count (:meth:`~curation.lake.Lake.last_write`)."""
    t = lake.delta(_TABLE)
    last = lake.last_write(_TABLE)
    if t is None or last is None:
        return None
    root = str(lake.table_path(_TABLE))
    return last[0], sorted(os.path.relpath(str(f), root) for f in t.file_uris())


#: columns of few distinct values (run ids), kept dictionary-encoded in the file
_DICTIONARY = ("created_run", "updated_run")


def _file_schema() -> pa.Schema:
    fields = [pa.field(f.name, pa.dictionary(pa.int32(), pa.string()), f.nullable) if f.name in _DICTIONARY else f
              for f in MICRO_CLUSTER_VERSIONS]
    return pa.schema(fields)


@dataclass
class Staged:
    """A snapshot file written but not yet named by the JSON (:func:`publish_snapshot`)."""

    path: Path
    rows: int


def stage_snapshot(lake: Lake, table: pa.Table) -> Staged | None:
    """Write ``table`` (the rows one write gives ``micro_cluster_versions``, its schema) as a
    snapshot file, not used until :func:`publish_snapshot` names it: it can be written while the
    Delta commit is. None on an object store or when writing fails (logged)."""
    if not lake.local:
        return None
    try:
        folder = _folder(lake)
        folder.mkdir(parents=True, exist_ok=True)
        table = table.select(MICRO_CLUSTER_VERSIONS.names).cast(MICRO_CLUSTER_VERSIONS)
        for name in _DICTIONARY:
            i = table.schema.get_field_index(name)
            table = table.set_column(i, _file_schema().field(name), pc.dictionary_encode(table.column(name)))
        path = folder / f"{_TABLE}-{uuid.uuid4().hex}.arrow"
        tmp = folder / f".{path.name}.tmp"
        with pa.OSFile(str(tmp), "wb") as sink, pa.ipc.new_file(sink, table.schema) as writer:
            writer.write_table(table)
        os.replace(tmp, path)
        return Staged(path, table.num_rows)
    except Exception as exc:  # noqa: BLE001 — a cache: the next reader goes to the Delta table
        log.warning("the snapshot of %s could not be written (%s): the next run reads the Delta table", _TABLE, exc)
        return None


def publish_snapshot(lake: Lake, staged: Staged | None, version: int, digest: str | None,
                     after: list[tuple[str, int]] | None = None) -> bool:
    """Make ``staged`` the last file of the lake's snapshot of the versions table as committed at
    Delta ``version`` (``digest``: of the sums, or None), after the files ``after`` (those of the
    snapshot the write appended to; None: the write replaced the table), and remove the files
    it does not name. Not when the table has moved past ``version`` already or a file of ``after``
    is gone (the new file is removed). Returns whether it was published."""
    if staged is None:
        return False
    folder = _folder(lake)
    try:
        state = _delta_state(lake)
        parts = [*(after or []), (staged.path.name, staged.rows)]
        if state is None or state[0] != version or not all((folder / f).is_file() for f, _ in parts):
            staged.path.unlink(missing_ok=True)
            return False
        meta = {"format": _FORMAT, "version": version, "files": state[1], "digest": digest,
                "parts": [{"file": f, "rows": n} for f, n in parts]}
        tmp = folder / f".{_TABLE}.json.tmp"
        tmp.write_text(json.dumps(meta))
        os.replace(tmp, folder / f"{_TABLE}.json")
        named = {f for f, _ in parts}
        for p in folder.iterdir():
            if p.name not in named and (p.name.startswith(("micro_clusters-", f"{_TABLE}-"))
                                        or p.name.endswith(".arrow.tmp") or p.name == "micro_clusters.json"):
                p.unlink(missing_ok=True)
        return True
    except Exception as exc:  # noqa: BLE001 — a cache
        log.warning("the snapshot of %s could not be written (%s): the next run reads the Delta table", _TABLE, exc)
        return False


def save_snapshot(lake: Lake, table: pa.Table, version: int, digest: str | None,
                  after: list[tuple[str, int]] | None = None) -> bool:
    """Write ``table`` — the rows written to the versions table at Delta ``version`` — as the last
    file of the lake's snapshot (:func:`stage_snapshot` then :func:`publish_snapshot`)."""
    return publish_snapshot(lake, stage_snapshot(lake, table), version, digest, after)


def load_snapshot(lake: Lake) -> Snapshot | None:
    """The snapshot, if it is the Delta table's current version (same version, same data files),
    else None."""
    if not lake.local:
        return None
    folder = _folder(lake)
    try:
        meta_file = folder / f"{_TABLE}.json"
        if not meta_file.exists():
            return None
        meta = json.loads(meta_file.read_text())
        if meta.get("format") != _FORMAT:
            return None
        state = _delta_state(lake)
        if state is None or (state[0], state[1]) != (meta.get("version"), meta.get("files")):
            log.info("the snapshot of %s is stale (the table was written since): reading the Delta table", _TABLE)
            return None
        files = [(str(p["file"]), int(p["rows"])) for p in meta["parts"]]
        parts = []
        for name, rows in files:
            table = pa.ipc.open_file(pa.memory_map(str(folder / name), "r")).read_all()
            if table.num_rows != rows or not table.schema.remove_metadata().equals(_file_schema()):
                log.warning("the snapshot of %s does not hold the table's rows or schema: reading the Delta table",
                            _TABLE)
                return None
            parts.append(table)
        return Snapshot(parts, files, meta.get("digest"), int(meta["version"]))
    except Exception as exc:  # noqa: BLE001 — a cache: an unreadable snapshot means a Delta read, logged
        log.warning("the snapshot of %s could not be read (%s): reading the Delta table", _TABLE, exc)
        return None
