"""Tests of the fleet simulator (curation.synth)."""

from __future__ import annotations

import dataclasses
import datetime
import math
import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from curation.synth import MANEUVERS, SynthConfig, SynthSummary, synthesize

SMALL = dict(vehicles=3, days=2, start=datetime.date(2024, 3, 9), seed=7, rows_target=9000)


def read_lake(paths) -> dict[str, pa.Table]:
    return {str(Path(p).relative_to(Path(p).parents[3])): pq.read_table(p) for p in paths}


def cols(t: pa.Table) -> dict[str, np.ndarray]:
    return {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> tuple[Path, SynthSummary]:
    lake = tmp_path_factory.mktemp("lake")
    return lake, synthesize(lake, SynthConfig(**SMALL))


@pytest.fixture(scope="module")
def rare(tmp_path_factory) -> dict[str, np.ndarray]:
    """A lake where every drive has a U-turn, a hard brake and reverses out."""
    lake = tmp_path_factory.mktemp("rare")
    cfg = SynthConfig(vehicles=4, days=1, seed=3, drives_per_day_mean=2, drive_minutes_mean=6,
                      drive_minutes_min=3, can_share=1.0, p_u_turn=1.0, p_hard_brake=1.0,
                      p_reverse_parking=1.0)
    s = synthesize(lake, cfg)
    return cols(pa.concat_tables(pq.read_table(p) for p in s.file_paths))


def test_layout_and_schema(small):
    lake, s = small
    files = sorted(str(p.relative_to(lake)) for p in lake.rglob("*.parquet"))
    assert len(files) == s.files == 6 == len(s.file_paths)
    pat = re.compile(r"drive_logs/date=2024-03-(09|10)/vehicle_id=veh000[0-2]/part-00000\.parquet")
    assert all(pat.fullmatch(f) for f in files), files
    base = [("log_id", pa.string()), ("timestamp_us", pa.int64()), ("x", pa.float64()),
            ("y", pa.float64()), ("yaw", pa.float64())]
    can = [("speed", pa.float64()), ("accel", pa.float64()), ("yaw_rate", pa.float64())]
    seen_can = set()
    for f in files:
        sch = pq.read_schema(lake / f)
        got = [(n, sch.field(n).type) for n in sch.names]
        with_can = "speed" in sch.names
        seen_can.add(with_can)
        assert got == base + (can if with_can else []) + [("maneuver", pa.string())]
        assert "vehicle_id" not in sch.names and "date" not in sch.names
    assert seen_can == {True, False}       # about half the vehicles log CAN signals


def test_log_ids_sorting_and_timestamps(small):
    lake, s = small
    all_ids = []
    for p in s.file_paths:
        c = cols(pq.read_table(p))
        vid = re.search(r"vehicle_id=([^/]+)", p).group(1)
        date = re.search(r"date=([0-9-]+)", p).group(1)
        ids = c["log_id"]
        assert all(i.startswith(f"{vid}-{date}-") for i in np.unique(ids))
        order = np.lexsort((c["timestamp_us"], ids))
        assert np.array_equal(order, np.arange(len(ids)))      # sorted by (log_id, timestamp_us)
        for lid in np.unique(ids):
            ts = c["timestamp_us"][ids == lid]
            assert np.all(np.diff(ts) > 0)
            day0 = datetime.datetime.fromisoformat(date).replace(tzinfo=datetime.timezone.utc).timestamp()
            assert day0 * 1e6 <= ts[0] < (day0 + 86400) * 1e6
        all_ids.extend(np.unique(ids))
    assert len(all_ids) == len(set(all_ids)) == s.logs
    assert sum(pq.read_metadata(p).num_rows for p in s.file_paths) == s.rows


def test_rows_target_and_summary(small):
    _, s = small
    assert abs(s.rows - SMALL["rows_target"]) < 0.15 * SMALL["rows_target"]
    assert (s.vehicles, s.dates) == (3, 2)
    assert set(s.maneuver_seconds) == set(MANEUVERS)
    assert sum(s.maneuver_seconds.values()) == pytest.approx(s.rows / 15.0, rel=0.4)
    assert sum(s.maneuver_share().values()) == pytest.approx(1.0)


def test_sampling_rate_and_dropouts(small):
    _, s = small
    for p in s.file_paths:
        c = cols(pq.read_table(p))
        for lid in np.unique(c["log_id"]):
            dt = np.diff(c["timestamp_us"][c["log_id"] == lid]) / 1e6
            med = np.median(dt)
            assert 1 / 20.5 <= med <= 1 / 9.5
            normal = dt[dt < 2.5 * med]
            assert np.all(np.abs(normal - med) < 0.02)        # jitter of a few ms
            gaps = dt[dt >= 2.5 * med]
            assert np.all(gaps <= 5.0 + 2 * med)               # dropouts of at most 5 s


def test_yaw_wrapped_and_consistent_with_motion(small):
    _, s = small
    wrapped_seen = False
    for p in s.file_paths:
        c = cols(pq.read_table(p))
        yaw = c["yaw"]
        assert np.all(yaw > -math.pi) and np.all(yaw <= math.pi)
        wrapped_seen |= bool(np.any(np.abs(np.diff(yaw)) > 5.0))
        for lid in np.unique(c["log_id"]):
            m = c["log_id"] == lid
            x, y, h = c["x"][m], c["y"][m], yaw[m]
            dx, dy = np.diff(x), np.diff(y)
            step = np.hypot(dx, dy)
            moving = step > 0.3
            if moving.sum() < 20:          # a short log that never left its parking lot
                continue
            # heading of travel agrees with yaw (forward) or its opposite (reversing)
            ang = np.arctan2(dy, dx)[moving] - h[:-1][moving]
            c_ = np.abs(np.cos(ang))
            assert np.mean(c_ > 0.95) > 0.97
    assert wrapped_seen


def test_physically_plausible(small):
    _, s = small
    for p in s.file_paths:
        c = cols(pq.read_table(p))
        for lid in np.unique(c["log_id"]):
            m = c["log_id"] == lid
            t = c["timestamp_us"][m] / 1e6
            dt = np.diff(t)
            step = np.hypot(np.diff(c["x"][m]), np.diff(c["y"][m]))
            assert np.all(step / dt < 32.0)                    # <= ~110 km/h, no teleports
            if "speed" in c:
                v = c["speed"][m]
                a = c["accel"][m]
                lab = c["maneuver"][m]
                assert np.all(np.abs(v) < 31.0)
                # displacement consistent with the logged speed
                vmax = np.maximum(np.abs(v[:-1]), np.abs(v[1:]))
                assert np.all(step <= vmax * dt * 1.1 + 0.3)
                assert np.all(step >= np.minimum(np.abs(v[:-1]), np.abs(v[1:])) * dt * 0.85 - 0.3)
                ok = lab != "hard_brake"
                assert np.all(np.abs(a[ok]) < 4.0)
                assert np.all(np.abs(v * c["yaw_rate"][m]) < 4.5)   # lateral acceleration
                # CAN acceleration agrees with the derivative of the speed
                dv = np.diff(v) / dt
                small_gap = dt < 0.2
                assert np.median(np.abs(dv[small_gap] - 0.5 * (a[:-1] + a[1:])[small_gap])) < 0.3


def test_deterministic_and_seed_sensitive(tmp_path, small):
    lake0, s0 = small
    s1 = synthesize(tmp_path / "a", SynthConfig(**SMALL))
    a, b = read_lake(s0.file_paths), read_lake(s1.file_paths)
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].equals(b[k])
    s2 = synthesize(tmp_path / "b", SynthConfig(**{**SMALL, "seed": 8}))
    c = read_lake(s2.file_paths)
    assert not all(a[k].equals(c[k]) for k in a if k in c)


