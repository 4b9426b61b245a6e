"""The lake: its folders, its Delta tables, and one commit per write.

Layout (SPEC §7)::

    <lake>/drive_logs/date=YYYY-MM-DD/...   raw input, Hive-partitioned Parquet
    <lake>/tables/<name>/                   curated Delta Lake tables
    <lake>/manifests/<run_id>/              annotation manifests

A lake is a local folder (a path, or a ``file:///…`` URL) or a URL of any fsspec filesystem
(``s3://bucket/prefix``, ``gs://bucket/prefix``, …). Every file of the lake is reached through
:class:`Lake`: a local lake through the OS directly (exactly as fast as a plain folder), an object
store through its fsspec filesystem, the Delta tables through deltalake with
:attr:`Lake.storage_options`, and DuckDB scans through :func:`register_filesystems`.

Paths of a local lake are :class:`pathlib.Path`; paths of a remote lake are URL strings
(``s3://bucket/prefix/tables/runs``). ``lake.path(...)`` and :func:`join` build either kind, and the
file methods of :class:`Lake` (``exists``, ``open``, ``find``, ...) accept both.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import logging
import os
import re
import shutil
import tempfile
import threading
import urllib.parse
import uuid
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import pyarrow as pa
import pyarrow.parquet as pq
from deltalake import DeltaTable, write_deltalake
from deltalake.exceptions import CommitFailedError, DeltaError, TableNotFoundError

from curation import tables
from curation.errors import LakeError

log = logging.getLogger(__name__)

#: a place in (or next to) a lake: a local path, or the URL of an object on a remote filesystem
Location = Path | str

#: protocols without real folders: creating one is a no-op (a "folder" exists once it holds an object)
OBJECT_STORES = frozenset({"s3", "s3a", "gs", "gcs", "az", "abfs", "abfss", "adl", "oss", "r2"})

#: how to get the fsspec implementation of a protocol
_INSTALL_HINTS = {
    "s3": "pip install 'curation[s3]'", "s3a": "pip install 'curation[s3]'",
    "gs": "pip install gcsfs", "gcs": "pip install gcsfs",
    "az": "pip install adlfs", "abfs": "pip install adlfs", "abfss": "pip install adlfs",
}

#: storage options (deltalake / object_store spelling, upper case) that s3fs takes under another name
_S3FS_OPTIONS = {"AWS_ACCESS_KEY_ID": "key", "AWS_SECRET_ACCESS_KEY": "secret", "AWS_SESSION_TOKEN": "token",
                 "AWS_PROFILE": "profile", "AWS_ENDPOINT_URL": "endpoint_url", "AWS_ENDPOINT_URL_S3": "endpoint_url",
                 "AWS_ENDPOINT": "endpoint_url"}
_REGION_OPTIONS = ("AWS_REGION", "AWS_DEFAULT_REGION")
_UNSAFE_RENAME = "AWS_S3_ALLOW_UNSAFE_RENAME"

# the fsspec filesystem last opened per protocol, for DuckDB connections that only see file URLs
_FILESYSTEMS: dict[str, Any] = {}
_FS_LOCK = threading.Lock()
_WARNED: set[str] = set()


_last_run_time: list[dt.datetime] = []
_run_id_lock = threading.Lock()


def new_run_id(now: dt.datetime | None = None) -> str:
    """A unique run id that sorts in creation order: ``YYYYMMDDTHHMMSS.ffffffZ-<8 hex>`` (UTC).

    The stages compare run ids as strings to find the newest run (e.g. whether states were built
    after the last selection), so the time has microseconds, and within one process a later call
    always gets a later time. (Ids of whole seconds let two runs in the same second sort by their
    random suffix: a nightly run could then skip its selection.)"""
    now = (now or dt.datetime.now(dt.UTC)).astimezone(dt.UTC)
    with _run_id_lock:
        if _last_run_time and now <= _last_run_time[0]:
            now = _last_run_time[0] + dt.timedelta(microseconds=1)
        _last_run_time[:] = [now]
    return now.strftime("%Y%m%dT%H%M%S.%fZ") + "-" + uuid.uuid4().hex[:8]


# ---- locations -------------------------------------------------------------------------------------
def is_url(location: object) -> bool:
    """True for the URL of a remote filesystem (``s3://…``); False for local paths and ``file://``."""
    if not isinstance(location, str) or "://" not in location:
        return False
    return location.split("://", 1)[0].lower() not in ("file", "local")


def protocol_of(location: Location) -> str:
    """``'s3'`` for ``s3://…``; ``'file'`` for a local path."""
    return location.split("://", 1)[0].lower() if is_url(location) else "file"


def local_path(location: str | os.PathLike[str]) -> Path:
    """A local path from a path or a ``file://`` URL (``file:///abs/path``), absolute and resolved."""
    text = os.fspath(location)
    if isinstance(text, str) and "://" in text:
        scheme, rest = text.split("://", 1)
        if scheme.lower() not in ("file", "local"):
            raise LakeError(f"{text} is not a local path")
        if rest.startswith("localhost/"):
            rest = rest[len("localhost"):]
        if not rest.startswith("/"):
            raise LakeError(f"a file:// URL names an absolute path (file:///abs/path), got {text!r}")
        text = urllib.parse.unquote(rest)
    return Path(text).resolve()


def location(value: str | os.PathLike[str]) -> Location:
    """A command-line or API value as a location: a URL stays a string, anything else is a Path."""
    if isinstance(value, str) and is_url(value):
        return value.rstrip("/")
    if isinstance(value, str) and "://" in value:  # file://
        return local_path(value)
    return Path(value)


def join(base: Location, *parts: str) -> Location:
    """``base / part / …`` for a local Path or a URL."""
    if isinstance(base, str) and is_url(base):
        return "/".join([base.rstrip("/"), *(p.strip("/") for p in parts)])
    return Path(base).joinpath(*parts)


def name_of(location: Location) -> str:
    return location.rstrip("/").rsplit("/", 1)[-1] if is_url(location) else Path(location).name


def parent_of(location: Location) -> Location:
    if is_url(location):
        scheme, rest = location.rstrip("/").split("://", 1)
        return f"{scheme}://{rest.rsplit('/', 1)[0]}" if "/" in rest else location
    return Path(location).parent


def normalise_options(options: Mapping[str, Any] | None) -> dict[str, str]:
    """Storage options with upper-case keys and string values (``aws_region`` → ``AWS_REGION``)."""
    out: dict[str, str] = {}
    for k, v in (options or {}).items():
        if not isinstance(k, str) or not k:
            raise LakeError(f"a storage option needs a name, got {k!r}")
        if isinstance(v, bool):
            v = "true" if v else "false"
        out[k.upper()] = str(v)
    return out


def parse_storage_options(pairs: Sequence[str]) -> dict[str, str]:
    """``["KEY=VALUE", …]`` (the ``--storage-option`` flags) → options."""
    out: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise LakeError(f"a storage option is KEY=VALUE, got {pair!r}")
        out[key.strip()] = value
    return normalise_options(out)


def filesystem(protocol: str, options: Mapping[str, str] | None = None) -> Any:
    """The fsspec filesystem of ``protocol`` configured from ``options`` (deltalake spelling) and the
    environment (which s3fs, gcsfs, … read themselves). Errors are one line, with the install hint."""
    import fsspec

    try:
        cls = fsspec.get_filesystem_class(protocol)
    except ValueError:
        raise LakeError(f"unknown storage protocol {protocol!r} (a lake is a folder or a URL such as "
                        "s3://bucket/prefix)") from None
    except ImportError as exc:
        hint = _INSTALL_HINTS.get(protocol, f"install the fsspec implementation for {protocol}://")
        raise LakeError(f"{protocol}:// lakes need a package that is not installed: {hint} ({exc})") from None
    kwargs = _fsspec_kwargs(protocol, normalise_options(options))
    fs = cls(**kwargs)
    with _FS_LOCK:
        _FILESYSTEMS[protocol] = fs
    return fs


def _fsspec_kwargs(protocol: str, options: dict[str, str]) -> dict[str, Any]:
    kwargs: dict[str, Any] = {}
    if protocol in ("s3", "s3a"):
        for key, arg in _S3FS_OPTIONS.items():
            if key in options and arg not in kwargs:
                kwargs[arg] = options[key]
        region = next((options[k] for k in _REGION_OPTIONS if k in options), None)
        region = region or os.environ.get("AWS_DEFAULT_REGION") or os.environ.get("AWS_REGION")
        if region:
            kwargs["client_kwargs"] = {"region_name": region}
    if protocol in OBJECT_STORES:
        # deltalake writes the tables behind fsspec's back: never answer from a stale listing
        kwargs["use_listings_cache"] = False
    return kwargs


def filesystem_for(url: str) -> Any:
    """The fsspec filesystem for a remote URL: the one the last :class:`Lake` of its protocol opened
    in this process (with that lake's storage options), else one configured from the environment
    (a Ray worker, a file given by URL)."""
    proto = protocol_of(url)
    with _FS_LOCK:
        fs = _FILESYSTEMS.get(proto)
    return fs if fs is not None else filesystem(proto)


def register_filesystems(con: Any, paths: Sequence[str]) -> None:
    """Let a DuckDB connection read the remote URLs among ``paths`` (``read_parquet('s3://…')``)
    through fsspec, without a DuckDB extension. Local paths need nothing and cost nothing."""
    protocols = sorted({protocol_of(p) for p in paths if is_url(p)})
    done: set[int] = set()
    for proto in protocols:
        fs = filesystem_for(f"{proto}://")
        if id(fs) in done:
            continue
        done.add(id(fs))
        try:
            con.register_filesystem(fs)
        except Exception as exc:  # noqa: BLE001 - already registered on this connection
            if "already" not in str(exc).lower():
                raise


class Files:
    """File operations on locations: a local Path goes to the OS, a URL to its fsspec filesystem.

    ``curation.lake.files`` serves any location; a :class:`Lake` serves its own URLs with its own
    filesystem (and storage options).
    """

    def _remote(self, location: Location) -> tuple[Any, str] | None:
        """(fsspec filesystem, URL) for a remote location; None for a local one."""
        if not is_url(location):
            return None
        return filesystem_for(str(location)), str(location)

    def exists(self, location: Location) -> bool:
        r = self._remote(location)
        return Path(location).exists() if r is None else bool(r[0].exists(r[1]))

    def isdir(self, location: Location) -> bool:
        r = self._remote(location)
        return Path(location).is_dir() if r is None else bool(r[0].isdir(r[1]))

    def isfile(self, location: Location) -> bool:
        r = self._remote(location)
        return Path(location).is_file() if r is None else bool(r[0].isfile(r[1]))

    def makedirs(self, location: Location) -> None:
        """Create a folder and its parents; nothing to do on an object store."""
        r = self._remote(location)
        if r is None:
            Path(location).mkdir(parents=True, exist_ok=True)
        elif protocol_of(location) not in OBJECT_STORES:
            r[0].makedirs(r[1], exist_ok=True)

    def open(self, location: Location, mode: str = "rb", encoding: str | None = None) -> IO[Any]:
        """Open a file (text modes default to UTF-8). On an object store a written file appears
        whole when it is closed, never partly."""
        if "b" not in mode and encoding is None:
            encoding = "utf-8"
        r = self._remote(location)
        if r is None:
            return open(location, mode, encoding=encoding)  # noqa: SIM115 - the caller closes it
        kwargs = {} if encoding is None else {"encoding": encoding}
        return r[0].open(r[1], mode, **kwargs)  # type: ignore[no-any-return]

    def read_text(self, location: Location) -> str:
        with self.open(location, "r") as f:
            return str(f.read())

    def write_text(self, location: Location, text: str) -> None:
        with self.open(location, "w") as f:
            f.write(text)

    def read_bytes(self, location: Location) -> bytes:
        r = self._remote(location)
        return Path(location).read_bytes() if r is None else bytes(r[0].cat_file(r[1]))

    def read_parquet(self, location: Location, columns: Sequence[str] | None = None) -> pa.Table:
        r = self._remote(location)
        if r is None:
            return pq.read_table(location, columns=columns)
        with r[0].open(r[1], "rb") as f:
            return pq.read_table(f, columns=columns)

    def write_parquet(self, location: Location, table: pa.Table, **kwargs: Any) -> None:
        r = self._remote(location)
        if r is None:
            pq.write_table(table, location, **kwargs)
            return
        with r[0].open(r[1], "wb") as f:
            pq.write_table(table, f, **kwargs)

    def create_exclusive(self, location: Location, data: bytes) -> None:
        """Write a new file, or raise FileExistsError when it exists. Atomic on a local disk and on
        stores with conditional writes (S3, GCS, Azure); elsewhere a check, then a write."""
        r = self._remote(location)
        if r is None:
            fd = os.open(location, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            return
        r[0].pipe_file(r[1], data, mode="create")

    def remove(self, location: Location, recursive: bool = False) -> None:
        """Delete a file (or a folder with ``recursive``); a missing one is not an error."""
        r = self._remote(location)
        if r is None:
            p = Path(location)
            if recursive and p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
            return
        try:
            r[0].rm(r[1], recursive=recursive)
        except FileNotFoundError:
            pass

    def find(self, location: Location) -> dict[str, dict[str, Any]]:
        """Every file under ``location`` (recursively): URL → info (``size``, and the store's own
        keys such as ``LastModified`` and ``ETag``). Remote locations only."""
        r = self._remote(location)
        if r is None:
            raise ValueError("find() lists remote locations; local folders are walked with os.walk")
        fs, url = r
        proto = protocol_of(url)
        out = {}
        for key, info in sorted(fs.find(url, withdirs=False, detail=True).items()):
            if info.get("type", "file") != "file" or key.endswith("/"):
                continue
            out[key if "://" in key else f"{proto}://{key}"] = info
        return out

    def upload(self, folder: Path, target: Location) -> list[str]:
        """Copy the files of a local ``folder`` (recursively) to ``target``; returns their locations."""
        out = []
        for dirpath, _dirs, names in os.walk(folder):
            for n in sorted(names):
                src = Path(dirpath) / n
                dst = join(target, *src.relative_to(folder).parts)
                r = self._remote(dst)
                if r is None:
                    Path(dst).parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(src, dst)
                else:
                    r[0].put_file(str(src), r[1])
                out.append(str(dst))
        return out

    @contextlib.contextmanager
    def local_folder(self, target: Location) -> Iterator[Path]:
        """A local folder for work whose files belong at ``target``: ``target`` itself when it is
        local (created by the work when it writes), else a temporary folder whose files are uploaded
        to ``target`` at the end (also when the work fails, so its logs land in the lake)."""
        if not is_url(target):
            yield Path(target)
            return
        with tempfile.TemporaryDirectory(prefix="curation-") as tmp:
            ok = False
            try:
                yield Path(tmp)
                ok = True
            finally:
                try:
                    self.upload(Path(tmp), target)
                except Exception:
                    if ok:
                        raise
                    log.exception("could not upload %s to %s", tmp, target)



#: file operations on any location (local paths, and URLs with the filesystem their protocol last opened)
files = Files()


class Lake(Files):
    """A lake folder or object-store prefix. Cheap to construct; nothing is read until asked for.

    ``storage_options`` (deltalake / object_store spelling, e.g. ``AWS_ENDPOINT_URL``) complete what
    the environment says; for ``s3://`` the credential, region and endpoint options are handed to
    s3fs too. They are ignored for a local lake.
    """

    def __init__(self, root: str | os.PathLike[str] | Lake, storage_options: Mapping[str, Any] | None = None) -> None:
        if isinstance(root, Lake):
            options = {**(root.options or {}), **normalise_options(storage_options)}
            root = root.root
        else:
            options = normalise_options(storage_options)
        self.root: Location
        if is_url(root):
            proto, rest = str(root).split("://", 1)
            rest = rest.strip("/")
            if not rest:
                raise LakeError(f"a lake URL names a bucket (and a prefix): {proto}://BUCKET/PREFIX, got {root!r}")
            self.protocol = proto.lower()
            self.local = False
            self.root = f"{self.protocol}://{rest}"
            self.options = options
            self._fs: Any = filesystem(self.protocol, options)
            if _UNSAFE_RENAME in options or _UNSAFE_RENAME in os.environ:
                value = options.get(_UNSAFE_RENAME, os.environ.get(_UNSAFE_RENAME, ""))
                if value.lower() == "true" and self.root not in _WARNED:
                    _WARNED.add(self.root)
                    log.warning("%s=true: Delta commits on %s are not protected against concurrent writers",
                                _UNSAFE_RENAME, self.root)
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
            import fsspec

            self._fs = fsspec.filesystem("file")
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
        if name not in tables.SCHEMAS:
            raise LakeError(f"unknown table {name!r}; known: {sorted(tables.SCHEMAS)}", table=name)
        return join(self.tables_dir, name)

    def table_error(self, exc: BaseException, name: str, doing: str) -> LakeError:
        """A failure of deltalake on table ``name`` as one line naming the table (and the commit
        file that does not parse, if that is the cause); other tables are not affected."""
        where = f"{doing} table {name} at {self.table_path(name)}"
        if type(exc).__name__ == "PanicException":
            where += " (deltalake crashed; a failed commit leaves the table as it was: fix the cause, e.g. a full disk, and rerun)"
        bad = _bad_commit_file(self, name)
        if bad is not None:
            where += (f": its commit file {bad} is not valid JSON (truncated or overwritten); "
                      "see 'A damaged table' in jobs/README.md for the recovery")
        err = _store_error(exc, where, self)
        err.table = name
        return err

    def relative(self, location: Location) -> str:
        """``location`` relative to the lake root, '/'-separated."""
        if is_url(location):
            prefix = self.url.rstrip("/") + "/"
            return str(location).removeprefix(prefix)
        return Path(location).relative_to(self.root).as_posix()  # type: ignore[arg-type]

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
        (:func:`filesystem_for`: DuckDB scans of file lists, Parquet footers)."""
        if not self.local:
            with _FS_LOCK:
                _FILESYSTEMS[self.protocol] = self._fs

    def register(self, con: Any) -> None:
        """Let a DuckDB connection read this lake's files by URL (nothing to do for a local lake)."""
        if not self.local:
            self.make_default()
            register_filesystems(con, [self.url])

    # ---- tables ------------------------------------------------------------------------------
    def delta(self, name: str) -> DeltaTable | None:
        """The Delta table, or None when it has never been written."""
        try:
            return DeltaTable(str(self.table_path(name)), storage_options=self.storage_options)
        except TableNotFoundError:
            return None
        except BaseException as exc:
            if not _is_store_failure(exc):
                raise
            raise self.table_error(exc, name, "cannot read") from exc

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
        try:
            ds = in_partition_order(t.to_pyarrow_dataset())
            return ds.to_table(columns=list(columns) if columns else None, filter=filters)
        except BaseException as exc:
            if not _is_store_failure(exc):
                raise
            raise self.table_error(exc, name, "cannot read") from exc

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
        self.makedirs(parent_of(path))
        try:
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
                storage_options=self.storage_options,
            )
        except BaseException as exc:
            if isinstance(exc, CommitFailedError) or not _is_store_failure(exc):
                raise
            raise self.table_error(exc, name, "cannot write") from exc
        v = self.version(name)
        assert v is not None
        return v


def _is_store_failure(exc: BaseException) -> bool:
    """An error of deltalake or of the storage under it: an OSError (disk full, permissions), a
    DeltaError (a log that does not parse), or a panic of its Rust core (pyo3's PanicException, a
    BaseException that carries no more than the panic message)."""
    return isinstance(exc, (OSError, DeltaError)) or type(exc).__name__ == "PanicException"


def _bad_commit_file(lake: Lake, name: str) -> str | None:
    """The newest commit file of table ``name``'s ``_delta_log`` that is not JSON lines (truncated
    by a full disk, overwritten by hand), lake-relative; None when every one parses."""
    log_dir = join(lake.table_path(name), "_delta_log")
    try:
        listed: list[Location] = (sorted(Path(log_dir).glob("*.json")) if lake.local  # type: ignore[arg-type]
                                  else list(lake.find(log_dir)))
    except Exception:  # noqa: BLE001 - naming the file is a courtesy; the error is raised anyway
        return None
    found = [k for k in listed if str(k).endswith(".json") and name_of(k)[:-5].isdigit()]
    for loc in sorted(found, key=lambda k: int(name_of(k)[:-5]), reverse=True):
        try:
            lines = [ln for ln in lake.read_text(loc).splitlines() if ln.strip()]
            actions = [json.loads(ln) for ln in lines]
        except (ValueError, UnicodeDecodeError):
            return lake.relative(loc)
        except OSError:
            return None
        if not actions or not all(isinstance(a, dict) for a in actions):
            return lake.relative(loc)
    return None


_RUST_BACKTRACE = re.compile(r"^(?:\s*\d+: |\s*stack backtrace:|note: run with .RUST_BACKTRACE)", re.MULTILINE | re.IGNORECASE)


def _store_error(exc: BaseException, what: str, lake: Lake) -> LakeError:
    """An object-store error of deltalake as one line (its causes joined, terminal colours dropped)."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))
    # with RUST_BACKTRACE set, deltalake appends the Rust backtrace to its messages: not for users
    text = _RUST_BACKTRACE.split(text, maxsplit=1)[0]
    parts = [ln.strip().lstrip("↳").strip() for ln in text.splitlines()]
    detail = ": ".join(p for p in parts if p)
    return LakeError(f"{what}: {detail}"[:1000], lake=lake.url)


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
