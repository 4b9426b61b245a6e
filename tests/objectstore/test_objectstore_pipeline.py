"""The whole job on an ``s3://`` lake (moto's S3 server) gives the same tables as on a local folder.

The same commands run through the command line on a local lake and on an S3 lake: synth (the drive
logs are written to S3), states, cluster, select (the manifest lands on S3), labels from the S3
manifest, sql, retrain, report, and the nightly job. Every curated table must be equal row for row
(sorted; run ids and timestamps aside).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pytest

from curation.cli import main
from curation.lake import Lake
from curation.shell import connect_lake, run_query

SYNTH = ["--vehicles", "2", "--days", "2", "--seed", "3", "--rows", "16000"]
SELECT = ["--budget", "60", "--alpha", "0.5", "--beta", "0.4", "--seed", "1"]
# columns that name a run or a moment: they differ between any two runs
VOLATILE = {"run_id", "params", "timings", "counts", "partitions", "curation_version", "error"}


def cli(*args: str) -> tuple[int, dict[str, Any]]:
    """Run the command line; (exit code, its --json summary)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main([*args, "-q", "--json"])
    lines = [ln for ln in out.getvalue().splitlines() if ln.startswith("{")]
    return code, (json.loads(lines[-1]) if lines else {})


def rows(lake: Lake, name: str) -> pa.Table:
    """A table without its run ids and timestamps, sorted by every plain column."""
    t = lake.read(name)
    t = t.drop_columns([c for c in t.column_names
                        if c in VOLATILE or c.endswith(("_run_id", "_run", "_at"))])
    keys = [f.name for f in t.schema if not (pa.types.is_nested(f.type))]
    return t.sort_by([(k, "ascending") for k in keys])


@dataclass
class Pair:
    local: Lake
    remote: Lake
    out: dict[str, dict[str, dict[str, Any]]]  # lake kind -> command -> JSON summary


@pytest.fixture(scope="module")
def pipelines(s3_server: Any, tmp_path_factory: pytest.TempPathFactory) -> Pair:
    local = tmp_path_factory.mktemp("objectstore") / "lake"
    remote = s3_server.url("pipeline/lake")
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for kind, lake, flags in (("local", str(local), []), ("remote", remote, s3_server.cli())):
        got = out.setdefault(kind, {})
        for command in (["synth", *SYNTH], ["states"], ["cluster"], ["select", *SELECT]):
            code, got[command[0]] = cli(*command, "--lake", lake, *flags)
            assert code == 0, (kind, command, got[command[0]])
        code, got["labels"] = cli("labels", "add", "--lake", lake, "--manifest", got["select"]["manifest_dir"], *flags)
        assert code == 0, got["labels"]
    return Pair(Lake(local), Lake(remote, s3_server.options), out)


def test_drive_logs_and_manifest_land_on_s3(pipelines: Pair, s3_server: Any) -> None:
    remote, local = pipelines.remote, pipelines.local
    files = remote.find(remote.drive_logs)
    assert files and all(u.startswith(s3_server.url("pipeline/lake/drive_logs/date=")) for u in files)
    local_files = sorted(p.relative_to(local.root).as_posix() for p in Path(local.drive_logs).rglob("*.parquet"))
    assert sorted(remote.relative(u) for u in files) == local_files
    for rel in local_files:  # the same Parquet data
        assert remote.read_parquet(remote.path(rel)).equals(local.read_parquet(local.path(rel)))

    sel = pipelines.out["remote"]["select"]
    mdir = sel["manifest_dir"]
    assert mdir.startswith(s3_server.url("pipeline/lake/manifests/"))
    names = sorted(u.rsplit("/", 1)[-1] for u in remote.find(mdir))
    assert names == ["manifest.jsonl", "manifest.parquet", "retrain_job.json", "segments.jsonl",
                     "segments.parquet", "summary.json"]
    m_remote = remote.read_parquet(f"{mdir}/manifest.parquet")
    m_local = local.read_parquet(Path(pipelines.out["local"]["select"]["manifest_dir"]) / "manifest.parquet")
    assert m_remote.num_rows == 60 and m_remote.equals(m_local)
    job = json.loads(remote.read_text(f"{mdir}/retrain_job.json"))
    assert job["manifest"] == f"{mdir}/manifest.parquet" and job["lake"] == remote.url
    jsonl = [json.loads(x) for x in remote.read_text(f"{mdir}/manifest.jsonl").splitlines()]
    assert [r["state_id"] for r in jsonl] == m_remote.column("state_id").to_pylist()
    # nothing was written to a local folder that looks like the URL
    assert not Path("s3:").exists() and not (Path.cwd() / "s3:").exists()


@pytest.mark.parametrize("name", ["trajectory_states", "quarantine", "clusters", "labels", "selections"])
def test_tables_equal_the_local_run(pipelines: Pair, name: str) -> None:
    a, b = rows(pipelines.local, name), rows(pipelines.remote, name)
    if name in ("trajectory_states", "clusters", "labels", "selections"):
        assert a.num_rows > 0
    assert a.schema.equals(b.schema)
    assert a.equals(b), name


