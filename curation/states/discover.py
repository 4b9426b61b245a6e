"""Find the drive-log files of a lake, check each file's footer, and fingerprint partitions.

A file that cannot be used is reported as a :class:`FileProblem` (quarantined by the caller) and
never stops the others.
"""

from __future__ import annotations

import datetime as dt
import functools
import hashlib
import os
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from curation.lake import Lake, filesystem_for, is_url, location

REQUIRED = ("log_id", "timestamp_us", "x", "y", "yaw")
OPTIONAL = ("vehicle_id", "speed", "accel", "yaw_rate")
_DATE_RE = re.compile(r"^(\d{4})-(\d{1,2})-(\d{1,2})$")


@dataclass(frozen=True)
class DriveFile:
    """One Parquet file of ``drive_logs/``."""

    path: str  # absolute (a URL such as s3://bucket/lake/drive_logs/... on an object store)
    rel: str  # relative to the lake root, '/'-separated
    date: dt.date
    partition_keys: tuple[tuple[str, str], ...]
    size: int
    mtime_ns: int
    columns: tuple[str, ...] = ()
    num_rows: int = 0
    # range of log_id values in the file (footer statistics); None when the writer kept none
    log_min: str | None = None
    log_max: str | None = None
    # the object store's version of the content (ETag, generation); None on a local disk
    version: str | None = None
    # where the reader scans the rows when that is not ``path``: a local copy whose columns carry
    # the scan names of ``curation.states.columns`` (a file with a column named like one the reader
    # adds, an empty or duplicate name); quarantine records still name ``rel``
    scan_path: str | None = None

    @property
    def read_path(self) -> str:
        return self.scan_path or self.path


@dataclass(frozen=True)
class FileProblem:
    """A file set aside whole, with the reason."""

    rel: str
    date: dt.date | None
    reason: str
    detail: str
    rows: int = 0


@dataclass
class Discovery:
    files: dict[dt.date, list[DriveFile]] = field(default_factory=dict)
    problems: list[FileProblem] = field(default_factory=list)
    ignored: int = 0  # non-data files (_SUCCESS, .crc, hidden)


def parse_date(value: str) -> dt.date | None:
    """Parse a ``date=`` partition value (YYYY-MM-DD, zero padding optional); None if invalid."""
    m = _DATE_RE.match(value.strip())
    if not m:
        return None
    try:
        return dt.date(int(m[1]), int(m[2]), int(m[3]))
    except ValueError:
        return None


def discover(lake: Lake | str | os.PathLike[str], dates: Iterable[dt.date] | None = None) -> Discovery:
    """Walk ``<lake>/drive_logs`` (a folder, or an object-store prefix); group usable files by
    partition date (sorted by path)."""
    if isinstance(lake, Lake) and not lake.local:
        return _discover_remote(lake, dates)
    if not isinstance(lake, Lake) and isinstance(lake, str) and is_url(lake):
        return _discover_remote(Lake(lake), dates)
    lake_root = lake.root if isinstance(lake, Lake) else Path(location(lake))
    root = lake_root / "drive_logs"  # type: ignore[operator]
    wanted = set(dates) if dates is not None else None
    out = Discovery()
    # symlinked folders are followed (a date folder linked in from elsewhere is input like any
    # other); a folder reached twice (a link loop, or two links to one folder) is read once and
    # the second path is quarantined, so no input is skipped without a record
    seen: dict[str, str] = {}
    for dirpath, dirnames, filenames in os.walk(root, followlinks=True):
        real = os.path.realpath(dirpath)
        here = Path(dirpath).relative_to(lake_root).as_posix()
        if real in seen:
            dirnames[:] = []
            out.problems.append(FileProblem(_printable(here) + "/", None, "linked_twice",
                                            f"the same folder as {_printable(seen[real])}/ (a symlink): read there"))
            continue
        seen[real] = here
        dirnames[:] = sorted(d for d in dirnames if not d.startswith((".", "_")))
        for name in sorted(filenames):
            full = Path(dirpath) / name
            rel = full.relative_to(lake_root).as_posix()
            if _printable(rel) != rel:  # a name in another encoding: no reader can be handed it
                if not name.startswith((".", "_")):
                    out.problems.append(FileProblem(
                        _printable(rel), None, "undecodable_path",
                        "the path is not valid UTF-8 (written in another encoding): rename it to read it",
                        _row_count_of_open(full)))
                continue

            def stat(full: Path = full) -> tuple[int, int, str | None]:
                st = full.stat()
                return st.st_size, st.st_mtime_ns, None

            _add(out, str(full), rel, wanted, stat)
    return _sorted(out)


