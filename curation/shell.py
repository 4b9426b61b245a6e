"""``curation sql``: a DuckDB session over the lake, with every curated table registered as a view.

The Delta tables are exposed through pyarrow datasets (lazy, with projection and filter pushdown),
so the same SQL runs on a laptop lake and a large one, local or on an object store (deltalake reads
the tables with the lake's storage options; ``read_parquet('s3://…')`` works too, through fsspec).
Analyst views shipped in ``sql/views/`` are created on top when present.

The session is read-only unless asked otherwise (``allow_write``): DuckDB may read files under the
lake only (``enable_external_access`` off, ``allowed_directories`` the lake, configuration locked),
and statements that write (COPY … TO, EXPORT, ATTACH, INSTALL/LOAD, …) are refused before they run,
so an analyst cannot damage the lake by accident. A table that cannot be read (a damaged commit
log) does not take the session down: it is registered as a view that fails with the reason, and
every other table and view works.
"""

from __future__ import annotations

import csv
import json
import logging
import sys
from pathlib import Path
from typing import TextIO

import duckdb

from curation import sqlfiles, tables
from curation.errors import CurationError, LakeError
from curation.lake import Lake, in_partition_order

log = logging.getLogger(__name__)

#: what a read-only session runs: queries, and views / in-memory tables of its own
READ_ONLY_STATEMENTS = frozenset({"SELECT", "EXPLAIN", "CREATE", "DROP"})


class QueryError(CurationError):
    """A query of ``curation sql`` failed; the message is DuckDB's."""


def connect_lake(lake_dir: str | Path | Lake, *,
                 allow_write: bool = False) -> tuple[duckdb.DuckDBPyConnection, list[str]]:
    """An in-memory DuckDB connection with the lake's tables registered under their names.

    Read-only unless ``allow_write`` (see the module docstring); :func:`run_query` enforces it."""
    lake = lake_dir if isinstance(lake_dir, Lake) else Lake(lake_dir)
    if not lake.isdir(lake.root):
        raise LakeError(f"no lake at {lake.root}", lake=str(lake.root))
    con = duckdb.connect(":memory:")
    lake.register(con)
    names = []
    for name, schema in tables.SCHEMAS.items():
        try:
            t = lake.delta(name)
            ds = None if t is None else in_partition_order(t.to_pyarrow_dataset())
        except Exception as exc:  # noqa: BLE001 - one unreadable table must not close the others
            err = exc if isinstance(exc, LakeError) else lake.table_error(exc, name, "cannot read")
            log.warning("%s", err)
            _register_unreadable(con, name, schema.empty_table(), str(err))
            names.append(name)
            continue
        # a table this lake has not written yet reads as empty, so queries and views still bind
        con.register(name, schema.empty_table() if ds is None else ds)
        names.append(name)
    for name in tables.RETIRED:      # a lake not written since its layout changed: its table as it is
        try:
            t = lake.delta(name)
        except Exception:  # noqa: BLE001 - an unreadable old table: the view of its replacement stands
            continue
        if t is not None:
            con.register(name, in_partition_order(t.to_pyarrow_dataset()))
            names.append(name)
    views = sqlfiles.sql_dir() / "views"
    pending = sorted(views.glob("*.sql")) if views.is_dir() else []
    while pending:  # views may build on views: create them in dependency order
        failed = []
        for f in pending:
            try:
                con.execute(f"CREATE TEMP VIEW {sqlfiles.quote_ident(f.stem)} AS " + f.read_text())
                names.append(f.stem)
            except duckdb.Error:
                failed.append(f)
        if len(failed) == len(pending):
            break  # what is left cannot bind on this lake
        pending = failed
    if not allow_write:
        root = lake.url.rstrip("/") + "/"
        dirs = [root] if lake.local else [root, root.replace("://", ":///", 1)]  # DuckDB's spelling of fsspec URLs
        con.execute("SET allowed_directories = $dirs", {"dirs": dirs}).fetchall()
        con.execute("SET enable_external_access = false").fetchall()
        con.execute("SET VARIABLE curation_read_only = true").fetchall()  # what run_query checks
        con.execute("SET lock_configuration = true").fetchall()
    return con, names


def _register_unreadable(con: duckdb.DuckDBPyConnection, name: str, empty: object, reason: str) -> None:
    """``name`` as a view with the table's columns that fails with ``reason`` when it is read."""
    hidden = f"__unreadable_{name}"
    con.register(hidden, empty)
    text = "'" + reason.replace("'", "''") + "'"
    con.execute(f"CREATE TEMP VIEW {sqlfiles.quote_ident(name)} AS SELECT u.* FROM "
                f"(SELECT 1 AS one WHERE error({text}) IS NULL) AS f, {sqlfiles.quote_ident(hidden)} AS u").fetchall()


def _check_read_only(con: duckdb.DuckDBPyConnection, query: str) -> None:
    if not con.execute("SELECT coalesce(getvariable('curation_read_only'), false)").fetchall()[0][0]:
        return
    try:
        statements = con.extract_statements(query)
    except duckdb.Error as exc:
        raise QueryError(str(exc).splitlines()[0]) from exc
    for st in statements:
        kind = st.type.name
        if kind not in READ_ONLY_STATEMENTS:
            raise QueryError(f"{kind} statements are refused: curation sql is read-only "
                             "(--allow-write lets it write files, e.g. COPY … TO for exports)")


def run_query(con: duckdb.DuckDBPyConnection, query: str, *, fmt: str = "table", max_rows: int = 40,
              out: TextIO = sys.stdout) -> int:
    """Run one query and print its result; returns the number of rows."""
    _check_read_only(con, query)
    try:
        rel = con.sql(query)
    except duckdb.Error as exc:
        raise QueryError(str(exc).splitlines()[0]) from exc
    if rel is None:  # a statement without a result (SET, CREATE VIEW, …)
        return 0
    try:
        if fmt == "table":
            result = rel.to_arrow_table()
            n = result.num_rows
            out.write(str(con.from_arrow(result.slice(0, max_rows))))
            if n > max_rows:
                out.write(f"({n} rows, {max_rows} shown; --max-rows to see more)\n")
            return n
        rows = rel.fetchall()
        cols = rel.columns
    except duckdb.Error as exc:
        raise QueryError(str(exc).splitlines()[0]) from exc
    if fmt == "csv":
        w = csv.writer(out)
        w.writerow(cols)
        w.writerows(rows)
    else:
        for r in rows:
            out.write(json.dumps(dict(zip(cols, r, strict=True)), default=str) + "\n")
    return len(rows)


def interactive(con: duckdb.DuckDBPyConnection, names: list[str], lake_dir: str | Path | Lake) -> None:
    """A minimal read-eval-print loop: statements end with ';', '.tables' lists, '.quit' leaves."""
    where = lake_dir.url if isinstance(lake_dir, Lake) else Lake(lake_dir).url
    print(f"curation sql on {where} — tables: {', '.join(names) or '(none yet)'}")
    print("End statements with ';'. .tables lists the tables, .quit leaves.")
    buf: list[str] = []
    while True:
        try:
            line = input("... " if buf else "sql> ")
        except EOFError:
            print()
            return
        stripped = line.strip()
        if not buf and stripped in (".quit", ".exit", r"\q"):
            return
        if not buf and stripped == ".tables":
            print("\n".join(names))
            continue
        buf.append(line)
        if stripped.endswith(";"):
            query = "\n".join(buf)
            buf = []
            try:
                run_query(con, query)
            except QueryError as exc:
                print(f"error: {exc}")
