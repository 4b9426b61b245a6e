"""Planar path geometry: sequences of straight and circular-arc primitives.

A path is a list of primitives ``(length_m, curvature_1pm)``; curvature is
positive for a left (counter-clockwise) turn. Poses along it are evaluated in
closed form (no numerical drift), so a route built from the road network ends
exactly where the network says it does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["PathBuilder", "Primitives", "eval_path", "intersect_lines", "wrap_angle"]


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles (radians, any shape) to (-pi, pi]."""
    out = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    return np.where(out <= -np.pi, out + 2.0 * np.pi, out)


def intersect_lines(p: tuple[float, float], d: tuple[float, float],
                    q: tuple[float, float], e: tuple[float, float]) -> tuple[float, float]:
    """Intersection of the lines p + t*d and q + u*e (2-D, non-parallel)."""
    den = d[0] * e[1] - d[1] * e[0]
    if abs(den) < 1e-12:
        raise ValueError("parallel lines")
    t = ((q[0] - p[0]) * e[1] - (q[1] - p[1]) * e[0]) / den
    return (p[0] + t * d[0], p[1] + t * d[1])


@dataclass
class Primitives:
    """Arrays describing a path, one entry per primitive (all shape (P,)).

    ``s0`` start arc length (m), ``length`` (m), ``kappa`` (1/m), ``x0``, ``y0``,
    ``h0`` start pose (m, m, rad), ``vlim`` speed limit (m/s), ``label``
    manoeuvre code (int), ``lanes`` number of lanes one may change into (1 = none).
    """

    s0: np.ndarray
    length: np.ndarray
    kappa: np.ndarray
    x0: np.ndarray
    y0: np.ndarray
    h0: np.ndarray
    vlim: np.ndarray
    label: np.ndarray
    lanes: np.ndarray

    @property
    def total_length(self) -> float:
        return float(self.s0[-1] + self.length[-1]) if len(self.s0) else 0.0


def eval_path(prim: Primitives, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pose along a path at arc lengths ``s`` (m, shape (N,)).

    Returns ``(x, y, heading, idx)``: metres, metres, radians (unwrapped) and
    the primitive index of every query, each shape (N,).
    """
    idx = np.searchsorted(prim.s0, s, side="right") - 1
    np.clip(idx, 0, len(prim.s0) - 1, out=idx)
    u = s - prim.s0[idx]
    k = prim.kappa[idx]
    h0 = prim.h0[idx]
    half = 0.5 * k * u
    mid = h0 + half
    chord = u * np.sinc(half / np.pi)
    x = prim.x0[idx] + chord * np.cos(mid)
    y = prim.y0[idx] + chord * np.sin(mid)
    return x, y, h0 + 2.0 * half, idx


@dataclass
class PathBuilder:
    """Builds a path primitive by primitive while tracking the end pose exactly."""

    x: float
    y: float
    h: float
    s: float = 0.0
    _rows: list = field(default_factory=list)

    @property
    def heading(self) -> tuple[float, float]:
        return (math.cos(self.h), math.sin(self.h))

    def _add(self, length: float, kappa: float, vlim: float, label: int, lanes: int) -> None:
        if length < -1e-6:
            raise ValueError(f"negative primitive length {length}")
        if length <= 1e-9:
            return
        self._rows.append((self.s, length, kappa, self.x, self.y, self.h, vlim, label, lanes))
        half = 0.5 * kappa * length
        chord = length * (math.sin(half) / half if abs(half) > 1e-12 else 1.0)
        self.x += chord * math.cos(self.h + half)
        self.y += chord * math.sin(self.h + half)
        self.h += 2.0 * half
        self.s += length

    def straight(self, length: float, vlim: float, label: int, lanes: int = 1) -> None:
        """Append a straight of ``length`` metres."""
        self._add(length, 0.0, vlim, label, lanes)

    def arc(self, radius: float, angle: float, vlim: float, label: int, lanes: int = 1) -> None:
        """Append an arc of ``radius`` m turning by ``angle`` rad (+ = left)."""
        self._add(radius * abs(angle), math.copysign(1.0 / radius, angle), vlim, label, lanes)

    def straight_to(self, px: float, py: float, vlim: float, label: int, lanes: int = 1) -> None:
        """Go straight until level with point (px, py) along the current heading."""
        c, s = self.heading
        self.straight((px - self.x) * c + (py - self.y) * s, vlim, label, lanes)

    def build(self) -> Primitives:
        a = np.array(self._rows, dtype=np.float64).reshape(-1, 9)
        return Primitives(a[:, 0].copy(), a[:, 1].copy(), a[:, 2].copy(), a[:, 3].copy(),
                          a[:, 4].copy(), a[:, 5].copy(), a[:, 6].copy(),
                          a[:, 7].astype(np.int64), a[:, 8].astype(np.int64))
