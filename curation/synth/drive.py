"""One drive: route planning on the network, manoeuvres, and ground-truth motion.

A drive starts in a parking lot (optionally reversing out of a stall first),
follows a route through waypoints over the network (optionally using the ring
highway, with at most one U-turn), and ends by pulling into a stall of another
lot. Along the way it stops at red lights and stop signs, yields at
roundabouts, may hit a congestion episode (stop-and-go), change lanes on
multi-lane roads, make a curb stop, or brake hard for a sudden obstacle.

The result is a :class:`Drive`: one or two legs (reverse, forward), each a
path of primitives, a lateral lane-offset profile and a time-parametrised
arc length, which :meth:`Drive.sample` evaluates at any times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .config import SynthConfig
from .geometry import PathBuilder, Primitives, eval_path
from .maneuvers import CODE
from .network import (HIGHWAY, LOT_SPEED_MPS, LOT_TURN_R_M, SPEED_LIMIT_MPS, RoadNetwork)
from .profile import LegMotion, speed_profile

__all__ = ["Driver", "Drive", "plan_drive", "DriveSample"]

LANE_WIDTH_M = 3.6
ROAD_CODES = np.array([CODE[m] for m in ("straight", "curve", "highway", "lane_change", "left_turn",
                                         "right_turn", "roundabout", "ramp")])
STILL_CODES = np.append(ROAD_CODES, CODE["u_turn"])
CRUISE_CODES = np.array([CODE["straight"], CODE["curve"], CODE["highway"]])
GEAR_CHANGE_S = (0.8, 2.0)


@dataclass(frozen=True)
class Driver:
    """Per-vehicle driving style: speed-limit factor, accelerations in m/s^2."""

    speed_factor: float
    accel: float
    decel: float
    lat_accel: float


@dataclass
class Leg:
    prim: Primitives
    motion: LegMotion
    reverse: bool
    lane_changes: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))   # (s0, length, delta_d)
    jams: list[tuple[float, float, float]] = field(default_factory=list)


@dataclass
class DriveSample:
    """Ground truth at the requested times, each array shape (N,).

    ``x``, ``y`` m; ``yaw`` rad (unwrapped); ``speed`` m/s (signed, < 0 reversing);
    ``accel`` m/s^2 (longitudinal, vehicle frame); ``yaw_rate`` rad/s; ``label`` codes.
    """

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    yaw_rate: np.ndarray
    label: np.ndarray


@dataclass
class Drive:
    """A planned and time-parametrised drive; ``duration_s`` from its first sample."""

    legs: list[Leg]
    leg_t0: list[float]
    duration_s: float

    def sample(self, t: np.ndarray) -> DriveSample:
        """Evaluate the drive at times ``t`` (s from drive start, increasing, shape (N,))."""
        n = len(t)
        out = DriveSample(*(np.empty(n) for _ in range(6)), np.empty(n, dtype=np.int64))
        bounds = np.searchsorted(t, np.array(self.leg_t0[1:] + [np.inf]), side="left")
        lo = 0
        for li, (leg, hi) in enumerate(zip(self.legs, bounds, strict=True)):
            if hi <= lo:
                continue
            sl = slice(lo, hi)
            tl = t[sl] - self.leg_t0[li]
            m = leg.motion
            s = np.interp(tl, m.t, m.s)
            v = np.interp(tl, m.t, m.v)
            a = np.interp(tl, m.t, m.a)
            x, y, h, idx = eval_path(leg.prim, s)
            kap = leg.prim.kappa[idx]
            lab = leg.prim.label[idx].copy()
            lc = leg.lane_changes
            if len(lc):
                d = np.zeros_like(s)
                d1 = np.zeros_like(s)
                d2 = np.zeros_like(s)
                inlc = np.zeros(len(s), dtype=bool)
                for s0, L, dd in lc:
                    u = np.clip((s - s0) / L, 0.0, 1.0)
                    d += dd * u ** 3 * (10 - 15 * u + 6 * u * u)
                    d1 += dd / L * 30 * u * u * (1 - u) ** 2
                    d2 += dd / (L * L) * 60 * u * (1 - u) * (1 - 2 * u)
                    inlc |= (s > s0) & (s < s0 + L)
                x = x - np.sin(h) * d
                y = y + np.cos(h) * d
                h = h + np.arctan(d1)
                kap = kap + d2 / (1 + d1 * d1)
                lab[inlc & np.isin(lab, CRUISE_CODES)] = CODE["lane_change"]
            still = v < 0.1
            road = np.isin(lab, ROAD_CODES)
            lab[still & np.isin(lab, STILL_CODES)] = CODE["stopped"]
            for a0, a1, _ in leg.jams:
                lab[(s >= a0) & (s <= a1) & road] = CODE["stop_and_go"]
            S = leg.prim.total_length
            if li == 0:
                lab[still & (s < 1.0)] = CODE["parked"]
            if li == len(self.legs) - 1:
                lab[still & (s > S - 1.0)] = CODE["parked"]
            if not leg.reverse:
                lab[a < -4.0] = CODE["hard_brake"]
            sign = -1.0 if leg.reverse else 1.0
            out.x[sl], out.y[sl] = x, y
            out.yaw[sl] = h + (math.pi if leg.reverse else 0.0)
            out.speed[sl] = sign * v
            out.accel[sl] = sign * a
            out.yaw_rate[sl] = v * kap
            out.label[sl] = lab
            lo = hi
        return out


def _lot_start(net: RoadNetwork, lot_i: int) -> tuple[float, float, float, float, tuple[float, float]]:
    """Aisle start pose (x, y, heading) of a lot, its aisle length and the road direction."""
    lot = net.lots[lot_i]
    e = net.edges[lot.edge]
    d = e.d0
    jx, jy = net.lane_point(e.u, d, lot.join_m, e.road)
    left = (-d[1], d[0])
    r = LOT_TURN_R_M
    ax = jx - r * d[0] - (r + lot.aisle_m) * left[0]
    ay = jy - r * d[1] - (r + lot.aisle_m) * left[1]
    return ax, ay, math.atan2(left[1], left[0]), lot.aisle_m, d


def _route(net: RoadNetwork, rng: np.random.Generator, cfg: SynthConfig, lot0: int,
           budget_s: float, want_u: bool) -> tuple[list[int], int]:
    """Node path from lot ``lot0``'s edge to a destination lot; returns (path, lot1)."""
    e0 = net.edges[net.lots[lot0].edge]
    path = [e0.u, e0.v]
    est = net.edge_time_s(net.lots[lot0].edge) * 0.5
    use_hw = rng.random() < cfg.p_highway
    grid = net.grid_nodes
    ics = net.interchanges
    while est < budget_s:
        if use_hw:
            a = int(rng.integers(len(ics)))
            b = (a + int(rng.integers(3, len(ics) - 2))) % len(ics)
            wps = [int(ics[a]), int(ics[b])]
            use_hw = False
        else:
            wps = [int(grid[rng.integers(len(grid))])]
        for wp in wps:
            if wp == path[-1]:
                continue
            seg = net.route_no_reverse(path[-2], path[-1], wp)
            if want_u and len(seg) >= 4:
                cand = [k for k in range(1, len(seg) - 1)
                        if net.nodes[seg[k]].control != "interchange"
                        and net.nodes[seg[k - 1]].control != "interchange"]
                if cand:
                    k = cand[int(rng.integers(len(cand)))]
                    seg = seg[:k + 1] + [seg[k - 1]]
                    want_u = False
            for a_, b_ in zip(seg[:-1], seg[1:], strict=True):
                est += net.edge_time_s(net.edge_of[(a_, b_)])
            path += seg[1:]
            if est >= budget_s:
                break
    # destination lot, reached without an extra U-turn
    lot1, tail = -1, None
    for _ in range(30):
        cand = int(rng.integers(len(net.lots)))
        e1 = net.edges[net.lots[cand].edge]
        if e1.u == path[-1]:
            if path[-2] != e1.v:
                lot1, tail = cand, [e1.v]
                break
            continue
        seg = net.route_no_reverse(path[-2], path[-1], e1.u)
        if len(seg) >= 2 and seg[-2] != e1.v:
            lot1, tail = cand, seg[1:] + [e1.v]
            break
    if tail is None:                       # practically unreachable; accept a U-turn
        e1 = net.edges[net.lots[lot1 if lot1 >= 0 else 0].edge]
        lot1 = lot1 if lot1 >= 0 else 0
        tail = net.route_no_reverse(path[-2], path[-1], e1.u)[1:] + [e1.v]
    return path + tail, lot1


