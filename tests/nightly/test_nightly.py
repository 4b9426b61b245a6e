"""The nightly job: exit codes, idempotence, the lock, and crash safety (SIGKILL at named points)."""

from __future__ import annotations

import datetime as dt
import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pytest

from curation.cluster.store import read_micro_clusters
from curation.errors import EXIT_NOTHING_NEW, EXIT_OK, ConfigError
from curation.lake import Lake
from curation.nightly import EXIT_LOCKED, LockedError, load_config, run_nightly
from curation.nightly.config import NightlyConfig, SelectSection
from curation.synth import SynthConfig, synthesize
from curation.tagged import tagged_states

CFG = NightlyConfig(select=SelectSection(budget=300, alpha=0.5, beta=0.4, seed=3))


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("night") / "lake"
    synthesize(root, SynthConfig(vehicles=2, days=2, seed=9, rows_target=50_000))
    return root


def copy_lake(src: Path, dst: Path) -> Path:
    shutil.copytree(src / "drive_logs", dst / "drive_logs")
    return dst


def snapshot(lake: Path) -> dict[str, object]:
    """Table content that must not depend on interruptions (run ids and times excluded)."""
    L = Lake(lake)
    st = tagged_states(L).drop_columns(["states_run_id", "tag_run_id"]).sort_by("state_id")
    cl = L.read("clusters").select(["cluster_id", "active", "size", "representative_state_id"]).sort_by("cluster_id")
    sel = sorted(L.read("selections").column("state_id").to_pylist())
    return {"states": st, "clusters": cl, "selections": sel}


def reference_and_copy(logs: Path, tmp_path: Path) -> tuple[Path, Path, Path]:
    """An uninterrupted night on one copy of the logs, a second copy for the interrupted one, and the
    config file (same as CFG) for the CLI."""
    ref = copy_lake(logs, tmp_path / "ref")
    run_nightly(ref, config=CFG)
    cfg = tmp_path / "n.toml"
    cfg.write_text("[select]\nbudget = 300\nalpha = 0.5\nbeta = 0.4\nseed = 3\n")
    return ref, copy_lake(logs, tmp_path / "lake"), cfg


def assert_same_tables(lake: Path, ref: Path) -> None:
    got, want = snapshot(lake), snapshot(ref)
    assert got["states"].equals(want["states"])
    assert got["clusters"].equals(want["clusters"])
    assert got["selections"] == want["selections"]


def test_exit_codes_and_idempotence(logs: Path, tmp_path: Path) -> None:
    lake = copy_lake(logs, tmp_path / "lake")
    first = run_nightly(lake, config=CFG)
    assert first.exit_code == EXIT_OK and first.steps["select"]["selected"] == 300
    before = snapshot(lake)
    versions = {t: Lake(lake).version(t) for t in ("trajectory_states", "clusters", "selections")}
    again = run_nightly(lake, config=CFG)
    assert again.exit_code == EXIT_NOTHING_NEW
    assert {t: Lake(lake).version(t) for t in versions} == versions  # nothing was committed
    after = snapshot(lake)
    assert after["states"].equals(before["states"]) and after["selections"] == before["selections"]
    statuses = [r["status"] for r in Lake(lake).read("runs").sort_by("started_at").to_pylist()
                if r["command"] == "nightly"]
    assert statuses == ["success", "nothing_new"]


def test_lock_refuses_a_live_holder_and_takes_over_a_stale_one(logs: Path, tmp_path: Path) -> None:
    lake = copy_lake(logs, tmp_path / "lake")
    lock = lake / "_curation.lock"
    import datetime as dt

    now = dt.datetime.now(dt.UTC).isoformat()
    lock.write_text(json.dumps({"host": socket.gethostname(), "pid": os.getpid(), "run_id": "other", "started_at": now}))
    with pytest.raises(LockedError, match="another curation run"):
        run_nightly(lake, config=CFG)
    assert not Lake(lake).has_table("trajectory_states")  # refused before doing anything
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    lock.write_text(json.dumps({"host": socket.gethostname(), "pid": dead.pid, "run_id": "dead", "started_at": now}))
    s = run_nightly(lake, config=CFG)
    assert s.exit_code == EXIT_OK and s.steps["stale_lock_taken_over"]["run_id"] == "dead"
    assert not lock.exists()  # released


def test_cli_exit_codes(logs: Path, tmp_path: Path) -> None:
    lake = copy_lake(logs, tmp_path / "lake")
    cfg = tmp_path / "n.toml"
    cfg.write_text("[select]\nbudget = 100\nalpha = 0.5\nbeta = 0.4\n")
    run = lambda *a: subprocess.run([sys.executable, "-m", "curation.cli", "nightly", "--lake", str(lake), *a],  # noqa: E731
                                    capture_output=True, text=True)
    assert run("--config", str(cfg), "-q").returncode == EXIT_OK
    assert run("--config", str(cfg), "-q").returncode == EXIT_NOTHING_NEW
    bad = tmp_path / "bad.toml"
    bad.write_text("[select]\nbudgte = 100\n")
    r = run("--config", str(bad))
    assert r.returncode == 2 and "select.budgte" in r.stderr
    (lake / "_curation.lock").write_text(json.dumps({"host": socket.gethostname(), "pid": os.getpid(),
                                                     "run_id": "x", "started_at": "2999-01-01T00:00:00+00:00"}))
    assert run("-q").returncode == EXIT_LOCKED


