"""The run log's compaction: a table appended a file per run is merged into one file once it holds
``run.compact_files`` files, without losing a row, also while runs are being recorded."""
from __future__ import annotations

import datetime as dt
import threading
from dataclasses import replace
from pathlib import Path

import pytest

from curation.lake import Lake, new_run_id, record_run
from curation.nightly import compact_small, vacuum_rewritten
from curation.nightly.config import RunSection


def _runs(lake: Lake, n: int) -> list[str]:
    ids = []
    for _ in range(n):
        ids.append(new_run_id())
        record_run(lake, ids[-1], "test", "success", dt.datetime.now(dt.UTC), counts={"n": len(ids)})
    return ids


def _files_on_disk(lake: Lake, name: str) -> int:
    return len(list(Path(str(lake.table_path(name))).glob("*.parquet")))


@pytest.mark.unit
def test_the_run_log_is_compacted_once_it_holds_enough_files(tmp_path: Path) -> None:
    lake = Lake(tmp_path / "lake")
    ids = _runs(lake, 5)
    assert compact_small(lake, 6) == {}                       # below the threshold: untouched
    assert len(lake.delta("runs").file_uris()) == 5
    ids += _runs(lake, 1)
    before = lake.read("runs").sort_by("run_id")
    assert compact_small(lake, 6) == {"runs": 6}
    assert len(lake.delta("runs").file_uris()) == 1
    assert lake.read("runs").sort_by("run_id").equals(before)   # the same rows
    assert sorted(lake.read("runs").column("run_id").to_pylist()) == sorted(ids)
    assert _files_on_disk(lake, "runs") == 7                  # the replaced files wait for the vacuum
    assert vacuum_rewritten(lake, 168) == {}                  # kept for a week (time travel)
    assert vacuum_rewritten(lake, 0) == {"runs": 6}
    assert _files_on_disk(lake, "runs") == 1
    assert vacuum_rewritten(lake, 0) == {}                    # the files it deleted are not counted again
    assert compact_small(lake, 0) == {} and compact_small(lake, 1) == {}   # 0: never; one file: nothing to do


@pytest.mark.unit
def test_runs_recorded_while_the_log_is_compacted_are_kept(tmp_path: Path) -> None:
    lake = Lake(tmp_path / "lake")
    ids = _runs(lake, 30)
    got: list[dict[str, int]] = []
    t = threading.Thread(target=lambda: got.append(compact_small(lake, 16)))
    t.start()
    ids += _runs(lake, 10)
    t.join()
    assert got and got[0].get("runs", 0) >= 30
    assert sorted(lake.read("runs").column("run_id").to_pylist()) == sorted(ids)


def test_a_night_compacts_the_run_log(tmp_path: Path) -> None:
    """A night whose lake's run log holds run.compact_files files compacts it beside the
    selection, and says so."""
    from curation.nightly import run_nightly
    from curation.nightly.config import NightlyConfig, SelectSection
    from curation.synth import SynthConfig, synthesize

    root = tmp_path / "lake"
    synthesize(root, SynthConfig(vehicles=2, days=1, seed=4, rows_target=8_000))
    lake = Lake(root)
    _runs(lake, 20)
    cfg = NightlyConfig(select=SelectSection(budget=50, alpha=0.5, beta=0.4, seed=1))
    s = run_nightly(root, config=replace(cfg, run=RunSection(compact_files=16, keep_hours=0)))
    assert s.steps["compacted"]["runs"] >= 20 and s.steps["vacuum"]["runs"] >= 20
    runs = lake.read("runs")
    assert runs.num_rows >= 24 and len(lake.delta("runs").file_uris()) <= 4   # the night's own records after it
    assert _files_on_disk(lake, "runs") == len(lake.delta("runs").file_uris())
    assert "compacted" not in run_nightly(root, config=cfg).steps               # nothing new, nothing compacted
