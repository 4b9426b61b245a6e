"""Logging model: what a fleet logger records of a drive.

* a per-vehicle nominal rate (uniform in ``log_rate_hz_min..max``), with
  Gaussian timestamp jitter (clipped to +-3 sigma, so timestamps stay strictly
  increasing) and occasional dropouts (Poisson in time, gaps of
  ``dropout_s_min..max`` seconds);
* GPS/INS position noise as a first-order Gauss-Markov (AR(1)) process with
  standard deviation ``gps_noise_m`` and correlation time ``gps_noise_corr_s``
  per axis, and a small correlated heading noise;
* for CAN-equipped vehicles, wheel speed (signed), longitudinal acceleration and
  gyro yaw rate with small white noise (speed reads exactly 0 at standstill).

Outputs are quantised (positions to 1 um, angles to 1 nrad) so that the files
do not depend on the last bit of the platform's transcendental functions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from .config import SynthConfig
from .drive import Drive
from .geometry import wrap_angle

__all__ = ["LogArrays", "record"]


@dataclass
class LogArrays:
    """One recorded log; all arrays shape (N,). ``timestamp_us`` int64 UTC epoch
    microseconds; ``x``, ``y`` m; ``yaw`` rad in (-pi, pi]; ``speed`` m/s,
    ``accel`` m/s^2, ``yaw_rate`` rad/s (``None`` without CAN); ``label`` codes."""

    timestamp_us: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray | None
    accel: np.ndarray | None
    yaw_rate: np.ndarray | None
    label: np.ndarray
    dt_s: np.ndarray       # time each sample stands for (s), for per-manoeuvre seconds


def _ar1(rng: np.random.Generator, n: int, sigma: float, phi: float) -> np.ndarray:
    if sigma <= 0 or n == 0:
        return np.zeros(n)
    e = rng.standard_normal(n)
    y0 = sigma * float(rng.standard_normal())
    out, _ = lfilter([sigma * np.sqrt(1.0 - phi * phi)], [1.0, -phi], e, zi=[phi * y0])
    return out


def record(drive: Drive, t0_us: int, rate_hz: float, has_can: bool, cfg: SynthConfig,
           rng: np.random.Generator, max_duration_s: float | None = None) -> LogArrays:
    """Sample ``drive`` as the logger would, starting at epoch ``t0_us``."""
    period = 1.0 / rate_hz
    dur = drive.duration_s if max_duration_s is None else min(drive.duration_s, max_duration_s)
    n = max(2, int(dur / period))
    t = np.arange(n) * period
    sj = cfg.timestamp_jitter_ms * 1e-3
    if sj > 0:
        t = t + np.clip(rng.standard_normal(n) * sj, -3 * sj, 3 * sj)
    t[0] = max(t[0], 0.0)
    keep = np.ones(n, dtype=bool)
    n_drop = int(rng.poisson(cfg.dropout_rate_per_hour * dur / 3600.0))
    for _ in range(n_drop):
        a = float(rng.uniform(0, dur))
        g = float(rng.uniform(cfg.dropout_s_min, cfg.dropout_s_max))
        keep &= ~((t >= a) & (t < a + g))
    keep[0] = keep[-1] = True
    t = t[keep]
    g = drive.sample(t)
    m = len(t)
    phi = float(np.exp(-period / cfg.gps_noise_corr_s))
    x = g.x + _ar1(rng, m, cfg.gps_noise_m, phi)
    y = g.y + _ar1(rng, m, cfg.gps_noise_m, phi)
    yaw = g.yaw + _ar1(rng, m, cfg.yaw_noise_rad, float(np.exp(-period / 1.0)))
    yaw = wrap_angle(np.round(wrap_angle(yaw), 9))
    ts = t0_us + np.round(t * 1e6).astype(np.int64)
    dt = np.diff(t, append=t[-1] + period)
    dt = np.where(dt > 1.5 * period, period, dt)
    speed = accel = yaw_rate = None
    if has_can:
        moving = np.abs(g.speed) > 0.05
        speed = np.round(g.speed + moving * rng.standard_normal(m) * cfg.speed_noise_mps, 6)
        accel = np.round(g.accel + rng.standard_normal(m) * cfg.accel_noise_mps2, 6)
        yaw_rate = np.round(g.yaw_rate + rng.standard_normal(m) * cfg.yaw_rate_noise_radps, 9)
    return LogArrays(ts, np.round(x, 6), np.round(y, 6), yaw, speed, accel, yaw_rate, g.label, dt)
