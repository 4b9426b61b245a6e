"""The :class:`Lake`: a lake folder or object-store prefix, its paths and its Delta tables."""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
from deltalake import DeltaTable
from deltalake.exceptions import CommitFailedError

from curation import tables
from curation.errors import LakeError
from curation.lake.panics import quiet_panics
from curation.lake.delta import (METADATA_PREFIX, bad_commit_file, conform, is_store_failure, open_table, partition_files,
                                  read_table, store_error, write_table, writer_properties)
from curation.lake.filesystems import (
    Files,
    filesystem,
    local_filesystem,
    make_default,
    normalise_options,
    register_filesystems,
)
from curation.lake.locations import Location, is_url, join, local_path, parent_of, protocol_of

log = logging.getLogger("curation.lake")

_UNSAFE_RENAME = "AWS_S3_ALLOW_UNSAFE_RENAME"
_WARNED: set[str] = set()


class Lake(Files):
    """A lake folder or object-store prefix. Cheap to construct; nothing is read until asked for.

    ``storage_options`` (deltalake / object_store spelling, e.g. ``AWS_ENDPOINT_URL``) complete what
    the environment says; for ``s3://`` the credential, region and endpoint options are handed to
    s3fs too. They are ignored for a local lake.
    """

    def __init__(self, root: str | os.PathLike[str] | Lake, storage_options: Mapping[str, Any] | None = None) -> None:
        options: dict[str, str]
        if isinstance(root, Lake):
            options = {**(root.options or {}), **normalise_options(storage_options)}
            root = root.root
        else:
            options = normalise_options(storage_options)
        self.root: Location
        self.options: dict[str, str]
        self._fs: Any
        if is_url(root):
            proto, rest = str(root).split("://", 1)
            rest = rest.strip("/")
            if not rest:
                raise LakeError(f"a lake URL names a bucket (and a prefix): {proto}://BUCKET/PREFIX, got {root!r}")
            self.protocol = proto.lower()
            self.local = False
            self.root = f"{self.protocol}://{rest}"
            self.options = options
            self._fs = filesystem(self.protocol, options)
            _warn_unsafe_rename(self.root, options)
        else:
            self.protocol = "file"
            self.local = True
            self.root = local_path(root)
            self.options = {}
            self._fs = None

    def __repr__(self) -> str:
        return f"Lake({self.url!r})"

    @property
    def url(self) -> str:
        """The lake as text: its absolute folder, or its URL."""
        return str(self.root)

    @property
    def storage_options(self) -> dict[str, str] | None:
        """What deltalake gets as ``storage_options`` (None: the environment alone).

        An S3 endpoint given as ``http://…`` (a local MinIO or test server) also allows plain HTTP
        (``AWS_ALLOW_HTTP=true``), which deltalake otherwise refuses and s3fs does not ask for."""
        opts = dict(self.options)
        if self.protocol in ("s3", "s3a") and "AWS_ALLOW_HTTP" not in opts and "AWS_ALLOW_HTTP" not in os.environ:
            endpoint = next((v for k in ("AWS_ENDPOINT_URL", "AWS_ENDPOINT_URL_S3", "AWS_ENDPOINT")
                             if (v := opts.get(k) or os.environ.get(k))), "")
            if endpoint.lower().startswith("http://"):
                opts["AWS_ALLOW_HTTP"] = "true"
        return opts or None

    @property
    def fs(self) -> Any:
        """The fsspec filesystem of the lake (fsspec's local filesystem for a local lake)."""
        if self._fs is None:
            self._fs = local_filesystem()
        return self._fs

    # ---- paths -------------------------------------------------------------------------------
    def path(self, *parts: str) -> Location:
        """A location under the lake root."""
        return join(self.root, *parts)

    @property
    def drive_logs(self) -> Location:
        return self.path("drive_logs")

    @property
    def tables_dir(self) -> Location:
        return self.path("tables")

    @property
    def manifests_dir(self) -> Location:
        return self.path("manifests")

    def table_path(self, name: str) -> Location:
        if name not in tables.SCHEMAS and name not in tables.RETIRED:
            raise LakeError(f"unknown table {name!r}; known: {sorted(tables.SCHEMAS)}", table=name)
        return join(self.tables_dir, name)

    def relative(self, location: Location) -> str:
        """``location`` relative to the lake root, '/'-separated."""
        if is_url(location):
            prefix = self.url.rstrip("/") + "/"
            return str(location).removeprefix(prefix)
        return Path(location).relative_to(self.root).as_posix()

    def require_drive_logs(self) -> None:
        if not self.isdir(self.drive_logs):
            raise LakeError(
                f"no drive logs at {self.drive_logs} (expected Hive-partitioned Parquet under "
                "drive_logs/date=YYYY-MM-DD/; `curation synth --lake DIR` generates a demo lake)",
                lake=self.url,
            )

    def _remote(self, location: Location) -> tuple[Any, str] | None:
        if is_url(location) and not self.local and protocol_of(location) == self.protocol:
            return self._fs, str(location)
        return super()._remote(location)

    def make_default(self) -> None:
        """Make this lake's filesystem the one that code seeing only URLs of its protocol uses
        (:func:`~curation.lake.filesystem_for`: DuckDB scans of file lists, Parquet footers)."""
        if not self.local:
            make_default(self.protocol, self._fs)

    def register(self, con: Any) -> None:
        """Let a DuckDB connection read this lake's files by URL (nothing to do for a local lake)."""
        if not self.local:
            self.make_default()
            register_filesystems(con, [self.url])

    # ---- tables ------------------------------------------------------------------------------
    @contextlib.contextmanager
    def _store_errors(self, name: str, doing: str) -> Iterator[None]:
        """deltalake's failures on table ``name`` (storage errors, a log that does not parse, a
        panic of its Rust core) as one-line LakeErrors naming the table; commit conflicts as they are."""
        try:
            yield
        except BaseException as exc:
            if isinstance(exc, CommitFailedError) or not is_store_failure(exc):
                raise
            raise self.table_error(exc, name, doing) from exc

    def table_error(self, exc: BaseException, name: str, doing: str) -> LakeError:
        """A failure of deltalake on table ``name`` as one line naming the table (and the commit
        file that does not parse, if that is the cause); other tables are not affected."""
        where = f"{doing} table {name} at {self.table_path(name)}"
        if type(exc).__name__ == "PanicException":
            where += (" (deltalake crashed; a failed commit leaves the table as it was: fix the cause, e.g. a full "
                      "disk, and rerun)")
        bad = bad_commit_file(self, name)
        if bad is not None:
            where += (f": its commit file {bad} is not valid JSON (truncated or overwritten); "
                      "see 'A damaged table' in jobs/README.md for the recovery")
        err = store_error(exc, where, self.url)
        err.table = name
        return err

    def delta(self, name: str) -> DeltaTable | None:
        """The Delta table, or None when it has never been written."""
        path = self.table_path(name)
        with self._store_errors(name, "cannot read"):
            return open_table(str(path), self.storage_options)

    def has_table(self, name: str) -> bool:
        return self.delta(name) is not None

    def version(self, name: str) -> int | None:
        t = self.delta(name)
        return None if t is None else t.version()

    def last_write(self, name: str) -> tuple[int, dict[str, str]] | None:
        """(version, ``metadata``) of the latest commit of table ``name`` that changed its data: a
        vacuum's commits (VACUUM START / END) only delete files no version still reads, so they are
        passed over. None when the table does not exist or no such commit is in its history."""
        t = self.delta(name)
        if t is None:
            return None
        with self._store_errors(name, "cannot read"):
            for info in t.history(_HISTORY_SCAN):
                if info.get("operation") not in _NO_DATA_CHANGE:
                    meta = {k: str(v) for k, v in info.items() if k.startswith(METADATA_PREFIX)}
                    return int(info["version"]), meta
        return None

    def commit_metadata(self, name: str) -> dict[str, str]:
        """The ``metadata`` the latest data-changing commit of table ``name`` (:meth:`last_write`)
        was written with ({} for none, or when the table does not exist)."""
        last = self.last_write(name)
        return {} if last is None else last[1]

    def read(self, name: str, columns: Sequence[str] | None = None, filters: Any = None,
             dictionary: Sequence[str] = ()) -> pa.Table:
        """Read a whole table (optionally some columns / a pyarrow filter expression; the string
        columns ``dictionary`` dictionary-encoded, :func:`~curation.lake.delta.read_table`).

        A table that was never written reads as an empty table with the contract schema.
        """
        t = self.delta(name)
        with self._store_errors(name, "cannot read"):
            return read_table(t, tables.SCHEMAS.get(name) or tables.RETIRED[name], columns, filters, dictionary)

    def partition_files(self, name: str, column: str) -> pa.Table | None:
        """Table ``name``'s data files (``file``: a path or URL DuckDB reads, after :meth:`register`)
        and their value of partition ``column`` (``value``), or None when the table does not
        exist or its files cannot be listed so (:func:`~curation.lake.delta.partition_files`)."""
        t = self.delta(name)
        if t is None:
            return None
        with self._store_errors(name, "cannot list"):
            return partition_files(t, column)

    def drop(self, name: str) -> None:
        """Delete a retired table (:data:`curation.tables.RETIRED`) once its data lives on in the
        tables that replaced it."""
        if name not in tables.RETIRED:
            raise LakeError(f"only a retired table can be dropped, not {name!r}", table=name)
        path = self.table_path(name)
        if self.exists(path):
            with self._store_errors(name, "cannot delete"):
                self.remove(path, recursive=True)

    def vacuum(self, name: str, keep_hours: int) -> int:
        """Delete the files of table ``name`` that commits replaced more than ``keep_hours`` ago
        (Delta vacuum: versions older than that can no longer be read); returns how many."""
        t = self.delta(name)
        if t is None:
            return 0
        with self._store_errors(name, "cannot vacuum"), quiet_panics():
            # deltalake lists every replaced file past the retention, those an earlier vacuum already
            # deleted too: the count is of the files still there
            due = t.vacuum(retention_hours=int(keep_hours), dry_run=True, enforce_retention_duration=False)
            if not due:
                return 0
            there = self._still_there(self.table_path(name), due)
            t.vacuum(retention_hours=int(keep_hours), dry_run=False, enforce_retention_duration=False)
        return there

    def _still_there(self, table: Location, files: Sequence[str]) -> int:
        """How many of ``files`` (relative to the table's folder) exist: a stat each on a local lake,
        one listing of the folder on an object store."""
        if not is_url(str(table)):
            return sum(Path(table, f).exists() for f in files)
        listed = {k.split("://", 1)[-1] for k in self.find(table)}
        base = str(table).split("://", 1)[-1].rstrip("/")
        return sum(f"{base}/{f.lstrip('/')}" in listed for f in files)

    def compact(self, name: str, min_files: int) -> int:
        """Merge the data files of table ``name`` into one per partition (Delta OPTIMIZE, compact:
        the same rows, not necessarily in their order; the replaced files stay until a :meth:`vacuum`) once it
        holds ``min_files`` or more; returns the files replaced (0: none, or below ``min_files``).
        A table appended a few rows at a time (the run log) is read file by file, and that cost
        then grows with every commit."""
        t = self.delta(name)
        if t is None or min_files <= 0:
            return 0
        with self._store_errors(name, "cannot compact"), quiet_panics():
            if len(t.file_uris()) < min_files:
                return 0
            got = t.optimize.compact(writer_properties=writer_properties(name))
        return int(got.get("numFilesRemoved", 0))

    def write(
        self,
        name: str,
        data: pa.Table,
        *,
        mode: str = "append",
        predicate: str | None = None,
        description: str | None = None,
        metadata: Mapping[str, str] | None = None,
    ) -> int:
        """Write ``data`` to table ``name`` as ONE Delta commit and return the new version.

        ``mode='overwrite'`` with a ``predicate`` replaces only the matching rows (replaceWhere);
        readers see either the old or the new version, never a mix. ``metadata``: string pairs kept
        in the commit's info (:meth:`commit_metadata` reads them back).
        """
        data = conform(data, tables.SCHEMAS[name])
        path = self.table_path(name)
        self.makedirs(parent_of(path))
        # a whole-table overwrite brings a table written before a contract column was added up to date
        old = self.delta(name) if mode == "overwrite" and predicate is None else None
        migrate = old is not None and set(old.schema().to_arrow().names) != set(data.column_names)
        with self._store_errors(name, "cannot write"):
            write_table(str(path), data, name=name, mode=mode, predicate=predicate,
                        partition_by=tables.PARTITION_BY.get(name), description=description,
                        storage_options=self.storage_options, schema_mode="overwrite" if migrate else None,
                        metadata=metadata)
        t = self.delta(name)
        assert t is not None
        v = t.version()
        if v % CHECKPOINT_EVERY == 0 and v:
            _checkpoint(t, name)
        return v


