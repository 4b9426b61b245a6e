"""Deterministic generator of realistic-looking trajectory-state arrays (for tests/benchmarks).

Kinematic unicycle rollouts in the vehicle frame (origin = current pose, +x = heading),
12 future points at 0.5 s (6 s horizon). Mix of behaviours: stopped (~16 %), slow,
cruising, accelerating/braking, turns of various radii, lane-change S-curves, U-turns,
reversing. GPS-like noise (~3 cm) on every future point.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .distance import DistanceWeights, state_vectors

DT = 0.5
N_FUT = 12
SUB = 5  # integration substeps per output step

# behaviour: share
MIX = {
    "stopped": 0.16,
    "creep": 0.06,       # starting / stopping in traffic: v 0-2, accel
    "slow": 0.12,
    "cruise": 0.26,
    "accel_brake": 0.14,
    "turn": 0.14,
    "lane_change": 0.09,
    "uturn": 0.015,
    "reverse": 0.015,
}


def generate_raw(n: int, seed: int = 0, noise: float = 0.03) -> dict[str, NDArray[Any]]:
    """Return dict fut_xy (n,12,2), v, a, h, kind (n,) str codes."""
    rng = np.random.default_rng(seed)
    kinds = np.array(list(MIX.keys()))
    p = np.array(list(MIX.values()))
    p = p / p.sum()
    kind = rng.choice(len(kinds), size=n, p=p)
    v0 = np.zeros(n)
    acc = np.zeros(n)        # longitudinal accel (constant over horizon, clipped so v >= 0)
    om0 = np.zeros(n)        # yaw rate at t=0
    om_amp = np.zeros(n)     # sinusoidal yaw-rate amplitude (lane change)
    om_per = np.full(n, 6.0)
    reverse = np.zeros(n, dtype=bool)

    def sel(name: str) -> NDArray[np.intp]:
        return np.flatnonzero(kind == list(MIX).index(name))

    i = sel("creep"); v0[i] = rng.uniform(0, 2, len(i)); acc[i] = rng.uniform(-1.0, 1.5, len(i))
    om0[i] = rng.normal(0, 0.03, len(i))
    i = sel("slow"); v0[i] = rng.uniform(1, 6, len(i)); acc[i] = rng.normal(0, 0.3, len(i))
    om0[i] = rng.normal(0, 0.05, len(i))
    # cruising speeds cluster around typical limits
    i = sel("cruise")
    lim = rng.choice([8.3, 11.1, 13.9, 16.7, 22.2, 27.8], size=len(i), p=[.15, .25, .25, .15, .1, .1])
    v0[i] = np.clip(lim + rng.normal(0, 1.5, len(i)), 3, 30); acc[i] = rng.normal(0, 0.15, len(i))
    om0[i] = rng.normal(0, 0.01, len(i))
    i = sel("accel_brake"); v0[i] = rng.uniform(0, 25, len(i))
    acc[i] = np.where(rng.random(len(i)) < 0.5, rng.uniform(0.5, 3, len(i)), -rng.uniform(0.5, 5, len(i)))
    om0[i] = rng.normal(0, 0.02, len(i))
    i = sel("turn"); v0[i] = rng.uniform(2, 15, len(i))
    radius = rng.choice([8, 12, 20, 35, 60, 120], size=len(i)) * rng.uniform(0.8, 1.25, len(i))
    om0[i] = np.sign(rng.random(len(i)) - 0.5) * v0[i] / radius
    acc[i] = rng.normal(0, 0.5, len(i))
    i = sel("lane_change"); v0[i] = rng.uniform(6, 28, len(i))
    om_amp[i] = np.sign(rng.random(len(i)) - 0.5) * rng.uniform(0.03, 0.12, len(i))
    om_per[i] = rng.uniform(3, 6, len(i)); acc[i] = rng.normal(0, 0.2, len(i))
    i = sel("uturn"); v0[i] = rng.uniform(2, 5, len(i))
    om0[i] = np.sign(rng.random(len(i)) - 0.5) * rng.uniform(0.4, 0.7, len(i))
    i = sel("reverse"); v0[i] = rng.uniform(0.5, 2.5, len(i)); reverse[i] = True
    om0[i] = rng.normal(0, 0.1, len(i)); acc[i] = rng.normal(0, 0.3, len(i))

    # integrate
    dt = DT / SUB
    x = np.zeros(n); y = np.zeros(n); th = np.zeros(n); v = v0.copy()
    fut = np.empty((n, N_FUT, 2))
    sgn = np.where(reverse, -1.0, 1.0)
    for k in range(N_FUT * SUB):
        t = k * dt
        om = om0 + om_amp * np.sin(2 * np.pi * t / om_per)
        x += sgn * v * np.cos(th) * dt
        y += sgn * v * np.sin(th) * dt
        th += om * dt
        v = np.clip(v + acc * dt, 0.0, 32.0)
        if (k + 1) % SUB == 0:
            j = (k + 1) // SUB - 1
            fut[:, j, 0] = x
            fut[:, j, 1] = y
    fut += rng.normal(0, noise, fut.shape)
    v_meas = np.abs(v0 + rng.normal(0, 0.02, n)) * np.where(kind == list(MIX).index("stopped"), 0.0, 1.0)
    a_meas = np.where(v0 > 0, acc, 0.0) + rng.normal(0, 0.05, n)
    h_meas = om0 + rng.normal(0, 0.005, n)
    return {"fut_xy": fut, "v": v_meas, "a": a_meas, "h": h_meas, "kind": kinds[kind]}


def generate_states(n: int, seed: int = 0, weights: DistanceWeights | None = None,
                    noise: float = 0.03, dup_fraction: float = 0.0) -> np.ndarray:
    """z (n, 27) of generated states. dup_fraction of rows are exact copies of other rows."""
    raw = generate_raw(n, seed=seed, noise=noise)
    z = state_vectors(raw["fut_xy"], raw["v"], raw["a"], raw["h"], weights)
    if dup_fraction > 0:
        rng = np.random.default_rng(seed + 7919)
        k = int(dup_fraction * n)
        dst = rng.choice(n, size=k, replace=False)
        src = rng.integers(0, n, size=k)
        z[dst] = z[src]
    return z