def _discover_remote(lake: Lake, dates: Iterable[dt.date] | None) -> Discovery:
    """``discover`` on an object store: one recursive listing, with sizes and versions."""
    wanted = set(dates) if dates is not None else None
    out = Discovery()
    prefix = str(lake.drive_logs).rstrip("/") + "/"
    for url, info in lake.find(lake.drive_logs).items():
        if not url.startswith(prefix):
            continue
        parts = url[len(prefix):].split("/")
        if any(p.startswith((".", "_")) for p in parts[:-1]):  # hidden folders, as os.walk skips them
            continue
        _add(out, url, "drive_logs/" + "/".join(parts), wanted, functools.partial(_remote_stat, info))
    return _sorted(out)


def _add(out: Discovery, path: str, rel: str, wanted: set[dt.date] | None,
         stat: Callable[[], tuple[int, int, str | None]]) -> None:
    name = rel.rsplit("/", 1)[-1]
    if name.startswith((".", "_")) or name.endswith(".crc"):
        out.ignored += 1
        return
    keys = tuple(
        (key, value) for key, _, value in (part.partition("=") for part in rel.split("/")[1:-1] if "=" in part)
    )
    key_map = dict(keys)
    twice = sorted({k for k, _ in keys if sum(1 for kk, _ in keys if kk == k) > 1})
    if twice:  # date=…/date=…: which one is meant is a guess
        out.problems.append(FileProblem(rel, None, "ambiguous_partition",
                                        f"partition key(s) {twice} appear more than once in the path",
                                        _row_count(path)))
        return
    if "date" not in key_map:
        out.problems.append(FileProblem(rel, None, "no_date_partition", "file is not under date=YYYY-MM-DD/",
                                        _row_count(path)))
        return
    day = parse_date(key_map["date"])
    if day is None:
        out.problems.append(
            FileProblem(rel, None, "bad_partition", f"date={key_map['date']!r} is not YYYY-MM-DD",
                        _row_count(path))
        )
        return
    if wanted is not None and day not in wanted:
        return
    try:
        size, mtime_ns, version = stat()
    except OSError as exc:  # a dangling symlink, a file removed while listing
        out.problems.append(FileProblem(rel, day, "unreadable_file", f"{type(exc).__name__}: {exc}"[:500]))
        return
    out.files.setdefault(day, []).append(
        DriveFile(path, rel, day, keys, size, mtime_ns, version=version)
    )


def _sorted(out: Discovery) -> Discovery:
    for day in out.files:
        out.files[day].sort(key=lambda f: f.rel)
    return out


def _remote_stat(info: dict[str, Any]) -> tuple[int, int, str | None]:
    """(size, modification time in ns, content version) from an fsspec listing entry."""
    size = int(info.get("size") or info.get("Size") or 0)
    when = next((info[k] for k in ("LastModified", "mtime", "updated", "last_modified", "created") if info.get(k)),
                None)
    if isinstance(when, str):
        try:
            when = dt.datetime.fromisoformat(when.replace("Z", "+00:00"))
        except ValueError:
            when = None
    if isinstance(when, dt.datetime):
        mtime_ns = int(when.timestamp() * 1e9)
    elif isinstance(when, (int, float)):
        mtime_ns = int(when * 1e9)
    else:
        mtime_ns = 0
    version = next((str(info[k]).strip('"') for k in ("ETag", "etag", "generation", "md5Hash", "VersionId",
                                                      "version_id") if info.get(k)), None)
    return size, mtime_ns, version


def _read_metadata(path: str) -> pq.FileMetaData:
    """The Parquet footer of a local file or of a URL (through its fsspec filesystem)."""
    if is_url(path):
        with filesystem_for(path).open(path, "rb") as f:
            return pq.read_metadata(f)
    return pq.read_metadata(path)


def _printable(text: str) -> str:
    """``text`` with the undecodable bytes of an OS name (surrogate escapes) as ``\\xNN``."""
    return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


def _row_count_of_open(path: Path) -> int:
    """Rows of a local Parquet file opened by Python (which takes any OS name); 0 if unreadable."""
    try:
        with open(path, "rb") as fh:
            return int(pq.ParquetFile(fh).metadata.num_rows)
    except Exception:  # noqa: BLE001 - any unreadable file counts as 0 rows
        return 0


def _row_count(path: str) -> int:
    """Rows of a Parquet file from its footer; 0 when it is not readable Parquet."""
    try:
        return int(_read_metadata(path).num_rows)
    except Exception:  # noqa: BLE001 - any unreadable file counts as 0 rows
        return 0


_NUMERIC_OR_TEXT = (pa.types.is_integer, pa.types.is_floating, pa.types.is_string, pa.types.is_large_string,
                    pa.types.is_decimal, pa.types.is_dictionary)


