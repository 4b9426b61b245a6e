"""A damaged lake and the analysts' shell: a commit file that does not parse names its table and
file and leaves the other tables usable (the documented recovery works); deltalake panics and Rust
backtraces never reach the user; ``curation sql`` is read-only unless ``--allow-write``."""

from __future__ import annotations

import datetime as dt
import io
import logging
import logging.handlers
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from curation.lake import delta as lake_delta
from curation.cli import main
from curation.errors import LakeError
from curation.lake import Lake
from curation.lake.panics import split_panic_reports
from curation.shell import QueryError, connect_lake, run_query
from curation.states import run_states
from tests.states.test_bad_input import DAY, T0, make_base, put, straight

LOG = "tables/runs/_delta_log"


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small lake after two states runs: runs has versions 0 and 1."""
    root = tmp_path_factory.mktemp("damaged") / "lake"
    make_base(root)
    run_states(root)
    run_states(root)
    assert Lake(root).version("runs") == 1
    return root


@pytest.fixture
def lake(two_runs: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "lake"
    shutil.copytree(two_runs, dst, symlinks=True)
    return dst


DAMAGE = {
    "truncated": lambda b: b[: len(b) // 2],
    "garbage": lambda b: bytes(range(256)) * 4,
    "not_json": lambda b: b"this is not a commit\n",
    "json_but_not_an_object": lambda b: b"[1, 2, 3]\n",
}


@pytest.mark.parametrize("damage", list(DAMAGE), ids=list(DAMAGE))
def test_damaged_latest_commit_names_table_and_file(lake: Path, damage: str, capsys: pytest.CaptureFixture) -> None:
    latest = lake / LOG / "00000000000000000001.json"
    latest.write_bytes(DAMAGE[damage](latest.read_bytes()))
    L = Lake(lake)
    with pytest.raises(LakeError) as err:
        L.read("runs")
    msg = str(err.value)
    assert err.value.table == "runs" and f"{LOG}/00000000000000000001.json" in msg, msg
    assert "\n" not in msg and "<unknown>" not in msg  # one line, no Rust backtrace
    # the other tables stay usable, in Python and in the shell
    n_states = L.read("trajectory_states").num_rows
    assert n_states > 0
    con, names = connect_lake(lake)
    assert "runs" in names
    out = io.StringIO()
    assert run_query(con, "SELECT count(*) AS n FROM trajectory_states", fmt="csv", out=out) == 1
    assert out.getvalue().splitlines()[1] == str(n_states)
    assert run_query(con, "SELECT count(*) FROM quarantine", fmt="csv", out=io.StringIO()) == 1
    with pytest.raises(QueryError, match=r"cannot read table runs .*00000000000000000001\.json"):
        run_query(con, "SELECT * FROM runs", out=io.StringIO())
    # a command that needs the table fails with one line naming it
    capsys.readouterr()
    assert main(["states", "--lake", str(lake), "-q"]) == 1
    err_lines = capsys.readouterr().err.strip().splitlines()
    assert err_lines[-1].startswith("error: ") and "table runs" in err_lines[-1]
    assert not any("backtrace" in ln.lower() or "<unknown>" in ln for ln in err_lines)


def test_recovery_of_a_damaged_latest_commit(lake: Path) -> None:
    """jobs/README.md, 'A damaged table': move the damaged latest commit aside, rerun."""
    latest = lake / LOG / "00000000000000000001.json"
    latest.write_bytes(latest.read_bytes()[:40])
    with pytest.raises(LakeError):
        Lake(lake).read("runs")
    shutil.move(str(latest), lake.parent / "damaged.json")
    assert Lake(lake).read("runs").num_rows == 1  # the table reads at its previous version
    assert main(["states", "--lake", str(lake), "-q"]) == 0
    runs = Lake(lake).read("runs")
    assert runs.num_rows == 2 and set(runs.column("status").to_pylist()) == {"success"}
    doc = (Path(__file__).parents[1] / "jobs" / "README.md").read_text()
    assert "## A damaged table" in doc


class PanicException(BaseException):
    """What pyo3 raises for a panic of deltalake's Rust core (its own class is not importable)."""