def plan_drive(net: RoadNetwork, rng: np.random.Generator, cfg: SynthConfig, driver: Driver,
               t_start_s: float, target_s: float, plan_factor: float = 0.6) -> Drive:
    """Plan and time-parametrise a drive of roughly ``target_s`` seconds starting at
    ``t_start_s`` seconds after midnight (used for signal phases and peak hours).
    The route is extended until its free-flow time reaches ``plan_factor * target_s``
    (real driving, with stops and acceleration, takes about 1.7 times free flow)."""
    lot0 = int(rng.integers(len(net.lots)))
    want_u = rng.random() < cfg.p_u_turn
    reverse = rng.random() < cfg.p_reverse_parking
    path, lot1 = _route(net, rng, cfg, lot0, plan_factor * target_s, want_u)
    prim, eids, node_stops = _trace_drive(net, path, lot0, lot1, driver.speed_factor)
    stops = _stops(net, rng, cfg, prim, eids, node_stops, t_start_s)
    jams = _congestion(rng, cfg, prim, t_start_s, stops)
    hb = _hard_brake(rng, cfg)
    lc = _lane_changes(prim, rng, cfg)
    motion = speed_profile(prim, accel=driver.accel, decel=driver.decel, lat_accel=driver.lat_accel,
                           stops=stops, jams=jams, hard_brake=hb)
    main = Leg(prim, motion, False, lc, jams)
    if not reverse:
        return Drive([main], [0.0], motion.duration_s)
    rprim = _reverse_out_of_stall(net, lot0)
    rmotion = speed_profile(rprim, accel=0.8, decel=1.0, lat_accel=driver.lat_accel, stops=[], jams=[])
    gap = float(rng.uniform(*GEAR_CHANGE_S))
    return Drive([Leg(rprim, rmotion, True), main], [0.0, rmotion.duration_s + gap],
                 rmotion.duration_s + gap + motion.duration_s)