def test_runs_and_summaries_match(pipelines: Pair) -> None:
    def steps(lake: Lake) -> list[tuple[str, str]]:
        r = lake.read("runs").sort_by("started_at")
        return list(zip(r.column("command").to_pylist(), r.column("status").to_pylist(), strict=True))

    assert steps(pipelines.remote) == steps(pipelines.local)
    assert [s for s, _ in steps(pipelines.remote)] == ["states", "cluster", "select", "labels add", "tag"]
    lo, re = pipelines.out["local"], pipelines.out["remote"]
    assert re["states"]["counts"] == lo["states"]["counts"]
    assert re["select"]["counts"] == lo["select"]["counts"]
    assert re["labels"]["added"] == lo["labels"]["added"] == 60


def test_sql_on_s3_matches_local(pipelines: Pair, s3_server: Any) -> None:
    queries = [
        "SELECT date, count(*) AS n, round(avg(v), 9) AS v FROM trajectory_states GROUP BY date ORDER BY date",
        "SELECT reason, count(*) AS n FROM selections GROUP BY reason ORDER BY reason",
        # DuckDB sums floats in parallel, in no fixed order: compare means to 9 digits
        "SELECT date, states, novel_states, round(mean_novelty, 9) AS m FROM novelty_over_time ORDER BY date",
        "SELECT cluster_id, size FROM cluster_summary ORDER BY size DESC, cluster_id LIMIT 20",
    ]
    con_l, names_l = connect_lake(pipelines.local)
    con_r, names_r = connect_lake(pipelines.remote)
    assert names_r == names_l
    for q in queries:
        a, b = io.StringIO(), io.StringIO()
        assert run_query(con_r, q, fmt="csv", out=b) == run_query(con_l, q, fmt="csv", out=a)
        assert b.getvalue() == a.getvalue(), q
    # the raw drive logs by URL, through fsspec (no DuckDB extension)
    raw = f"SELECT count(*) FROM read_parquet('{pipelines.remote.url}/drive_logs/*/*/*.parquet')"
    assert con_r.execute(raw).fetchall()[0][0] == pipelines.out["remote"]["states"]["counts"]["rows_read"] > 10_000
    # and the command line
    code, got = cli("sql", "--lake", pipelines.remote.url, *s3_server.cli(), "--format", "json",
                    "SELECT count(*) AS n FROM trajectory_states")
    assert code == 0 and got["rows"] == 1


def test_retrain_writes_model_and_metrics_to_s3(pipelines: Pair, s3_server: Any) -> None:
    pytest.importorskip("torch")
    remote = pipelines.remote
    code, got = cli("retrain", "--lake", remote.url, *s3_server.cli(), "--epochs", "1")
    assert code == 0, got
    assert got["model_dir"] == f"{remote.url}/models/{got['run_id']}"
    assert sorted(u.rsplit("/", 1)[-1] for u in remote.find(got["model_dir"])) == ["model.json", "model.pt"]
    metrics = remote.read("metrics")
    assert metrics.num_rows > 0 and set(metrics.column("run_id").to_pylist()) == {got["run_id"]}


def test_report_writes_to_s3(pipelines: Pair, s3_server: Any) -> None:
    remote = pipelines.remote
    code, got = cli("report", "--lake", remote.url, *s3_server.cli())
    assert code == 0, got
    assert got["report"].startswith(f"{remote.url}/reports/") and got["report"].endswith("/report.html")
    page = remote.read_text(got["report"])
    assert "<h1>curation report — run " in page and remote.url in page


def test_nightly_on_s3_matches_local(s3_server: Any, tmp_path: Path) -> None:
    """Two nights on a local and on an S3 lake: same exit codes, same tables; the lock is an S3 object
    that refuses a live holder and is gone after the run."""
    local, remote = str(tmp_path / "lake"), s3_server.url("nightly/lake")
    codes: dict[str, list[int]] = {}
    for kind, lake, flags in (("local", local, []), ("remote", remote, s3_server.cli())):
        c = codes.setdefault(kind, [])
        synth = ["synth", "--lake", lake, *flags, "--vehicles", "2", "--days", "1", "--rows", "6000", "--seed", "4"]
        assert cli(*synth, "--start", "2024-01-01")[0] == 0
        c.append(cli("nightly", "--lake", lake, *flags)[0])
        c.append(cli("nightly", "--lake", lake, *flags)[0])  # nothing new
        assert cli(*synth, "--start", "2024-01-02")[0] == 0
        c.append(cli("nightly", "--lake", lake, *flags)[0])
    assert codes["remote"] == codes["local"] == [0, 3, 0]
    a, b = Lake(local), Lake(remote, s3_server.options)
    for name in ("trajectory_states", "clusters", "selections"):
        ra, rb = rows(a, name), rows(b, name)
        assert ra.num_rows > 0 and ra.equals(rb), name
    sel = b.read("selections")
    runs = b.read("runs").filter(pc.equal(b.read("runs").column("command"), "nightly"))
    assert len(set(sel.column("run_id").to_pylist())) == 2 and runs.num_rows == 3
    lock = b.path("_curation.lock")
    assert not b.exists(lock)

    # a live holder (this process) keeps a second run out: exit 4, and its lock is left alone
    holder = {"host": socket.gethostname(), "pid": os.getpid(), "run_id": "other",
              "started_at": "2999-01-01T00:00:00+00:00"}
    b.write_text(lock, json.dumps(holder))
    code, got = cli("nightly", "--lake", remote, *s3_server.cli())
    assert code == 4 and "another curation run holds" in got["error"]
    assert json.loads(b.read_text(lock))["run_id"] == "other"
    b.remove(lock)

