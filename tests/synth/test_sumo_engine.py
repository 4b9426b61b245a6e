"""Tests of the SUMO fleet engine (curation.synth.sumo_engine).

The slow tests run a real SUMO (``pip install eclipse-sumo``, or SUMO_HOME / sumo on PATH) and
are skipped without one; the fast ones need no SUMO.
"""

from __future__ import annotations

import datetime as dt
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from curation.errors import InputError
from curation.synth import sumo_engine
from curation.synth.sumo_engine import example_network, find_sumo, simulate_sumo


def _no_sumo(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sumo_engine, "_candidates", lambda: [])


def test_missing_sumo_says_how_to_install(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    _no_sumo(monkeypatch)
    with pytest.raises(InputError, match=r"SUMO not found.*pip install -c constraints.txt 'curation\[sumo\]'"):
        find_sumo()
    net = tmp_path / "net.net.xml"
    net.write_text("<net/>")
    with pytest.raises(InputError, match="curation\\[sumo\\]"):
        simulate_sumo(tmp_path / "lake", net)
    with pytest.raises(InputError, match="curation\\[sumo\\]"):
        example_network(tmp_path / "grid.net.xml")
    assert not (tmp_path / "lake").exists()


@pytest.mark.parametrize("kwargs", [dict(vehicles=0), dict(days=0), dict(hours_per_day=0.0),
                                    dict(hours_per_day=25.0), dict(vehicles=True)])
def test_bad_arguments(tmp_path: Path, kwargs: dict):
    with pytest.raises(InputError):
        simulate_sumo(tmp_path / "lake", tmp_path / "missing.net.xml", **kwargs)


def test_missing_network(tmp_path: Path):
    with pytest.raises(InputError, match="not found"):
        simulate_sumo(tmp_path / "lake", tmp_path / "missing.net.xml")


def _have_sumo() -> bool:
    try:
        find_sumo()
    except InputError:
        return False
    return True


@pytest.mark.slow
def test_simulate_on_example_grid(tmp_path: Path, lake: Path):
    if not _have_sumo():
        pytest.skip("SUMO not installed (pip install eclipse-sumo)")
    from curation.states import run_states

    net = example_network(tmp_path / "grid.net.xml", seed=1)
    assert "<tlLogic" in net.read_text()  # some traffic lights
    start = dt.date(2024, 3, 9)
    s = simulate_sumo(lake, net, vehicles=8, days=2, start=start, seed=5, hours_per_day=0.05)
    assert s.dates == ["2024-03-09", "2024-03-10"]
    assert len(s.files) == 2 and s.logs > 8 and s.rows > 5000
    # about `vehicles` on the road: rows per 0.1-s step over the 180 s of each day
    per_step = s.rows / (2 * 1800)
    assert 3 < per_step < 16, per_step
    for i, f in enumerate(s.files):
        t = pq.read_table(f).to_pydict()
        assert all(log.startswith(f"d{i}-") for log in t["log_id"])
        day0 = dt.datetime.combine(start + dt.timedelta(days=i), dt.time(8), tzinfo=dt.UTC).timestamp() * 1e6
        assert day0 <= min(t["timestamp_us"]) and max(t["timestamp_us"]) <= day0 + 180e6
        assert "accel" in t and "speed" in t

    states = run_states(lake)
    assert states.counts["states"] > 0 and len(states.dates) == 2
    # lane changes are continuous (--lanechange.duration), so none is taken for a teleport
    assert not states.counts["rows_quarantined"].get("position_jump"), states.counts["rows_quarantined"]

    # the same seed gives the same lake
    again = simulate_sumo(tmp_path / "lake2", net, vehicles=8, days=2, start=start, seed=5, hours_per_day=0.05)
    assert again.rows == s.rows and again.logs == s.logs
    assert pq.read_table(again.files[0]).equals(pq.read_table(s.files[0]))


@pytest.mark.slow
def test_found_on_path_or_package():
    if shutil.which("sumo") is None and not _have_sumo():
        pytest.skip("SUMO not installed")
    inst = find_sumo()
    assert inst.sumo.is_file() and inst.netgenerate.is_file() and inst.random_trips.name == "randomTrips.py"
