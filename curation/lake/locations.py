"""Locations: a place in (or next to) a lake, as a local :class:`~pathlib.Path` or a remote URL.

Paths of a local lake are :class:`pathlib.Path`; paths of a remote lake are URL strings
(``s3://bucket/prefix/tables/runs``). :func:`join`, :func:`name_of` and :func:`parent_of` work on
either kind; nothing here touches a filesystem.
"""

from __future__ import annotations

import os
import urllib.parse
from pathlib import Path

from curation.errors import LakeError

#: a place in (or next to) a lake: a local path, or the URL of an object on a remote filesystem
Location = Path | str


def is_url(location: object) -> bool:
    """True for the URL of a remote filesystem (``s3://…``); False for local paths and ``file://``."""
    if not isinstance(location, str) or "://" not in location:
        return False
    return location.split("://", 1)[0].lower() not in ("file", "local")


def protocol_of(location: Location) -> str:
    """``'s3'`` for ``s3://…``; ``'file'`` for a local path."""
    return str(location).split("://", 1)[0].lower() if is_url(location) else "file"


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
    """The last component of a path or URL (``'runs'`` for ``s3://b/lake/tables/runs/``)."""
    return str(location).rstrip("/").rsplit("/", 1)[-1] if is_url(location) else Path(location).name


def parent_of(location: Location) -> Location:
    """The folder holding ``location`` (a bucket's root is its own parent)."""
    if is_url(location):
        scheme, rest = str(location).rstrip("/").split("://", 1)
        return f"{scheme}://{rest.rsplit('/', 1)[0]}" if "/" in rest else location
    return Path(location).parent
