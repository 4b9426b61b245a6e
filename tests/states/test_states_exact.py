"""Exact trajectory-states on tiny hand-made logs (SPEC §2): tolerance 1 cm and 1e-3 rad/s."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from curation.lake import Lake
from curation.states import StatesConfig, run_states
from tests.conftest import T0_US, kinematic_log, write_log

STEP_US = 500_000
TOL_M = 0.01
TOL_RATE = 1e-3
HORIZON = 0.5 * np.arange(1, 13)  # s
PAST = 0.5 * np.arange(-4, 0)  # s


def build(lake: Path, cols: dict[str, object], **cfg: float) -> dict[str, np.ndarray]:
    write_log(lake, cols)
    run_states(lake, config=StatesConfig(**cfg))
    t = Lake(lake).read("trajectory_states").sort_by("timestamp_us")
    n = t.num_rows
    return {
        "ts": t.column("timestamp_us").to_numpy(),
        "fut": np.asarray(t.column("fut_xy").combine_chunks().flatten().flatten()).reshape(n, 12, 2),
        "past": np.asarray(t.column("past_xy").combine_chunks().flatten().flatten()).reshape(n, 4, 2),
        "v": t.column("v").to_numpy(),
        "a": t.column("a").to_numpy(),
        "h": t.column("h").to_numpy(),
        "x": t.column("x").to_numpy(),
        "y": t.column("y").to_numpy(),
        "yaw": t.column("yaw").to_numpy(),
        "state_id": np.asarray(t.column("state_id").to_pylist()),
        "source": np.asarray(t.column("kinematics_source").to_pylist()),
    }


def expected_keyframes(sample_ts: np.ndarray) -> np.ndarray:
    """Grid times G whose whole window [G - 2 s, G + 6 s] lies inside the sampled span."""
    first = int(np.ceil((sample_ts.min() + 2_000_000) / STEP_US))
    last = int(np.floor((sample_ts.max() - 6_000_000) / STEP_US))
    return np.arange(first, last + 1, dtype=np.int64) * STEP_US


def regular(duration_s: float, hz: float = 10.0) -> np.ndarray:
    return np.arange(0.0, duration_s + 1e-9, 1.0 / hz)


@pytest.mark.parametrize("with_can", [False, True], ids=["derived", "log-columns"])
def test_straight_line_constant_speed(lake: Path, with_can: bool) -> None:
    cols = kinematic_log("straight", regular(30.0), v0=12.0, yaw0=0.7, with_can=with_can)
    s = build(lake, cols)
    ts = np.asarray(cols["timestamp_us"])
    assert np.array_equal(s["ts"], expected_keyframes(ts))
    fut = np.stack([12.0 * HORIZON, np.zeros(12)], axis=-1)
    past = np.stack([12.0 * PAST, np.zeros(4)], axis=-1)
    assert np.abs(s["fut"] - fut).max() < TOL_M
    assert np.abs(s["past"] - past).max() < TOL_M
    assert np.abs(s["v"] - 12.0).max() < TOL_M
    assert np.abs(s["a"]).max() < TOL_RATE
    assert np.abs(s["h"]).max() < TOL_RATE
    assert np.abs(s["yaw"] - 0.7).max() < TOL_RATE
    assert set(s["source"]) == {"log" if with_can else "derived"}
    assert s["state_id"][0] == f"straight@{s['ts'][0]}"


@pytest.mark.parametrize("omega", [0.2, -0.15], ids=["left", "right"])
def test_constant_yaw_rate_circle(lake: Path, omega: float) -> None:
    v = 10.0
    cols = kinematic_log("circle", regular(40.0), v0=v, yaw_rate=omega, yaw0=-0.4)
    s = build(lake, cols)
    r = v / omega
    theta = omega * HORIZON
    fut = np.stack([r * np.sin(theta), r * (1 - np.cos(theta))], axis=-1)
    assert len(s["ts"]) == len(expected_keyframes(np.asarray(cols["timestamp_us"])))
    assert np.abs(s["fut"] - fut).max() < TOL_M
    assert np.abs(s["h"] - omega).max() < TOL_RATE
    # finite-difference speed is the chord over the previous keyframe
    chord_v = 2 * abs(r) * np.sin(abs(omega) * 0.25) / 0.5
    assert np.abs(s["v"] - chord_v).max() < TOL_M
    # keyframe positions lie on the circle
    t_kf = (s["ts"] - T0_US) / 1e6
    yaw = -0.4 + omega * t_kf
    x = 1000.0 + r * (np.sin(yaw) - np.sin(-0.4))
    y = 2000.0 - r * (np.cos(yaw) - np.cos(-0.4))
    assert np.abs(s["x"] - x).max() < TOL_M and np.abs(s["y"] - y).max() < TOL_M


@pytest.mark.parametrize("with_can", [False, True], ids=["derived", "log-columns"])
def test_constant_acceleration(lake: Path, with_can: bool) -> None:
    a, v0 = 1.5, 4.0
    cols = kinematic_log("accel", regular(20.0), v0=v0, accel=a, yaw0=-2.0, with_can=with_can)
    s = build(lake, cols)
    t_kf = (s["ts"] - T0_US) / 1e6
    v_kf = v0 + a * t_kf
    fut = np.stack([v_kf[:, None] * HORIZON + 0.5 * a * HORIZON**2, np.zeros((len(t_kf), 12))], axis=-1)
    assert np.abs(s["fut"] - fut).max() < TOL_M
    assert np.abs(s["a"] - a).max() < TOL_RATE * 10 if not with_can else np.abs(s["a"] - a).max() < 1e-9
    if with_can:
        assert np.abs(s["v"] - v_kf).max() < 1e-6
    else:  # mean speed over the previous 0.5 s
        assert np.abs(s["v"] - (v_kf - a * 0.25)).max() < TOL_M
    assert np.abs(s["h"]).max() < TOL_RATE


def test_full_stop(lake: Path) -> None:
    # 10 m/s, braking at 2 m/s² from t=0: stops at t=5 s (25 m), then stands still
    cols = kinematic_log("stop", regular(30.0), v0=10.0, accel=-2.0, yaw0=1.2)
    s = build(lake, cols)
    t_kf = (s["ts"] - T0_US) / 1e6
    stopped = t_kf >= 5.5
    assert stopped.sum() > 10
    assert np.abs(s["fut"][stopped]).max() < TOL_M
    assert np.abs(s["v"][stopped]).max() < TOL_M
    # the finite-difference acceleration looks back two keyframes (1 s)
    assert np.abs(s["a"][t_kf >= 6.0]).max() < TOL_RATE
    # while braking, the future path ends where the car stops: 25 m from the start
    moving = t_kf < 3.0
    dist_left = 25.0 - (10.0 * t_kf[moving] - t_kf[moving] ** 2)
    assert np.abs(s["fut"][moving, -1, 0] - dist_left).max() < TOL_M


def test_irregular_timestamps(lake: Path) -> None:
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.03, 0.12, size=400))
    cols = kinematic_log("irregular", t, v0=8.0, yaw0=2.5)
    s = build(lake, cols)
    assert np.array_equal(s["ts"], expected_keyframes(np.asarray(cols["timestamp_us"])))
    fut = np.stack([8.0 * HORIZON, np.zeros(12)], axis=-1)
    assert np.abs(s["fut"] - fut).max() < TOL_M
    assert np.abs(s["v"] - 8.0).max() < TOL_M


def test_yaw_crossing_pi(lake: Path) -> None:
    omega, v = 0.25, 6.0
    cols = kinematic_log("wrap", regular(40.0), v0=v, yaw_rate=omega, yaw0=np.pi - 1.0)
    yaw_raw = np.asarray(cols["yaw"])
    assert yaw_raw.max() > 3.0 and yaw_raw.min() < -3.0  # the log itself wraps
    s = build(lake, cols)
    assert np.abs(s["h"] - omega).max() < TOL_RATE
    r = v / omega
    theta = omega * HORIZON
    fut = np.stack([r * np.sin(theta), r * (1 - np.cos(theta))], axis=-1)
    assert np.abs(s["fut"] - fut).max() < TOL_M
    assert np.all(np.abs(s["yaw"]) <= np.pi + 1e-12)


def test_gap_drops_exactly_the_affected_keyframes(lake: Path) -> None:
    t = regular(60.0)
    keep = ~((t > 20.0) & (t < 21.6))  # last sample before: 20.0 s, first after: 21.6 s
    cols = kinematic_log("gap", t[keep], v0=10.0)
    s = build(lake, cols)
    ts = np.asarray(cols["timestamp_us"])
    t_a, t_b = T0_US + 20_000_000, T0_US + 21_600_000
    cand = expected_keyframes(ts)
    offsets = np.arange(-4, 13) * STEP_US
    window = cand[:, None] + offsets[None, :]
    ok = ~((window > t_a) & (window < t_b)).any(axis=1)
    assert np.array_equal(s["ts"], cand[ok])
    assert (~ok).sum() >= 16  # the gap really removed keyframes
    assert np.abs(s["fut"] - np.stack([10.0 * HORIZON, np.zeros(12)], axis=-1)).max() < TOL_M
    runs = Lake(lake).read("runs").sort_by("started_at").to_pylist()
    assert '"gaps":1' in runs[-1]["counts"]


def test_gap_within_tolerance_is_interpolated(lake: Path) -> None:
    t = regular(40.0)
    keep = ~((t > 10.0) & (t < 10.45))  # a 0.5-s stretch without samples: within the default tolerance
    cols = kinematic_log("short-gap", t[keep], v0=10.0)
    s = build(lake, cols)
    assert np.array_equal(s["ts"], expected_keyframes(np.asarray(cols["timestamp_us"])))


def test_samples_exactly_on_the_grid(lake: Path) -> None:
    cols = kinematic_log("aligned", regular(20.0, hz=2.0), v0=5.0, t0_us=1_700_000_000_000_000)
    s = build(lake, cols, max_gap_s=0.6)
    assert np.array_equal(s["ts"], expected_keyframes(np.asarray(cols["timestamp_us"])))
    assert np.abs(s["fut"][:, :, 0] - 5.0 * HORIZON).max() < 1e-9


def test_too_short_log_gives_no_state(lake: Path) -> None:
    cols = kinematic_log("short", regular(7.9), v0=5.0)
    s = build(lake, cols)
    assert len(s["ts"]) == 0
