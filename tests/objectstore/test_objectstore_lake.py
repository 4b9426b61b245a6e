"""``Lake`` on URLs: ``file://``, configuration from the environment or the nightly config, errors,
the lock and concurrent Delta commits on S3 (moto's server)."""

from __future__ import annotations

import datetime as dt
import json
import socket
import threading
from pathlib import Path
from typing import Any

import pytest

from curation.cli import main
from curation.errors import LakeError
from curation.lake import Lake, join, name_of, parent_of, parse_storage_options
from curation.nightly.config import load_config
from curation.nightly.lock import LakeLock, LockedError


def test_file_url_is_the_local_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "lake"
    url = f"file://{folder}"
    assert Lake(url).root == folder.resolve() and Lake(url).local
    assert Lake(f"file://localhost{folder}").root == folder.resolve()
    assert Lake("file://" + str(folder).replace("/lake", "/l%61ke")).root == folder.resolve()
    assert main(["synth", "--lake", url, "--vehicles", "1", "--days", "1", "--rows", "3000", "-q"]) == 0
    assert sorted(p.name for p in (folder / "drive_logs").iterdir()) == ["date=2024-01-01"]
    assert main(["states", "--lake", url, "-q"]) == 0
    assert main(["cluster", "--lake", url, "-q"]) == 0
    assert main(["select", "--lake", url, "--budget", "5", "--alpha", "0.5", "--beta", "0.5", "-q", "--json"]) == 0
    sel = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert Path(sel["manifest_dir"]).parent == folder / "manifests" and Path(sel["manifest"]).is_file()
    assert Lake(folder).read("trajectory_states").num_rows > 0
    assert main(["sql", "--lake", url, "--format", "csv", "SELECT count(*) AS n FROM selections"]) == 0
    assert capsys.readouterr().out.splitlines() == ["n", "5"]


def test_locations() -> None:
    assert join("s3://b/lake", "tables", "runs") == "s3://b/lake/tables/runs"
    assert join(Path("/x"), "tables") == Path("/x/tables")
    assert parent_of("s3://b/lake/tables") == "s3://b/lake" and parent_of("s3://b") == "s3://b"
    assert name_of("s3://b/lake/m/manifest.parquet") == "manifest.parquet"
    assert parse_storage_options(["aws_region=eu-west-1", "AWS_ENDPOINT_URL=http://h:9000/x=y"]) == {
        "AWS_REGION": "eu-west-1", "AWS_ENDPOINT_URL": "http://h:9000/x=y"}
    with pytest.raises(LakeError, match="KEY=VALUE"):
        parse_storage_options(["nokey"])


