"""Filesystems: storage options, the fsspec filesystem of each protocol, and file operations.

Every file operation goes through :class:`Files`. Folder tests, folder creation and whole-file reads
take one code path, through an fsspec filesystem (fsspec's local one for a local path, which makes
the same OS calls). Opening, Parquet I/O, exclusive creation, removal and uploads keep a direct OS
path for local files: pyarrow reads a local path faster than a file object, ``O_EXCL`` is atomic
where fsspec's local ``mode="create"`` checks then writes, and the OS calls' errors are the ones
callers expect.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import tempfile
import threading
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import pyarrow as pa
import pyarrow.parquet as pq

from curation.errors import LakeError
from curation.lake.locations import Location, is_url, join, protocol_of

log = logging.getLogger("curation.lake")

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

# the fsspec filesystem last opened per protocol, for DuckDB connections that only see file URLs
_FILESYSTEMS: dict[str, Any] = {}
_FS_LOCK = threading.Lock()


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
    make_default(protocol, fs)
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


def local_filesystem() -> Any:
    """fsspec's filesystem of local files (one instance per process: fsspec caches it)."""
    import fsspec

    return fsspec.filesystem("file")


def make_default(protocol: str, fs: Any) -> None:
    """Make ``fs`` the filesystem that code seeing only URLs of ``protocol`` uses (:func:`filesystem_for`)."""
    with _FS_LOCK:
        _FILESYSTEMS[protocol] = fs


def filesystem_for(url: str) -> Any:
    """The fsspec filesystem for a remote URL: the one the last :class:`~curation.lake.Lake` of its
    protocol opened in this process (with that lake's storage options), else one configured from the
    environment (a Ray worker, a file given by URL)."""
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

    ``curation.lake.files`` serves any location; a :class:`~curation.lake.Lake` serves its own URLs
    with its own filesystem (and storage options).
    """

    def _remote(self, location: Location) -> tuple[Any, str] | None:
        """(fsspec filesystem, URL) for a remote location; None for a local one."""
        if not is_url(location):
            return None
        return filesystem_for(str(location)), str(location)

    def _fs_path(self, location: Location) -> tuple[Any, str]:
        """(fsspec filesystem, path) for any location: fsspec's local filesystem for a local one."""
        r = self._remote(location)
        return r if r is not None else (local_filesystem(), os.fspath(location))

    def exists(self, location: Location) -> bool:
        # not fsspec's local exists(), which answers False for any error (a permission error included)
        r = self._remote(location)
        return Path(location).exists() if r is None else bool(r[0].exists(r[1]))

    def isdir(self, location: Location) -> bool:
        fs, path = self._fs_path(location)
        return bool(fs.isdir(path))

    def isfile(self, location: Location) -> bool:
        fs, path = self._fs_path(location)
        return bool(fs.isfile(path))

    def makedirs(self, location: Location) -> None:
        """Create a folder and its parents; nothing to do on an object store."""
        if protocol_of(location) not in OBJECT_STORES:
            fs, path = self._fs_path(location)
            fs.makedirs(path, exist_ok=True)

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
        fs, path = self._fs_path(location)
        return bytes(fs.cat_file(path))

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
        with contextlib.suppress(FileNotFoundError):
            r[0].rm(r[1], recursive=recursive)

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
