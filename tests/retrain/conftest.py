"""The retraining tests use the shared small clustered lake of tests/conftest.py."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture
def retrain_lake(tagged_lake: Path) -> Path:
    return tagged_lake


@pytest.fixture
def retrain_lake_src(tagged_lake_src: Path) -> Path:
    return tagged_lake_src
