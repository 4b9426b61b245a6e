"""``curation sql``: a DuckDB session over the lake, with every curated table registered as a view.

The Delta tables are exposed through pyarrow datasets (lazy, with projection and filter pushdown),
so the same SQL runs on a laptop lake and a large one, local or on an object store (deltalake reads
the tables with the lake's storage options; ``read_parquet('s3://…')`` works too, through fsspec).
Analyst views shipped in ``sql/views/`` are created on top when present.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path
from typing import TextIO

import duckdb

from curation import sqlfiles, tables
from curation.errors import CurationError, LakeError
from curation.lake import Lake, in_partition_order


class QueryError(CurationError):
    """A query of ``curation sql`` failed; the message is DuckDB's."""


def connect_lake(lake_dir: str | Path | Lake) -> tuple[duckdb.DuckDBPyConnection, list[str]]:
    """An in-memory DuckDB connection with the lake's tables registered under their names."""
    lake = lake_dir if isinstance(lake_dir, Lake) else Lake(lake_dir)
    if not lake.isdir(lake.root):
        raise LakeError(f"no lake at {lake.root}", lake=str(lake.root))
    con = duckdb.connect(":memory:")
    lake.register(con)
    names = []
    for name, schema in tables.SCHEMAS.items():
        t = lake.delta(name)
        if t is None:
            # a table this lake has not written yet reads as empty, so queries and views still bind
            con.register(name, schema.empty_table())
        else:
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
    return con, names


def run_query(con: duckdb.DuckDBPyConnection, query: str, *, fmt: str = "table", max_rows: int = 40,
              out: TextIO = sys.stdout) -> int:
    """Run one query and print its result; returns the number of rows."""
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