def test_config_validation(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[select]\nalpha = 1.5\n")
    with pytest.raises(ConfigError, match="select.alpha"):
        load_config(p)
    p.write_text("[nope]\nx = 1\n")
    with pytest.raises(ConfigError, match=r"unknown section \[nope\]"):
        load_config(p)
    p.write_text("[cluster]\ntau = 8.0\n")
    assert load_config(p).cluster.tau == 8.0
    # the clustering summary's settings (StreamConfig validates them before any stage runs)
    p.write_text("[cluster]\nexact_max_states = 1000\nexact_max_pairs = 0\nresolution = 0.2\nmax_pairs = 5e6\n")
    c = load_config(p).cluster
    assert c.exact_max_states == 1000 and c.exact_max_pairs == 0 and c.resolution == 0.2 and c.max_pairs == 5e6
    assert c.stream_config().radius == 2.0
    for bad in ("exact_max_pairs = -1", "resolution = 0", "resolution = nan", "absorb_cap = 0.5", "max_pairs = -2"):
        p.write_text(f"[cluster]\n{bad}\n")
        with pytest.raises(ConfigError, match=bad.split()[0]):
            load_config(p)
    # the example in the repository loads, with the stage's defaults
    from curation.cluster import StreamConfig

    ex = load_config(Path(__file__).resolve().parents[2] / "jobs" / "nightly.toml").cluster
    assert ex.stream_config() == StreamConfig()


@pytest.mark.parametrize("point", ["states.committed", "cluster.summary_committed", "nightly.before_select",
                                   "select.committed"])
def test_killed_run_is_finished_by_the_rerun(logs: Path, tmp_path: Path, point: str) -> None:
    ref, lake, cfg = reference_and_copy(logs, tmp_path)
    env = dict(os.environ, CURATION_FAILPOINT=point)
    r = subprocess.run([sys.executable, "-m", "curation.cli", "nightly", "--lake", str(lake), "--config", str(cfg),
                        "-q"], env=env, capture_output=True, text=True)
    assert r.returncode == -9, r.stderr  # SIGKILL: no cleanup ran
    # readers see complete versions of every table in the meantime
    for t in ("trajectory_states", "clusters", "selections"):
        if Lake(lake).has_table(t):
            Lake(lake).read(t)
    rerun = run_nightly(lake, config=CFG)  # the stale lock of the killed run is taken over
    assert rerun.exit_code in (EXIT_OK, EXIT_NOTHING_NEW)
    assert_same_tables(lake, ref)


def test_readers_only_see_complete_versions_during_a_run(logs: Path, tmp_path: Path) -> None:
    """Poll trajectory_states from another process's point of view while a nightly run commits."""
    import time

    lake = copy_lake(logs, tmp_path / "lake")
    proc = subprocess.Popen([sys.executable, "-m", "curation.cli", "nightly", "--lake", str(lake), "-q"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    seen: dict[int, int] = {}
    deadline = time.monotonic() + 300
    while proc.poll() is None and time.monotonic() < deadline:
        t = Lake(lake).delta("trajectory_states")
        if t is not None:
            v = t.version()
            data = t.to_pyarrow_dataset().to_table(columns=["state_id"])
            ids = data.column("state_id")
            assert len(set(ids.to_pylist())) == data.num_rows  # never a half-replaced partition
            seen[v] = data.num_rows
        time.sleep(0.05)
    assert proc.wait(timeout=60) == 0, proc.stderr.read() if proc.stderr else ""
    final = Lake(lake).read("trajectory_states")
    assert seen, "the reader never saw the table"
    # every version a reader saw was a complete one: all the states
    assert set(seen.values()) == {final.num_rows}


def test_nightly_end_to_end_with_broken_input(logs: Path, tmp_path: Path) -> None:
    """Several kinds of broken logs at once, and a log id that looks like a path: the night runs,
    every defect is quarantined with its reason, nothing is written outside the lake."""
    import numpy as np
    import pyarrow.parquet as pq

    lake = copy_lake(logs, tmp_path / "sub" / "lake")
    day = lake / "drive_logs" / "date=2024-01-01"
    (day / "corrupt.parquet").write_bytes(b"PAR1 not really")
    (day / "empty.parquet").write_bytes(b"")
    t = np.arange(0, 30, 0.1)
    ts = (1_704_067_200_000_000 + t * 1e6).astype(np.int64)
    evil = pa.table({"log_id": ["../../../escape"] * len(t), "timestamp_us": ts, "x": 10.0 * t, "y": 0.0 * t,
                     "yaw": 0.0 * t})
    pq.write_table(evil, day / "evil.parquet")
    nan_x = pa.table({"log_id": ["nan-log"] * len(t), "timestamp_us": ts, "x": np.where(t < 1, np.nan, t),
                      "y": 0.0 * t, "yaw": 0.0 * t})
    pq.write_table(nan_x, day / "nan.parquet")
    pq.write_table(pa.table({"log_id": ["no-pose"], "timestamp_us": ts[:1]}), day / "missing.parquet")
    before = set(p for p in tmp_path.rglob("*"))
    s = run_nightly(lake, config=CFG)
    assert s.exit_code == EXIT_OK
    q = Lake(lake).read("quarantine").to_pylist()
    reasons = {(r["reason"], r["source_file"]) for r in q}
    rel = "drive_logs/date=2024-01-01/"
    assert ("corrupt_file", rel + "corrupt.parquet") in reasons
    assert ("corrupt_file", rel + "empty.parquet") in reasons or ("empty_file", rel + "empty.parquet") in reasons
    assert ("missing_columns", rel + "missing.parquet") in reasons
    assert sum(r["rows"] for r in q if r["reason"] == "non_finite_pose") == 10
    st = Lake(lake).read("trajectory_states")
    evil_states = [x for x in st.column("log_id").to_pylist() if x == "../../../escape"]
    assert len(evil_states) > 0  # an odd id is data, not a path
    created = set(p for p in tmp_path.rglob("*")) - before
    assert all(lake in p.parents or p == lake for p in created)  # nothing outside the lake folder
    runs = [r for r in Lake(lake).read("runs").to_pylist() if r["command"] == "states"]
    counts = json.loads(runs[-1]["counts"])
    assert counts["rows_quarantined"]["non_finite_pose"] == 10
    assert counts["files_skipped"]["missing_columns"] == 1


@pytest.mark.parametrize("after_s", [1.5, 4.0], ids=["early", "late"])
def test_killed_at_an_arbitrary_moment_is_finished_by_the_rerun(logs: Path, tmp_path: Path, after_s: float) -> None:
    """SIGKILL at a moment not chosen by the code (wherever the run happens to be)."""
    import signal
    import time

    ref, lake, cfg = reference_and_copy(logs, tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "curation.cli", "nightly", "--lake", str(lake), "--config",
                             str(cfg), "-q"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(after_s)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    run_nightly(lake, config=CFG)
    assert_same_tables(lake, ref)


def test_run_ids_sort_in_creation_order(monkeypatch: pytest.MonkeyPatch) -> None:
    # the stages find the newest run by comparing run ids as strings (e.g. the nightly job selects
    # only when states were built after the last selection): two runs in the same second must not
    # sort by their random suffix
    import datetime as dt
    import uuid
    from types import SimpleNamespace

    from curation import lake as lake_mod

    ids = [lake_mod.new_run_id() for _ in range(2000)]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    suffixes = iter(["ffffffff" + "0" * 24, "00000000" + "0" * 24])
    monkeypatch.setattr(uuid, "uuid4", lambda: SimpleNamespace(hex=next(suffixes)))
    now = dt.datetime.now(dt.UTC) + dt.timedelta(seconds=5)
    first, second = lake_mod.new_run_id(now), lake_mod.new_run_id(now)   # same instant, falling suffix
    assert first < second and first.endswith("-ffffffff") and second.endswith("-00000000")


def test_a_night_deletes_the_rewritten_tables_old_files(logs: Path, tmp_path: Path) -> None:
    """The summary's rows (at a compaction), its novelty and clusters are rewritten: the files their
    rewrites replaced are deleted once older than run.keep_hours (0: at once), so the disk does not
    keep a copy of the summary per night; the default keeps a week of versions."""
    from dataclasses import replace

    from deltalake import DeltaTable

    from curation.nightly.config import RunSection

    def files_on_disk(lake: Path, name: str) -> int:
        return len(list((lake / "tables" / name).rglob("*.parquet")))

    lake = copy_lake(logs, tmp_path / "lake")
    keep = replace(CFG, run=RunSection(keep_hours=0), cluster=replace(CFG.cluster, compact_share=0.0))
    days = sorted(p.name.split("=")[1] for p in (logs / "drive_logs").iterdir())
    first = run_nightly(lake, date=dt.date.fromisoformat(days[0]), config=CFG)
    assert first.steps["vacuum"] == {"micro_cluster_versions": 0, "micro_novelty": 0, "clusters": 0}
    second = run_nightly(lake, date=dt.date.fromisoformat(days[1]), config=keep)
    assert second.exit_code == EXIT_OK and second.steps["vacuum"]["micro_cluster_versions"] > 0
    for name in ("micro_cluster_versions", "micro_novelty", "clusters"):
        current = len(DeltaTable(str(lake / "tables" / name)).file_uris())
        assert files_on_disk(lake, name) == current       # only the current version's files are left
    assert read_micro_clusters(Lake(lake)).num_rows > 0
    assert run_nightly(lake, config=keep).exit_code == EXIT_NOTHING_NEW   # nothing new: nothing vacuumed
    # a vacuum counts the files it deleted, not those an earlier one did
    assert {n: Lake(lake).vacuum(n, 0) for n in ("micro_cluster_versions", "micro_novelty", "clusters")} == \
        {"micro_cluster_versions": 0, "micro_novelty": 0, "clusters": 0}
