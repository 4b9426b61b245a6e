"""A small clustered lake (≈6.5k states, 4 logs), built once per session and copied per test."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def retrain_lake_src(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from curation.cluster.stage import run_cluster
    from curation.states import run_states
    from curation.synth import SynthConfig, synthesize

    root = tmp_path_factory.mktemp("retrain") / "lake"
    synthesize(root, SynthConfig(vehicles=2, days=2, seed=5, rows_target=60_000))
    run_states(root)
    run_cluster(root)
    return root


@pytest.fixture
def retrain_lake(retrain_lake_src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "lake"
    shutil.copytree(retrain_lake_src / "tables", dst / "tables")
    return dst
