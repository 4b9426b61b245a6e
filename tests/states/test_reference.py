"""The DuckDB state builder against an independent numpy implementation of SPEC §2.

The reference sorts each log, interpolates with ``np.interp`` (yaw unwrapped: shortest arc between
consecutive samples) and keeps the keyframes whose 17 grid points are all interpolable. It shares
no code with ``sql/states``; the simulated lake has no jumps, so gaps are the only breaks.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow.dataset as pads

from curation.lake import Lake
from curation.states import StatesConfig, run_states

STEP = 500_000


def reference_states(lake: Path, max_gap_us: int) -> dict[str, dict[str, np.ndarray | float | str]]:
    t = pads.dataset(lake / "drive_logs", format="parquet", partitioning="hive").to_table()
    out: dict[str, dict] = {}
    log_ids = np.asarray(t.column("log_id").to_pylist())
    cols = {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names if c in
            ("timestamp_us", "x", "y", "yaw", "speed", "accel", "yaw_rate")}
    for lid in np.unique(log_ids):
        sel = np.flatnonzero(log_ids == lid)
        order = sel[np.argsort(cols["timestamp_us"][sel])]
        ts = cols["timestamp_us"][order]
        x, y = cols["x"][order], cols["y"][order]
        yaw = np.unwrap(cols["yaw"][order])
        can = "speed" in cols and not np.isnan(np.asarray(cols["speed"][order], dtype=float)).all()
        m0, m1 = -(-ts[0] // STEP), ts[-1] // STEP
        grid = np.arange(m0, m1 + 1) * STEP
        j = np.searchsorted(ts, grid, side="left")  # first sample >= G
        exact = ts[np.minimum(j, len(ts) - 1)] == grid
        gap = ts[np.minimum(j, len(ts) - 1)] - ts[np.maximum(j - 1, 0)]
        ok = exact | ((j > 0) & (j < len(ts)) & (gap <= max_gap_us))
        gx, gy, gyaw = np.interp(grid, ts, x), np.interp(grid, ts, y), np.interp(grid, ts, yaw)
        if can:
            gv = np.interp(grid, ts, np.asarray(cols["speed"][order], float))
            ga = np.interp(grid, ts, np.asarray(cols["accel"][order], float))
            gh = np.interp(grid, ts, np.asarray(cols["yaw_rate"][order], float))
        for k in range(4, len(grid) - 12):
            if not ok[k - 4 : k + 13].all():
                continue
            c, s = np.cos(gyaw[k]), np.sin(gyaw[k])
            dx, dy = gx[k - 4 : k + 13] - gx[k], gy[k - 4 : k + 13] - gy[k]
            fx, fy = c * dx + s * dy, c * dy - s * dx
            if can:
                v, a, h = gv[k], ga[k], gh[k]
            else:
                def signed(i: int, gx: np.ndarray = gx, gy: np.ndarray = gy, gyaw: np.ndarray = gyaw) -> float:
                    ddx, ddy = gx[i] - gx[i - 1], gy[i] - gy[i - 1]
                    sign = -1.0 if ddx * np.cos(gyaw[i]) + ddy * np.sin(gyaw[i]) < 0 else 1.0
                    return sign * np.hypot(ddx, ddy) / 0.5
                v = signed(k)
                a = (signed(k) - signed(k - 1)) / 0.5
                h = (gyaw[k] - gyaw[k - 1]) / 0.5
            out[f"{lid}@{grid[k]}"] = {
                "fut": np.stack([fx[5:], fy[5:]], axis=-1),
                "past": np.stack([fx[:4], fy[:4]], axis=-1),
                "v": v, "a": a, "h": h, "x": gx[k], "y": gy[k],
            }
    return out


def test_sql_states_equal_numpy_reference(sim_lake: Path, tmp_path: Path) -> None:
    lake = tmp_path / "lake"
    shutil.copytree(sim_lake / "drive_logs", lake / "drive_logs")
    cfg = StatesConfig()
    summary = run_states(lake, config=cfg)
    assert summary.counts["rows_quarantined"] == {}  # clean simulated logs: no jumps, no bad rows
    assert summary.counts["gaps"] > 0  # the simulator's dropouts are exercised
    got = Lake(lake).read("trajectory_states")
    ref = reference_states(lake, cfg.max_gap_us)
    ids = got.column("state_id").to_pylist()
    assert len(ids) == len(set(ids))
    assert set(ids) == set(ref)
    n = got.num_rows
    fut = np.asarray(got.column("fut_xy").combine_chunks().flatten().flatten()).reshape(n, 12, 2)
    past = np.asarray(got.column("past_xy").combine_chunks().flatten().flatten()).reshape(n, 4, 2)
    r_fut = np.stack([ref[i]["fut"] for i in ids])
    r_past = np.stack([ref[i]["past"] for i in ids])
    assert np.abs(fut - r_fut).max() < 1e-6
    assert np.abs(past - r_past).max() < 1e-6
    for col in ("v", "a", "h", "x", "y"):
        r = np.array([ref[i][col] for i in ids])
        assert np.abs(got.column(col).to_numpy() - r).max() < 1e-6, col