def inspect_file(f: DriveFile) -> DriveFile | FileProblem:
    """Read the Parquet footer: corrupt, empty, or missing/mistyped contract columns → a problem."""
    if not f.rel.endswith(".parquet"):
        return FileProblem(f.rel, f.date, "not_parquet", "only *.parquet files are read")
    try:
        meta = _read_metadata(f.path)
        schema = meta.schema.to_arrow_schema()
    except Exception as exc:  # pyarrow raises several types for broken files
        return FileProblem(f.rel, f.date, "corrupt_file", f"{type(exc).__name__}: {exc}"[:500])
    if meta.num_rows == 0:
        return FileProblem(f.rel, f.date, "empty_file", "no rows")
    names = set(schema.names)
    dups = contract_duplicates(schema.names)
    if dups:
        return FileProblem(f.rel, f.date, "duplicate_columns",
                           f"contract column(s) {dups} appear more than once (names compare without case)",
                           rows=meta.num_rows)
    missing = [c for c in REQUIRED if c not in names]
    if missing:
        return FileProblem(f.rel, f.date, "missing_columns", f"missing {missing}", rows=meta.num_rows)
    bad = []
    for c in (*REQUIRED, *OPTIONAL):
        if c in names:
            t = schema.field(c).type
            if not any(pred(t) for pred in _NUMERIC_OR_TEXT):
                bad.append(f"{c}: {t}")
    if bad:
        return FileProblem(f.rel, f.date, "mistyped_columns", "; ".join(bad), rows=meta.num_rows)
    lo, hi = _log_range(meta)
    return replace(f, columns=tuple(schema.names), num_rows=meta.num_rows, log_min=lo, log_max=hi)


def _log_range(meta: pq.FileMetaData) -> tuple[str | None, str | None]:
    """(min, max) of the file's log_id column from its row-group statistics, or (None, None)."""
    try:
        idx = meta.schema.to_arrow_schema().get_field_index("log_id")
        lo = hi = None
        for g in range(meta.num_row_groups):
            st = meta.row_group(g).column(idx).statistics
            if st is None or not st.has_min_max:
                return None, None
            a, b = st.min, st.max
            a = a.decode() if isinstance(a, bytes) else str(a)
            b = b.decode() if isinstance(b, bytes) else str(b)
            lo = a if lo is None or a < lo else lo
            hi = b if hi is None or b > hi else hi
        return lo, hi
    except Exception:  # noqa: BLE001 - statistics are an optimisation only
        return None, None


def shard_files(files: list[DriveFile], shards: int) -> list[list[DriveFile]]:
    """Split files into at most ``shards`` groups that share no log, balanced by rows.

    Files whose log_id ranges overlap stay together (a log split over several files, or copied under
    two dates, is built in one place); without statistics everything is one group.
    """
    if shards <= 1 or len(files) <= 1 or any(f.log_min is None for f in files):
        return [list(files)] if files else []
    order = sorted(files, key=lambda f: (f.log_min, f.log_max))
    comps: list[list[DriveFile]] = []
    hi: str | None = None
    for f in order:
        if comps and hi is not None and f.log_min <= hi:  # type: ignore[operator]
            comps[-1].append(f)
            hi = max(hi, f.log_max)  # type: ignore[type-var]
        else:
            comps.append([f])
            hi = f.log_max
    bins: list[list[DriveFile]] = [[] for _ in range(min(shards, len(comps)))]
    load = [0] * len(bins)
    for comp in sorted(comps, key=lambda c: -sum(f.num_rows for f in c)):
        i = load.index(min(load))
        bins[i].extend(comp)
        load[i] += sum(f.num_rows for f in comp)
    return [sorted(b, key=lambda f: f.rel) for b in bins if b]


def fingerprint(files: Iterable[DriveFile]) -> str:
    """A fingerprint of a partition's files (path, size, mtime; on an object store also the content
    version): changes when a file is rewritten."""
    h = hashlib.sha256()
    for f in sorted(files, key=lambda f: f.rel):
        version = "" if f.version is None else f"\0{f.version}"
        h.update(f"{f.rel}\0{f.size}\0{f.mtime_ns}{version}\n".encode())
    return h.hexdigest()[:24]


def contract_duplicates(columns: Sequence[str]) -> list[str]:
    """Contract columns that a file has twice (also spelled with other case): the file is ambiguous."""
    contract = {c.lower() for c in (*REQUIRED, *OPTIONAL)}
    seen: dict[str, int] = {}
    for c in columns:
        if c.lower() in contract:
            seen[c.lower()] = seen.get(c.lower(), 0) + 1
    return sorted(c for c, n in seen.items() if n > 1)