def test_a_deltalake_panic_becomes_a_one_line_lake_error(lake: Path, monkeypatch: pytest.MonkeyPatch,
                                                         capsys: pytest.CaptureFixture) -> None:
    def panics(*_a: object, **_k: object) -> None:
        raise PanicException("called `Result::unwrap()` on an `Err` value: No space left on device\n"
                             "stack backtrace:\n   0: <unknown>\n   1: <unknown>")

    monkeypatch.setattr(lake_delta, "write_deltalake", panics)
    with pytest.raises(LakeError, match=r"cannot write table trajectory_states .*deltalake crashed.*No space left on device$"):
        run_states(lake, dates=[dt.date(2024, 1, 1)])
    capsys.readouterr()
    assert main(["states", "--lake", str(lake), "--date", "2024-01-01", "-q"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: cannot write table"), err
    assert Lake(lake).version("runs") == 1  # nothing was committed


#: what Rust's panic hook prints for deltalake's first panic in a process (its second has no note)
PANIC_REPORT = ("\nthread 'tokio-rt-worker' (19468) panicked at /cargo/object_store-0.13.2/src/buffered.rs:369:41:\n"
                "Already shut down\nnote: run with `RUST_BACKTRACE=1` environment variable to display a backtrace\n")


@pytest.fixture
def panic_log(monkeypatch: pytest.MonkeyPatch) -> logging.handlers.BufferingHandler:
    """The records of curation.lake.panics, at debug level, kept from the root logger's handlers
    (which earlier tests' main() pointed at streams that are closed now)."""
    logged = logging.handlers.BufferingHandler(100)
    logger = logging.getLogger("curation.lake.panics")
    monkeypatch.setattr(logger, "propagate", False)
    monkeypatch.setattr(logger, "handlers", [logged])
    monkeypatch.setattr(logger, "level", logging.DEBUG)
    return logged


def test_a_panic_report_is_kept_off_stderr_and_other_output_is_shown(
        lake: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture,
        panic_log: logging.handlers.BufferingHandler) -> None:
    """Output of the Rust core to file descriptor 2 during a write: the panic report is logged at
    debug level only, every other line still reaches stderr (in its order), fd 2 is put back."""
    real_write = lake_delta.write_deltalake
    fd2 = os.fstat(2)

    def warns(*a: object, **k: object) -> None:
        os.write(2, b"a real warning before\n")
        real_write(*a, **k)
        os.write(2, b"a real warning after\n")

    monkeypatch.setattr(lake_delta, "write_deltalake", warns)
    v = Lake(lake).write("runs", Lake(lake).read("runs").slice(0, 1))
    assert v == 2 and capfd.readouterr().err == "a real warning before\na real warning after\n"

    def panics(*_a: object, **_k: object) -> None:
        os.write(2, b"warning: kept\n" + PANIC_REPORT.encode() + b"warning: also kept\n")
        raise PanicException("Already shut down")

    monkeypatch.setattr(lake_delta, "write_deltalake", panics)
    with pytest.raises(LakeError, match="crashed"):
        Lake(lake).write("runs", Lake(lake).read("runs").slice(0, 1))
    assert capfd.readouterr().err == "warning: kept\nwarning: also kept\n"
    assert [r.levelno for r in panic_log.buffer] == [logging.DEBUG]
    assert PANIC_REPORT.strip() in panic_log.buffer[0].getMessage()
    assert (os.fstat(2).st_dev, os.fstat(2).st_ino) == (fd2.st_dev, fd2.st_ino)
    print("after", file=sys.stderr)
    assert capfd.readouterr().err == "after\n"  # fd 2 and pytest's capture work as before
    assert Lake(lake).version("runs") == 2


@pytest.mark.parametrize("text, kept, n", [
    (PANIC_REPORT, "", 1),
    ("x\n" + PANIC_REPORT + "y\n", "x\ny\n", 1),
    # RUST_BACKTRACE=1: a backtrace and its note end the report
    ("thread 'main' panicked at src/lib.rs:1:1:\nboom\nstack backtrace:\n   0: <unknown>\n   1: f\n"
     "             at src/lib.rs:1:1\nnote: Some details are omitted, run with `RUST_BACKTRACE=full` for a verbose "
     "backtrace.\nafter\n", "after\n", 1),
    # a multi-line message ends at the note; a later panic (no note) ends at a blank line
    ("thread '<unnamed>' panicked at a.rs:1:1:\nError {\n\n    kind: Io,\n}\nnote: run with `RUST_BACKTRACE=1` x\n"
     "\nthread '<unnamed>' panicked at b.rs:2:2:\nagain\n\nwarning\n", "\nwarning\n", 2),
    ("thread 'main' panicked at 'old style', src/main.rs:2:5\n", "", 1),
    ("no panic here: thread 'x' panicked at y\n", "no panic here: thread 'x' panicked at y\n", 0),
], ids=["report", "between_lines", "backtrace", "multi_line_then_second", "old_format", "not_at_line_start"])
def test_split_panic_reports(text: str, kept: str, n: int) -> None:
    rest, reports = split_panic_reports(text)
    assert (rest, len(reports)) == (kept, n)
    assert all(r.startswith("thread '") and "panicked at" in r for r in reports)


_THREADS_SCRIPT = """
import logging, os, sys, threading
from curation.lake.panics import quiet_panics
records = []
handler = logging.Handler()
handler.emit = records.append
logging.getLogger("curation").addHandler(handler)
logging.getLogger("curation").setLevel(logging.DEBUG)
inside, leave = threading.Barrier(2), threading.Event()
def job(name):
    with quiet_panics():
        inside.wait(timeout=10)
        os.write(2, f"{name}\\n".encode())
        if name == "first":
            leave.set()
        else:
            leave.wait(timeout=10)
            os.write(2, sys.argv[1].encode())
threads = [threading.Thread(target=job, args=(n,)) for n in ("first", "second")]
for t in threads:
    t.start()
for t in threads:
    t.join(timeout=10)
print(sum("panicked" in r.getMessage() for r in records))
"""


def test_quiet_panics_is_shared_by_threads() -> None:
    """Two threads inside at once: one window, closed (and its output shown) when the last leaves.
    In a fresh interpreter, so that no Rust runtime left by another test can panic into the window."""
    out = subprocess.run([sys.executable, "-c", _THREADS_SCRIPT, PANIC_REPORT], capture_output=True, text=True,
                         timeout=60, env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    assert out.returncode == 0, out.stderr
    assert sorted(out.stderr.splitlines()) == ["first", "second"]
    assert out.stdout.strip() == "1"


@pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_FSIZE as a stand-in for a full disk")
def test_full_disk_gives_one_line_and_no_backtrace(lake: Path) -> None:
    """Writes fail with EFBIG beyond a tiny file-size limit (as they fail with ENOSPC on a full disk)
    and deltalake's Rust core panics: stderr is the one error line, even with RUST_BACKTRACE=1 (no
    panic report, no backtrace), no run is recorded as done, and the rerun with room finishes."""
    put(lake, "drive_logs/date=2024-01-03/vehicle_id=v1/part-00000.parquet",
        straight("d", 60, yaw=0.2, start=T0 + 2 * DAY))  # new input: the run has states to write
    code = ("import resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
            "resource.setrlimit(resource.RLIMIT_FSIZE, (2048, 2048)); "
            "from curation.cli import main; sys.exit(main(sys.argv[1:]))")
    env = {**os.environ, "RUST_BACKTRACE": "1", "PYTHONPATH": str(Path(__file__).parents[1])}
    p = subprocess.run([sys.executable, "-c", code, "states", "--lake", str(lake), "-q"],
                       check=False, capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 1, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: cannot write table "), p.stderr
    assert Lake(lake).version("runs") == 1
    assert main(["states", "--lake", str(lake), "-q"]) == 0
    assert "d" in Lake(lake).read("trajectory_states", columns=["log_id"]).column("log_id").to_pylist()


# ---- the analysts' shell -------------------------------------------------------------------------

REFUSED = {
    "copy_to_outside": "COPY runs TO '{out}/runs.csv'",
    "copy_into_tables": "COPY runs TO '{lake}/tables/runs/x.parquet'",
    "copy_select_to": "COPY (SELECT * FROM trajectory_states) TO '{lake}/drive_logs/x.csv'",
    "export_database": "EXPORT DATABASE '{out}/export'",
    "attach": "ATTACH '{out}/x.duckdb' AS x",
    "install": "INSTALL httpfs",
    "load": "LOAD httpfs",
    "set_external_access": "SET enable_external_access = true",
    "reset_variable": "SET VARIABLE curation_read_only = false",
    "read_outside_the_lake": "SELECT * FROM read_csv('{out}/secret.csv')",
    "second_statement_writes": "SELECT 1; COPY runs TO '{out}/runs.csv'",
}


@pytest.mark.parametrize("query", list(REFUSED.values()), ids=list(REFUSED))
def test_sql_is_read_only_by_default(two_runs: Path, tmp_path: Path, query: str) -> None:
    (tmp_path / "secret.csv").write_text("a\n1\n")
    before = sorted(p for p in two_runs.rglob("*"))
    con, _ = connect_lake(two_runs)
    with pytest.raises(QueryError):
        run_query(con, query.format(out=tmp_path, lake=two_runs), out=io.StringIO())
    assert sorted(p for p in two_runs.rglob("*")) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["secret.csv"]


def test_sql_reads_tables_views_and_the_lakes_files(two_runs: Path) -> None:
    con, _ = connect_lake(two_runs)
    for q in ("SELECT count(*) FROM trajectory_states", "SELECT * FROM cluster_summary",
              f"SELECT count(*) FROM read_parquet('{two_runs}/drive_logs/*/*/*.parquet')",
              "CREATE TEMP VIEW fast AS SELECT * FROM trajectory_states WHERE v > 5",
              "SELECT count(*) FROM fast", "EXPLAIN SELECT * FROM runs", "DESCRIBE runs"):
        run_query(con, q, out=io.StringIO())
    out = io.StringIO()
    run_query(con, f"SELECT count(*) FROM read_parquet('{two_runs}/drive_logs/*/*/*.parquet')", fmt="csv", out=out)
    rows = sum(pq.read_metadata(f).num_rows for f in (two_runs / "drive_logs").rglob("*.parquet"))
    assert out.getvalue().splitlines()[1] == str(rows)


def test_sql_allow_write_exports(two_runs: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    target = tmp_path / "runs.csv"
    assert main(["sql", "--lake", str(two_runs), "-q", f"COPY runs TO '{target}'"]) == 1
    assert "read-only" in capsys.readouterr().err and not target.exists()
    assert main(["sql", "--lake", str(two_runs), "-q", "--allow-write", f"COPY runs TO '{target}'"]) == 0
    assert len(target.read_text().splitlines()) == 3  # header and two runs
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    assert "--allow-write" in readme and "read-only" in readme


def test_sql_read_only_on_an_fsspec_lake_reads_the_lakes_files_only(tmp_path: Path) -> None:
    """A lake on an fsspec filesystem (memory://): its files read, others and writes refused."""
    import fsspec
    import pyarrow as pa

    fs = fsspec.filesystem("memory")
    with fs.open("memory://hostile-lake/drive_logs/x.parquet", "wb") as f:
        pq.write_table(pa.table({"a": [1, 2]}), f)
    with fs.open("memory://elsewhere/y.parquet", "wb") as f:
        pq.write_table(pa.table({"a": [1]}), f)
    fs.makedirs("memory://hostile-lake/tables", exist_ok=True)
    con, _ = connect_lake(Lake("memory://hostile-lake"))
    out = io.StringIO()
    run_query(con, "SELECT count(*) FROM read_parquet('memory://hostile-lake/drive_logs/*.parquet')", fmt="csv", out=out)
    assert out.getvalue().splitlines()[1] == "2"
    with pytest.raises(QueryError, match="disabled by configuration"):
        run_query(con, "SELECT * FROM read_parquet('memory://elsewhere/y.parquet')", out=io.StringIO())
    with pytest.raises(QueryError, match="read-only"):
        run_query(con, "COPY (SELECT 1) TO 'memory://hostile-lake/tables/z.csv'", out=io.StringIO())


def test_a_missing_data_file_names_its_table(lake: Path) -> None:
    """A data file of a table deleted by hand: reading that table names it; the others read."""
    victim = next((lake / "tables" / "trajectory_states").rglob("*.parquet"))
    victim.unlink()
    with pytest.raises(LakeError, match="cannot read table trajectory_states") as err:
        Lake(lake).read("trajectory_states")
    assert err.value.table == "trajectory_states"
    assert Lake(lake).read("runs").num_rows == 2
    con, _ = connect_lake(lake)
    assert run_query(con, "SELECT count(*) FROM runs", out=io.StringIO()) == 1
    with pytest.raises(QueryError):
        run_query(con, "SELECT count(*) FROM trajectory_states", out=io.StringIO())
