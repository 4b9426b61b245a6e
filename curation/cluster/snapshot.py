"""Memory-mapped copies of ``micro_cluster_versions`` beside the Delta table: the rows a night starts from.

Every night reads the whole summary. Read from the Delta table, that is a Parquet decode of every
row (4.4 s at 2.7M micro-clusters on the project's machine, plus 2.8 s to unpack it); the same
rows in Arrow's own file layout open memory-mapped, without reading anything, and unpack in 1.5 s.
So whoever writes the versions table writes the same rows as an Arrow IPC file too
(:func:`stage_snapshot`, :func:`publish_snapshot`): a write that replaced the table starts a new
list of files, a write that appended to it adds its file to the list, and a compaction (which
rewrote some segments of the table) adds its file and takes those segments off the earlier files'
— a file none of whose segments is current any more leaves the list. :mod:`curation.cluster.store`
reads the list as the table's parts, in order: a later part's row replaces an earlier one's, so the
rows an earlier file still holds of a compacted segment are never read as current. The next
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
Delta version, data files, digest, and the ``parts``: file, rows and current segments each) naming
``micro_cluster_versions-<uuid>.arrow`` files. A new file is written under a temporary name and
moved into place, then the JSON is replaced, then files it does not name are removed: a reader sees
the old list or the new one, and a mapped file stays readable after it is removed.
"""
from __future__ import annotations

import json
import logging
import os
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

import pyarrow as pa
import pyarrow.compute as pc

from curation.tables import MICRO_CLUSTER_VERSIONS

if TYPE_CHECKING:
    from curation.lake import Lake

log = logging.getLogger("curation.cluster.snapshot")

#: where the snapshots lie, under the lake root
SNAPSHOT_DIR = "index/snapshots"
_FORMAT = 3
_TABLE = "micro_cluster_versions"


@dataclass(frozen=True)
class Part:
    """One file of the snapshot: its name, its rows, and the segments whose rows in it may still be
    current (no later compaction rewrote them)."""

    file: str
    rows: int
    segments: tuple[int, ...]


@dataclass
class Snapshot:
    """The versions table as the files hold it: one table per write since the last full one, in
    write order (memory-mapped; the run-id columns dictionary-encoded), each file's :class:`Part`,
    and the digest of the sums (or None)."""

    parts: list[pa.Table]
    files: list[Part]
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
    """A snapshot file written but not yet named by the JSON (:func:`publish_snapshot`): its rows,
    the segments they fall in, and whether it holds every row of those segments (a compaction)."""

    path: Path
    rows: int
    segments: tuple[int, ...]
    replaces: bool = False


def stage_snapshot(lake: Lake, table: pa.Table, replaces: bool = False) -> Staged | None:
    """Write ``table`` (the rows one write gives ``micro_cluster_versions``, its schema) as a
    snapshot file, not used until :func:`publish_snapshot` names it: it can be written while the
    Delta commit is. ``replaces``: the rows are every row of their segments (a compaction). None
    on an object store or when writing fails (logged)."""
    if not lake.local:
        return None
    try:
        segments = tuple(int(j) for j in np.unique(table.column("segment").to_numpy()))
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
        return Staged(path, table.num_rows, segments, replaces)
    except Exception as exc:  # noqa: BLE001 — a cache: the next reader goes to the Delta table
        log.warning("the snapshot of %s could not be written (%s): the next run reads the Delta table", _TABLE, exc)
        return None


def publish_snapshot(lake: Lake, staged: Staged | Sequence[Staged | None] | None, version: int, digest: str | None,
                     after: list[Part] | None = None) -> bool:
    """Make ``staged`` (one file, or several in write order) the last files of the lake's snapshot
    of the versions table as committed at Delta ``version`` (``digest``: of the sums, or None),
    after the files ``after`` (those of the snapshot the writes appended to; None: the first write
    replaced the table), and remove the files it does not name. A staged compaction takes its
    segments off the files before it. Not when the table has moved past ``version`` already, a
    file is missing or a write staged none (the new files are removed). Returns whether it was
    published."""
    new = list(staged) if isinstance(staged, Sequence) else [staged]
    if not new or any(s is None for s in new):
        for s in new:
            if s is not None:
                s.path.unlink(missing_ok=True)
        return False
    folder = _folder(lake)
    try:
        state = _delta_state(lake)
        parts = _parts_after(after or [], [s for s in new if s is not None])
        if state is None or state[0] != version or not all((folder / p.file).is_file() for p in parts):
            for s in new:
                if s is not None:
                    s.path.unlink(missing_ok=True)
            return False
        meta = {"format": _FORMAT, "version": version, "files": state[1], "digest": digest,
                "parts": [{"file": p.file, "rows": p.rows, "segments": list(p.segments)} for p in parts]}
        tmp = folder / f".{_TABLE}.json.tmp"
        tmp.write_text(json.dumps(meta))
        os.replace(tmp, folder / f"{_TABLE}.json")
        named = {p.file for p in parts}
        for p in folder.iterdir():
            if p.name not in named and (p.name.startswith(("micro_clusters-", f"{_TABLE}-"))
                                        or p.name.endswith(".arrow.tmp") or p.name == "micro_clusters.json"):
                p.unlink(missing_ok=True)
        return True
    except Exception as exc:  # noqa: BLE001 — a cache
        log.warning("the snapshot of %s could not be written (%s): the next run reads the Delta table", _TABLE, exc)
        return False


def _parts_after(after: list[Part], new: list[Staged]) -> list[Part]:
    """The snapshot's parts once the files ``new`` follow ``after``: a compaction takes its
    segments off every earlier part, and a part left with none is dropped."""
    parts = list(after)
    for s in new:
        if s.replaces:
            gone = set(s.segments)
            parts = [Part(p.file, p.rows, tuple(j for j in p.segments if j not in gone)) for p in parts]
        parts.append(Part(s.path.name, s.rows, s.segments))
    return [p for p in parts if p.segments]


def save_snapshot(lake: Lake, table: pa.Table, version: int, digest: str | None,
                  after: list[Part] | None = None) -> bool:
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
        files = [Part(str(p["file"]), int(p["rows"]), tuple(int(j) for j in p["segments"])) for p in meta["parts"]]
        parts = []
        for part in files:
            table = pa.ipc.open_file(pa.memory_map(str(folder / part.file), "r")).read_all()
            if table.num_rows != part.rows or not table.schema.remove_metadata().equals(_file_schema()):
                log.warning("the snapshot of %s does not hold the table's rows or schema: reading the Delta table",
                            _TABLE)
                return None
            parts.append(table)
        return Snapshot(parts, files, meta.get("digest"), int(meta["version"]))
    except Exception as exc:  # noqa: BLE001 — a cache: an unreadable snapshot means a Delta read, logged
        log.warning("the snapshot of %s could not be read (%s): reading the Delta table", _TABLE, exc)
        return None
