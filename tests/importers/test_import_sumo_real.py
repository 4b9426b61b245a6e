"""End to end with a real SUMO (slow; skipped when SUMO is not installed).

SUMO comes from ``pip install eclipse-sumo`` (binaries under ``sumo.SUMO_HOME``) or a system
install (``sumo`` and ``netgenerate`` on PATH, or ``$SUMO_HOME/bin``). Not a project dependency.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from curation.importers import import_sumo, wrap_angle

pytestmark = pytest.mark.slow


def _sumo_home() -> Path | None:
    """A SUMO installation folder holding bin/sumo and bin/netgenerate, or None."""
    candidates = []
    if os.environ.get("SUMO_HOME"):
        candidates.append(Path(os.environ["SUMO_HOME"]))
    try:
        import sumo  # the eclipse-sumo wheel  # type: ignore[import-not-found]

        candidates.append(Path(sumo.SUMO_HOME))
    except Exception:  # noqa: BLE001 - not installed (or a broken install): try PATH
        pass
    exe = shutil.which("sumo")
    if exe:
        candidates.append(Path(exe).resolve().parent.parent)
    for home in candidates:
        if (home / "bin" / "sumo").is_file() and (home / "bin" / "netgenerate").is_file():
            return home
    return None


ROUTES = """<routes>
    <vType id="car" accel="2.6" decel="4.5" maxSpeed="15"/>
    <flow id="f" type="car" begin="0" end="20" number="6" from="A0B0" to="B1C1"/>
    <flow id="g" type="car" begin="0" end="20" number="4" from="C2B2" to="B1A1"/>
</routes>
"""


def test_sumo_fcd_roundtrip(tmp_path: Path, lake: Path):
    home = _sumo_home()
    if home is None:
        pytest.skip("SUMO not installed (pip install eclipse-sumo)")
    env = dict(os.environ, SUMO_HOME=str(home))
    run = lambda *cmd: subprocess.run(cmd, cwd=tmp_path, env=env, check=True, capture_output=True,  # noqa: E731
                                      text=True, timeout=120)
    run(str(home / "bin" / "netgenerate"), "--grid", "--grid.number", "3", "--grid.length", "100",
        "--default.lanenumber", "1", "-o", "net.net.xml")
    (tmp_path / "routes.rou.xml").write_text(ROUTES)
    run(str(home / "bin" / "sumo"), "-n", "net.net.xml", "-r", "routes.rou.xml", "--end", "120",
        "--step-length", "0.5", "--fcd-output", "fcd.xml", "--fcd-output.acceleration", "--no-step-log")
    fcd = tmp_path / "fcd.xml"
    n_rows = fcd.read_text().count("<vehicle ")
    assert n_rows > 100

    s = import_sumo(fcd, lake, start="2024-05-01T08:00:00Z")
    assert s.rows == n_rows and s.logs == 10 and not s.skipped
    t = pq.read_table(s.files[0]).to_pydict()
    assert list(t) == ["log_id", "timestamp_us", "x", "y", "yaw", "vehicle_id", "speed", "accel"]
    log, ts = np.array(t["log_id"]), np.array(t["timestamp_us"])
    x, y, yaw, v = (np.array(t[c]) for c in ("x", "y", "yaw", "speed"))
    same = log[1:] == log[:-1]
    assert np.all(np.diff(ts)[same] == 500_000)  # 0.5 s steps, sorted per log
    # the angle convention: the heading of the motion matches the imported yaw
    dx, dy = np.diff(x)[same], np.diff(y)[same]
    moving = np.hypot(dx, dy) > 2.0
    err = np.abs(wrap_angle(np.arctan2(dy, dx) - yaw[1:][same]))[moving]
    assert moving.sum() > 50 and np.median(err) < 0.02 and np.mean(err < 0.3) > 0.9
    # speed is m/s: close to the distance covered per step
    dist = np.hypot(dx, dy)[moving] / 0.5
    assert np.median(np.abs(dist - v[1:][same][moving])) < 1.0

    # the CSV that SUMO's own xml2csv.py makes gives the same rows
    xml2csv = home / "tools" / "xml" / "xml2csv.py"
    if xml2csv.is_file():
        run(sys.executable, str(xml2csv), "fcd.xml", "-s", ";", "-o", "fcd.csv")
        s2 = import_sumo(tmp_path / "fcd.csv", tmp_path / "lake2", start="2024-05-01T08:00:00Z")
        assert pq.read_table(s2.files[0]).equals(pq.read_table(s.files[0]))