def _trace_drive(net: RoadNetwork, path: list[int], lot0: int, lot1: int, sf: float
                 ) -> tuple[Primitives, list[int], list[tuple[float, int, str, int]]]:
    """The forward leg's geometry: out of lot ``lot0``'s aisle, along the node ``path``, into a
    stall of lot ``lot1``. Returns (primitives, the edges driven, the controlled nodes passed as
    (arc length at the stop line, index of the edge into it, control, turn code))."""
    ax, ay, ah, aisle, _ = _lot_start(net, lot0)
    b = PathBuilder(ax, ay, ah)
    park = CODE["parking"]
    b.straight(aisle, LOT_SPEED_MPS, park)
    b.arc(LOT_TURN_R_M, -math.pi / 2, LOT_SPEED_MPS, park)
    node_stops: list[tuple[float, int, str, int]] = []
    eids = [net.edge_of[(u, v)] for u, v in zip(path[:-1], path[1:], strict=True)]
    for k, ei in enumerate(eids[:-1]):
        net.trace_edge(b, ei, sf)
        ctrl = net.approach_control(ei)
        s_entry = b.s
        code = net.trace_node(b, ei, eids[k + 1], sf)
        if ctrl != "none":
            node_stops.append((s_entry, k, ctrl, code))
    lot_end = net.lots[lot1]
    net.trace_edge(b, eids[-1], sf, until_m=lot_end.join_m)
    b.arc(LOT_TURN_R_M, -math.pi / 2, LOT_SPEED_MPS, park)
    b.straight(lot_end.aisle_m, LOT_SPEED_MPS, park)
    b.arc(4.5, math.pi / 2 if lot_end.stall_left else -math.pi / 2, 2.0, park)
    b.straight(3.0, 1.5, park)
    return b.build(), eids, node_stops


