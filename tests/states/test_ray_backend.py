"""The Ray backend builds exactly the same states as the local one (a local Ray runtime)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from curation.lake import Lake
from curation.states import run_states

ray = pytest.importorskip("ray")


def test_ray_backend_equals_local(sim_lake: Path, tmp_path: Path, ray_runtime: None) -> None:
    local, remote = tmp_path / "local", tmp_path / "ray"
    for d in (local, remote):
        shutil.copytree(sim_lake / "drive_logs", d / "drive_logs")
    a = run_states(local, backend="local")
    b = run_states(remote, backend="ray")
    assert b.counts["shards"] == 2
    for k in ("rows_read", "states", "gaps", "buckets", "logs", "rows_quarantined"):
        assert a.counts[k] == b.counts[k], k
    drop = ["states_run_id"]
    ta = Lake(local).read("trajectory_states").drop_columns(drop).sort_by("state_id")
    tb = Lake(remote).read("trajectory_states").drop_columns(drop).sort_by("state_id")
    assert ta.equals(tb)