def test_adding_vehicles_keeps_the_others(tmp_path):
    cfg = dict(vehicles=2, days=1, seed=5, rows_target=3000)
    s2 = synthesize(tmp_path / "two", SynthConfig(**cfg))
    s3 = synthesize(tmp_path / "three", SynthConfig(**{**cfg, "vehicles": 3, "rows_target": 4500}))
    a, b = read_lake(s2.file_paths), read_lake(s3.file_paths)
    assert len(b) == 3
    for k in a:
        assert a[k].equals(b[k])


def test_rare_maneuvers_occur_when_raised(rare, tmp_path):
    labels = set(np.unique(rare["maneuver"]))
    assert {"u_turn", "hard_brake", "reverse_parking"} <= labels
    assert rare["accel"].min() < -5.0                              # hard braking beyond 5 m/s^2
    assert rare["speed"].min() < -0.5                              # reversing: negative speed
    assert np.all(rare["speed"][rare["maneuver"] == "reverse_parking"] <= 0.05)
    # and they vanish when switched off
    cfg = SynthConfig(vehicles=4, days=1, seed=3, drives_per_day_mean=2, drive_minutes_mean=6,
                      drive_minutes_min=3, can_share=1.0, p_u_turn=0.0, p_hard_brake=0.0,
                      p_reverse_parking=0.0)
    s = synthesize(tmp_path, cfg)
    c = cols(pa.concat_tables(pq.read_table(p) for p in s.file_paths))
    assert not ({"u_turn", "hard_brake", "reverse_parking"} & set(np.unique(c["maneuver"])))
    assert c["accel"].min() > -4.0 and c["speed"].min() >= -0.1


def test_diverse_behaviour(small):
    _, s = small
    share = s.maneuver_share()
    for m in ("straight", "left_turn", "right_turn", "stopped", "parking"):
        assert share[m] > 0.005, m


def test_progress_callback(tmp_path):
    calls = []
    synthesize(tmp_path, SynthConfig(vehicles=2, days=2, rows_target=2000),
               progress=lambda d, t, w: calls.append((d, t, w)))
    assert [c[:2] for c in calls] == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert all(isinstance(c[2], str) and c[2] for c in calls)


@pytest.mark.parametrize("field,value", [
    ("vehicles", 0), ("days", -1), ("vehicles", 2.5), ("seed", -3), ("rows_target", 0),
    ("log_rate_hz_min", 30.0), ("gps_noise_m", -0.1), ("p_u_turn", 1.5), ("can_share", -0.1),
    ("dropout_s_min", 0.0), ("timestamp_jitter_ms", 50.0), ("grid_blocks", 7),
    ("hard_brake_decel_mps2_min", 2.0), ("start", "2024-01-01"), ("drive_minutes_mean", math.nan),
    ("p_hard_brake", True),
])
def test_config_validation(field, value):
    with pytest.raises(ValueError, match=field):
        SynthConfig(**{field: value})


def test_config_frozen_and_defaults():
    cfg = SynthConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.vehicles = 3
    assert 10 <= cfg.log_rate_hz_min <= cfg.log_rate_hz_max <= 20
    assert cfg.rows_target is None