def _cruise_primitives(prim: Primitives) -> np.ndarray:
    """Indices of the straight, curve and highway primitives longer than 30 m."""
    return np.flatnonzero(np.isin(prim.label, CRUISE_CODES) & (prim.length > 30))


def _stops(net: RoadNetwork, rng: np.random.Generator, cfg: SynthConfig, prim: Primitives, eids: list[int],
           node_stops: list[tuple[float, int, str, int]], t_start_s: float) -> list[tuple[float, float]]:
    """The stops of the forward leg as (arc length, wait s): waits at the controlled nodes (their
    signal phase at the estimated arrival), an idle start and end in the lots, a curb stop."""
    S = prim.total_length
    t_ff = np.concatenate(([0.0], np.cumsum(prim.length / np.maximum(prim.vlim, 1.0))))
    idle0 = float(rng.uniform(10, 180)) if rng.random() < cfg.p_idle_start else 0.0
    waited = idle0
    stops: list[tuple[float, float]] = []
    for s_e, k, ctrl, code in node_stops:
        t_here = t_start_s + waited + 1.25 * float(np.interp(s_e, np.append(prim.s0, S), t_ff))
        w = _node_wait_s(net, rng, eids[k], ctrl, code, t_here)
        if w > 0:
            stops.append((s_e, w))
            waited += w
    if idle0 > 0:
        stops.append((0.0, idle0))
    if rng.random() < cfg.p_idle_end:
        stops.append((S, float(rng.uniform(10, 300))))
    cruise = _cruise_primitives(prim)
    if rng.random() < cfg.p_curb_stop and len(cruise):
        p = int(cruise[rng.integers(len(cruise))])
        stops.append((float(prim.s0[p] + rng.uniform(0.2, 0.8) * prim.length[p]), float(rng.uniform(30, 240))))
    return stops


def _node_wait_s(net: RoadNetwork, rng: np.random.Generator, e_in: int, ctrl: str, code: int,
                 t_here: float) -> float:
    """The wait at a node with control ``ctrl`` reached over edge ``e_in`` at ``t_here`` s after
    midnight, turning ``code``; 0 for no stop."""
    if ctrl == "signal":
        e = net.edges[e_in]
        w = net.signal_wait_s(e.v, e.d1, t_here)
        if w > 0 and code == CODE["right_turn"] and rng.random() < 0.6:
            w = float(rng.uniform(1.0, 3.0))          # right on red after stopping
        elif w == 0 and code == CODE["left_turn"] and rng.random() < 0.35:
            w = float(rng.uniform(2.0, 8.0))          # waiting for a gap in oncoming traffic
    elif ctrl == "stop":
        w = float(rng.uniform(0.5, 2.5)) + (float(rng.uniform(1, 6)) if rng.random() < 0.3 else 0.0)
    else:  # yield
        w = float(rng.uniform(0.5, 4.0)) if rng.random() < 0.35 else 0.0
    return w


def _congestion(rng: np.random.Generator, cfg: SynthConfig, prim: Primitives, t_start_s: float,
                stops: list[tuple[float, float]]) -> list[tuple[float, float, float]]:
    """A congestion episode (more likely at peak hours) as jams (s0, s1, speed m/s); its
    stop-and-go stops are appended to ``stops``."""
    S = prim.total_length
    cruise = _cruise_primitives(prim)
    jams: list[tuple[float, float, float]] = []
    hour = (t_start_s / 3600.0) % 24
    peak = 7 <= hour < 9.5 or 16 <= hour < 19
    if rng.random() < min(1.0, cfg.p_congestion * (1.7 if peak else 0.6)) and len(cruise):
        p = int(cruise[rng.integers(len(cruise))])
        hw = prim.label[p] == CODE["highway"]
        a0 = float(prim.s0[p])
        a1 = min(a0 + float(rng.uniform(600, 3000) if hw else rng.uniform(200, 1000)), S - 60.0)
        if a1 > a0 + 50:
            vj = float(rng.uniform(3.0, 9.0))
            jams.append((a0, a1, vj))
            sp = a0 + float(rng.uniform(10, 40))
            while sp < a1 - 10:
                stops.append((sp, float(rng.uniform(1.0, 8.0))))
                sp += float(rng.uniform(15, 90))
    return jams