def test_bad_lake_urls_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["states", "--lake", "nosuchproto://bucket/lake"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown storage protocol 'nosuchproto'" in err[0]
    with pytest.raises(SystemExit) as exc:  # argparse: a file:// URL must be absolute
        main(["states", "--lake", "file://relative/lake"])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        main(["states", "--lake", str(tmp_path), "--storage-option", "novalue"])
    assert exc.value.code == 2
    with pytest.raises(LakeError, match="names a bucket"):
        Lake("s3://")


def test_missing_filesystem_package_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib

    reg = importlib.import_module("fsspec.registry")  # the module (``fsspec.registry`` is a mapping)
    # as if s3fs were not installed
    monkeypatch.setitem(reg.known_implementations, "s3",
                        {"class": "curation_no_such_module.S3FileSystem", "err": "Install s3fs to access S3"})
    monkeypatch.delitem(reg._registry, "s3", raising=False)
    with pytest.raises(LakeError, match=r"pip install 'curation\[s3\]'") as exc:
        Lake("s3://bucket/lake")
    assert "\n" not in str(exc.value)


def test_storage_options_in_the_nightly_config(tmp_path: Path) -> None:
    cfg_file = tmp_path / "nightly.toml"
    cfg_file.write_text('[select]\nbudget = 10\n[storage]\naws_endpoint_url = "http://127.0.0.1:9"\n'
                        'AWS_ALLOW_HTTP = true\n')
    cfg = load_config(cfg_file)
    assert cfg.storage == {"AWS_ENDPOINT_URL": "http://127.0.0.1:9", "AWS_ALLOW_HTTP": "true"}
    assert cfg.to_dict()["storage"] == ["AWS_ALLOW_HTTP", "AWS_ENDPOINT_URL"]  # names only in `runs`
    cfg_file.write_text('[storage]\nAWS_REGION = ["x"]\n')
    with pytest.raises(Exception, match=r"\[storage\] must be a table"):
        load_config(cfg_file)


def _write_runs_row(lake: Lake, run_id: str) -> None:
    from curation.lake import record_run

    record_run(lake, run_id, "test", "success", dt.datetime.now(dt.UTC))


def test_lake_from_the_environment(s3_server: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """No storage options at all: s3fs, deltalake and DuckDB all take the AWS_* variables (and an
    http:// endpoint allows plain HTTP without AWS_ALLOW_HTTP)."""
    for k, v in s3_server.env().items():
        if k != "AWS_ALLOW_HTTP":
            monkeypatch.setenv(k, v)
    from curation.states import run_states
    from curation.synth import SynthConfig, synthesize

    url = s3_server.url("env/lake")
    synthesize(url, SynthConfig(vehicles=1, days=1, rows_target=3000, seed=2))
    s = run_states(url)
    lake = Lake(url)
    assert lake.storage_options == {"AWS_ALLOW_HTTP": "true"}
    assert s.counts["states"] > 0 and lake.read("trajectory_states").num_rows == s.counts["states"]
    assert lake.isfile(lake.path("tables", "trajectory_states", "_delta_log", "00000000000000000000.json"))


def test_nightly_takes_the_storage_options_of_its_config(s3_server: Any, tmp_path: Path) -> None:
    from curation.nightly import NightlyConfig, run_nightly

    url = s3_server.url("config-only/lake")
    with pytest.raises(LakeError, match=f"no drive logs at {url}/drive_logs"):
        run_nightly(url, config=NightlyConfig(storage=dict(s3_server.options)))


def test_store_errors_are_one_line(s3_server: Any, capsys: pytest.CaptureFixture[str]) -> None:
    lake = Lake("s3://no-such-bucket-here/lake", s3_server.options)
    with pytest.raises(LakeError, match=r"cannot read table runs at s3://no-such-bucket-here/lake/tables/runs: ") as e:
        lake.delta("runs")
    assert "\n" not in str(e.value) and "\x1b" not in str(e.value)
    assert main(["states", "--lake", lake.url, *s3_server.cli()]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: no drive logs at s3://no-such-bucket-here/lake/drive_logs (expected Hive-partitioned "
                   "Parquet under drive_logs/date=YYYY-MM-DD/; `curation synth --lake DIR` generates a demo lake)"]


def test_experiment_on_s3_needs_a_local_out_folder(s3_server: Any, capsys: pytest.CaptureFixture[str]) -> None:
    url = s3_server.url("experiment/lake")
    assert main(["experiment", "--lake", url, *s3_server.cli(), "--quick"]) == 2
    assert "give --out DIR" in capsys.readouterr().err
    assert main(["experiment", "--lake", url, *s3_server.cli(), "--out", s3_server.url("x")]) == 2
    assert "--out must be a local folder" in capsys.readouterr().err


def test_lock_is_create_if_absent_on_s3(s3_server: Any) -> None:
    lake = Lake(s3_server.url("lock/lake"), s3_server.options)
    first = LakeLock(lake, "run-a")
    first.acquire()
    assert json.loads(lake.read_text(first.path))["run_id"] == "run-a"
    with pytest.raises(LockedError, match="another curation run holds"):
        LakeLock(lake, "run-b").acquire()
    first.release()
    assert not lake.exists(first.path)
    # a holder that died on this host is stale: taken over
    lake.write_text(first.path, json.dumps({"host": socket.gethostname(), "pid": 2**22 + 12345, "run_id": "dead",
                                            "started_at": dt.datetime.now(dt.UTC).isoformat()}))
    with LakeLock(lake, "run-c") as lock:
        assert lock.took_over and lock.took_over["run_id"] == "dead"
        assert json.loads(lake.read_text(lock.path))["run_id"] == "run-c"
    assert not lake.exists(first.path)


def test_concurrent_commits_on_s3_lose_nothing(s3_server: Any) -> None:
    """Two writers appending to one table at once: every commit lands (deltalake's conditional put,
    no AWS_S3_ALLOW_UNSAFE_RENAME)."""
    lake = Lake(s3_server.url("concurrent/lake"), s3_server.options)
    _write_runs_row(lake, "seed")
    errors: list[BaseException] = []

    def writer(k: int) -> None:
        try:
            for i in range(4):
                _write_runs_row(Lake(lake.url, s3_server.options), f"w{k}-{i}")
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    runs = lake.read("runs")
    assert runs.num_rows == 9 and lake.version("runs") == 8
    assert sorted(runs.column("run_id").to_pylist()) == sorted(["seed"] + [f"w{k}-{i}" for k in range(2)
                                                                            for i in range(4)])


def test_the_run_log_is_compacted_and_vacuumed_on_s3(s3_server: Any) -> None:
    """The run log's compaction and the vacuum of the files it replaced, on an object store: the
    vacuum counts the files it found there, and a second one finds none."""
    from curation.nightly import compact_small, vacuum_rewritten

    lake = Lake(s3_server.url("compact/lake"), s3_server.options)
    for i in range(5):
        _write_runs_row(lake, f"r{i}")
    assert compact_small(lake, 5) == {"runs": 5}
    assert vacuum_rewritten(lake, 0) == {"runs": 5}
    assert vacuum_rewritten(lake, 0) == {}
    assert sorted(lake.read("runs").column("run_id").to_pylist()) == [f"r{i}" for i in range(5)]
    assert len(lake.delta("runs").file_uris()) == 1


def test_the_centroid_index_round_trips_on_s3(s3_server: Any) -> None:
    """On an object store the index is written in its leaf order through the store's file and
    read back (not mapped): the same answers as the tree it was saved from."""
    import numpy as np

    from curation.cluster.index import Centroids, centroid_index, load_index, save_index, summary_digest

    rng = np.random.default_rng(2)
    lin, w = rng.normal(0, 3, (3000, 27)), rng.integers(1, 5, 3000).astype(np.float64)
    lin *= w[:, None]
    lake = Lake(s3_server.url("index/lake"), s3_server.options)
    built = centroid_index(Centroids(lin, w), leaf_order=False)     # points not in leaf order
    digest = summary_digest(lin, w)
    save_index(lake, built, digest)
    got = load_index(lake, digest, leaf_order=False)
    assert got is not None and not isinstance(got.tree.data, np.memmap)
    assert np.array_equal(got.tree.indices, np.arange(3000)) and np.array_equal(np.asarray(built.tree.data)[got.rows],
                                                                               got.tree.data)
    q = lin[:500] / w[:500, None] + rng.normal(0, 0.2, (500, 27))
    a, b = built.query(q, k=5), got.query(q, k=5)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