#: a Delta checkpoint (the table's state as one Parquet file) every this many commits: opening a
#: table replays the JSON commits since its last checkpoint, 0.2 ms each (deltalake's own interval,
#: 100, let a table that every night rewrites cost 25-30 ms an open by night 25)
CHECKPOINT_EVERY = 10


def _checkpoint(table: DeltaTable, name: str) -> None:
    """Write a checkpoint of ``table`` at its current version; a failure is logged (it only
    makes opening the table slower)."""
    try:
        with quiet_panics():
            table.create_checkpoint()
    except Exception as exc:  # noqa: BLE001 — an optimisation of reads
        log.warning("no checkpoint of %s at version %s (%s): opening it replays its commits", name,
                    table.version(), exc)


#: Delta operations whose commits change no data a reader sees
_NO_DATA_CHANGE = frozenset({"VACUUM START", "VACUUM END"})
#: commits of a table's history :meth:`Lake.last_write` looks back through, at most
_HISTORY_SCAN = 32


def _warn_unsafe_rename(root: str, options: Mapping[str, str]) -> None:
    """Warn once per lake when Delta commits on S3 are not protected against concurrent writers."""
    if _UNSAFE_RENAME in options or _UNSAFE_RENAME in os.environ:
        value = options.get(_UNSAFE_RENAME, os.environ.get(_UNSAFE_RENAME, ""))
        if value.lower() == "true" and root not in _WARNED:
            _WARNED.add(root)
            log.warning("%s=true: Delta commits on %s are not protected against concurrent writers",
                        _UNSAFE_RENAME, root)
