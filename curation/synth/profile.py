"""Speed profiles along a path and their conversion to time.

The profile is the classic forward/backward pass over a 0.5 m arc-length grid
(speed limit, lateral-acceleration limit ``v <= sqrt(a_lat / |kappa|)``, stops
with dwell times, acceleration and deceleration limits), done in closed form
with running minima instead of a loop. The motion is then resampled on a
25 Hz time grid and the speed is smoothed twice with a 0.6 s box filter,
which bounds the jerk while keeping the distance travelled exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import Primitives

__all__ = ["LegMotion", "speed_profile", "forward_pass", "backward_pass"]

DS_M = 0.5
DT_S = 0.04
SMOOTH_S = 0.6
PAD_S = 1.0


def forward_pass(vmax: np.ndarray, s: np.ndarray, accel: float) -> np.ndarray:
    """Largest speeds <= vmax reachable with acceleration <= ``accel`` (m/s^2)."""
    q = np.minimum.accumulate(vmax * vmax - 2.0 * accel * s) + 2.0 * accel * s
    return np.sqrt(np.maximum(q, 0.0))


def backward_pass(vmax: np.ndarray, s: np.ndarray, decel: float) -> np.ndarray:
    """Largest speeds <= vmax from which every later limit is met braking at <= ``decel``."""
    q = np.minimum.accumulate((vmax * vmax + 2.0 * decel * s)[::-1])[::-1] - 2.0 * decel * s
    return np.sqrt(np.maximum(q, 0.0))


@dataclass
class LegMotion:
    """Arc length, speed and acceleration of one leg on a uniform time grid.

    ``t`` (M,) s from the leg start; ``s`` (M,) m; ``v`` (M,) m/s (>= 0, along
    the direction of motion); ``a`` (M,) m/s^2; ``duration_s``.
    """

    t: np.ndarray
    s: np.ndarray
    v: np.ndarray
    a: np.ndarray
    duration_s: float
    hard_brake_s: float | None


def _box(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return x
    c = np.cumsum(np.concatenate(([0.0], x)))
    h = n // 2
    pad = np.concatenate((np.zeros(h), c, np.full(n - h, c[-1])))   # c is flat outside (v = 0)
    return (pad[n:] - pad[:-n])[: len(x)] / n


def speed_profile(prim: Primitives, *, accel: float, decel: float, lat_accel: float,
                  stops: list[tuple[float, float]], jams: list[tuple[float, float, float]],
                  hard_brake: tuple[float, float, float, float] | None = None,
                  v_floor: float = 0.0) -> LegMotion:
    """Time-parametrised motion of one leg, from standstill to standstill.

    ``stops``: (s_m, dwell_s) points where the speed is 0 for ``dwell_s``;
    ``jams``: (s0_m, s1_m, v_mps) windows with a lower speed cap;
    ``hard_brake``: (u in [0,1) choosing the place among spots faster than
    10 m/s, target speed as a fraction of the speed there, deceleration m/s^2,
    dwell s if the target is 0).
    """
    S = prim.total_length
    n = max(3, int(np.ceil(S / DS_M)) + 1)
    s = np.linspace(0.0, S, n)
    ds = s[1] - s[0]
    idx = np.clip(np.searchsorted(prim.s0, s, side="right") - 1, 0, len(prim.s0) - 1)
    k = np.abs(prim.kappa[idx])
    vmax = np.minimum(prim.vlim[idx], np.sqrt(lat_accel / np.maximum(k, 1e-9)))
    for a, b, vj in jams:
        m = (s >= a) & (s <= b)
        vmax[m] = np.minimum(vmax[m], vj)
    dwell = np.zeros(n)
    for sp, dw in stops:
        i = int(np.clip(round(sp / ds), 1, n - 2))
        vmax[i] = 0.0
        dwell[i] += dw
    vmax[0] = vmax[-1] = 0.0
    vf = forward_pass(vmax, s, accel)
    v = backward_pass(vf, s, decel)
    hb_s = None
    if hard_brake is not None:
        u, frac, bh, dw = hard_brake
        cand = np.flatnonzero(v >= 10.0)
        if len(cand):
            i = int(cand[int(u * len(cand))])
            vmax2 = vmax.copy()
            vmax2[i] = frac * v[i]
            bound = np.sqrt(np.maximum(vmax2[i] ** 2 + 2.0 * bh * (s[i] - s), 0.0))
            bound[i + 1:] = np.inf
            v = np.minimum(np.minimum(v, forward_pass(vmax2, s, accel)), bound)
            if vmax2[i] == 0.0:
                dwell[i] += dw
            hb_s = float(s[i])
    vs = v[:-1] + v[1:]
    dt = 2.0 * ds / np.maximum(vs, 0.1)
    t_arr = np.concatenate(([0.0], np.cumsum(dt + dwell[:-1])))
    t_dep = t_arr + dwell
    xp = np.empty(2 * n)
    xp[0::2] = t_arr
    xp[1::2] = t_dep
    fp = np.repeat(s, 2)
    T = float(t_dep[-1]) + 2 * PAD_S
    tg = np.arange(0.0, T + DT_S, DT_S)
    sr = np.interp(tg - PAD_S, xp, fp)
    vr = np.diff(sr) / DT_S
    m = int(round(SMOOTH_S / DT_S))
    vsm = _box(_box(vr, m), m)
    ssm = np.concatenate(([0.0], np.cumsum(vsm) * DT_S))
    np.clip(ssm, 0.0, S, out=ssm)
    vg = np.concatenate(([vsm[0]], 0.5 * (vsm[:-1] + vsm[1:]), [vsm[-1]]))
    ag = np.gradient(vg, DT_S)
    return LegMotion(tg, ssm, vg, ag, float(tg[-1]), hb_s)
