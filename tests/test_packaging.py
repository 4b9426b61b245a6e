"""Package conventions: ``python -m curation``, the version from package metadata, ``py.typed``."""

from __future__ import annotations

import subprocess
import sys
from importlib import metadata
from pathlib import Path

import curation


def test_version_comes_from_the_installed_metadata() -> None:
    assert curation.__version__ == metadata.version("curation")


def test_python_dash_m_curation_prints_help_and_version() -> None:
    out = subprocess.run([sys.executable, "-m", "curation", "--help"], capture_output=True, text=True, check=True)
    assert out.stdout.startswith("usage: curation ")
    assert "nightly" in out.stdout
    ver = subprocess.run([sys.executable, "-m", "curation", "--version"], capture_output=True, text=True, check=True)
    assert ver.stdout.startswith(f"curation {curation.__version__} ")


def test_bad_usage_through_python_dash_m_exits_2() -> None:
    out = subprocess.run([sys.executable, "-m", "curation", "no-such-command"], capture_output=True, text=True)
    assert out.returncode == 2


def test_package_ships_py_typed() -> None:
    assert (Path(curation.__file__).parent / "py.typed").is_file()
