"""The lake: its folders, its Delta tables, and one commit per write.

Layout (SPEC §7)::

    <lake>/drive_logs/date=YYYY-MM-DD/...   raw input, Hive-partitioned Parquet
    <lake>/tables/<name>/                   curated Delta Lake tables
    <lake>/manifests/<run_id>/              annotation manifests

A lake is a local folder (a path, or a ``file:///…`` URL) or a URL of any fsspec filesystem
(``s3://bucket/prefix``, ``gs://bucket/prefix``, …). Every file of the lake is reached through
:class:`Lake`: a local lake through the OS (exactly as fast as a plain folder), an object store
through its fsspec filesystem, the Delta tables through deltalake with :attr:`Lake.storage_options`,
and DuckDB scans through :func:`register_filesystems`.

Paths of a local lake are :class:`pathlib.Path`; paths of a remote lake are URL strings
(``s3://bucket/prefix/tables/runs``). ``lake.path(...)`` and :func:`join` build either kind, and the
file methods of :class:`Lake` (``exists``, ``open``, ``find``, ...) accept both.

One module per concern, every name re-exported here (``from curation.lake import Lake, record_run``):

- :mod:`~curation.lake.locations`: paths and URLs as text (``join``, ``parent_of``, ``is_url``, …);
- :mod:`~curation.lake.filesystems`: storage options, the fsspec filesystem of each protocol,
  file operations (:class:`Files`, ``files``), DuckDB registration;
- :mod:`~curation.lake.delta`: reading and writing one Delta table of the contract schemas;
- :mod:`~curation.lake.lake`: :class:`Lake`, which puts the three together for one lake;
- :mod:`~curation.lake.runs`: run ids and the ``runs`` table's records.
"""

from curation.errors import LakeError
from curation.lake.delta import conform, in_partition_order
from curation.lake.filesystems import (
    OBJECT_STORES,
    Files,
    files,
    filesystem,
    filesystem_for,
    normalise_options,
    parse_storage_options,
    register_filesystems,
)
from curation.lake.lake import Lake
from curation.lake.locations import Location, is_url, join, local_path, location, name_of, parent_of, protocol_of
from curation.lake.runs import dumps, new_run_id, record_run

__all__ = [
    "OBJECT_STORES",
    "Files",
    "Lake",
    "LakeError",
    "Location",
    "conform",
    "dumps",
    "files",
    "filesystem",
    "filesystem_for",
    "in_partition_order",
    "is_url",
    "join",
    "local_path",
    "location",
    "name_of",
    "new_run_id",
    "normalise_options",
    "parent_of",
    "parse_storage_options",
    "protocol_of",
    "record_run",
    "register_filesystems",
]
