"""A small lake after two nights with labels, built once for the report and export tests."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from curation.nightly import NightlyConfig
from curation.nightly.config import SelectSection
from curation.report.demo import two_nights

#: the nightly settings of the small lake (a budget that leaves most states unlabeled)
SMALL_NIGHTS = NightlyConfig(select=SelectSection(budget=150, alpha=0.5, beta=0.4))


@pytest.fixture(scope="session")
def two_nights_src(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("nights") / "lake"
    two_nights(root, rows=24_000, vehicles=3, config=SMALL_NIGHTS, seed=3)
    return root


@pytest.fixture
def two_nights_lake(two_nights_src: Path, tmp_path: Path) -> Path:
    """A private copy of the two-nights lake (tests may write to it)."""
    dst = tmp_path / "lake"
    shutil.copytree(two_nights_src, dst, ignore=shutil.ignore_patterns("_curation.lock"))
    return dst