def _hard_brake(rng: np.random.Generator, cfg: SynthConfig) -> tuple[float, float, float, float] | None:
    """A hard brake for a sudden obstacle, or None: (u choosing the place, target speed as a
    fraction of the speed there, deceleration m/s^2, dwell s), as :func:`speed_profile` takes it."""
    if rng.random() < cfg.p_hard_brake:
        return (float(rng.random()), 0.0 if rng.random() < 0.5 else float(rng.uniform(0.1, 0.4)),
                float(rng.uniform(cfg.hard_brake_decel_mps2_min, cfg.hard_brake_decel_mps2_max)),
                float(rng.uniform(0.5, 2.5)))
    return None


def _reverse_out_of_stall(net: RoadNetwork, lot0: int) -> Primitives:
    """The reversing leg: out of the stall of lot ``lot0`` to the start of its aisle."""
    ax, ay, ah, _, _ = _lot_start(net, lot0)
    lot = net.lots[lot0]
    side = 1.0 if lot.stall_left else -1.0          # stall on the aisle's left / right
    hm0 = ah + math.pi + side * math.pi / 2         # motion heading: from the stall towards the aisle
    rb = PathBuilder(0.0, 0.0, hm0)
    rb.straight(1.5, 1.2, CODE["reverse_parking"])
    rb.arc(5.0, -side * math.pi / 2, 1.5, CODE["reverse_parking"])
    dx, dy = ax - rb.x, ay - rb.y
    rb2 = PathBuilder(dx, dy, hm0)
    rb2.straight(1.5, 1.2, CODE["reverse_parking"])
    rb2.arc(5.0, -side * math.pi / 2, 1.5, CODE["reverse_parking"])
    return rb2.build()


def _lane_changes(prim: Primitives, rng: np.random.Generator, cfg: SynthConfig) -> np.ndarray:
    """Out-and-back lane changes on multi-lane stretches: rows (s0_m, length_m, delta_d_m)."""
    multi = prim.lanes >= 2
    out: list[tuple[float, float, float]] = []
    if not multi.any() or cfg.lane_changes_per_km <= 0:
        return np.zeros((0, 3))
    edges = np.flatnonzero(np.diff(np.concatenate(([0], multi.astype(np.int8), [0]))))
    for a_i, b_i in zip(edges[0::2], edges[1::2], strict=True):
        a = float(prim.s0[a_i]) + 30.0
        b = float(prim.s0[b_i - 1] + prim.length[b_i - 1]) - 30.0
        if b - a < 200:
            continue
        lanes = int(prim.lanes[a_i])
        vl = float(np.median(prim.vlim[a_i:b_i]))
        hw = vl > 0.9 * SPEED_LIMIT_MPS[HIGHWAY] * 0.85
        n_pairs = int(rng.poisson(cfg.lane_changes_per_km * (b - a) / 2000.0 * (2.0 if hw else 1.0)))
        pos = a
        for _ in range(n_pairs):
            L1 = vl * float(rng.uniform(3.5, 6.0))
            L2 = vl * float(rng.uniform(3.5, 6.0))
            hold = float(rng.uniform(200, 2500) if hw else rng.uniform(40, 300))
            s1 = pos + float(rng.uniform(0, 300))
            if s1 + L1 + hold + L2 > b:
                break
            dd = LANE_WIDTH_M * int(rng.integers(1, lanes))
            out.append((s1, L1, dd))
            out.append((s1 + L1 + hold, L2, -dd))
            pos = s1 + L1 + hold + L2 + 20.0
    return np.array(out, dtype=np.float64).reshape(-1, 3)
