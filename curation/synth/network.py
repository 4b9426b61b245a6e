"""Road network of the synthetic city and the exact geometry of driving on it.

The city is a square grid of streets (``grid_blocks`` x ``grid_blocks`` blocks
of ``block_m`` metres; every fifth line is a two-lane arterial, the others are
one-lane local streets). Some street segments are curved (a smooth S-shaped
bump made of three tangent arcs). Intersections are signalised (fixed-time
phases), all-way stop, two-way stop (the arterial has priority) or
roundabouts. A three-lane ring highway (a rounded rectangle) surrounds the
grid; each arterial meets it at an interchange with direct ramps for right
movements and cloverleaf loops for left movements. Parking lots sit beside
straight street segments. Traffic drives on the right.

Coordinates: metres, x east, y north, origin at the south-west grid corner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from .geometry import PathBuilder, intersect_lines
from .maneuvers import CODE

__all__ = ["RoadNetwork", "Node", "Edge", "Lot", "build_network",
           "LOCAL", "ARTERIAL", "CONNECTOR", "HIGHWAY"]

LOCAL, ARTERIAL, CONNECTOR, HIGHWAY = 0, 1, 2, 3
LANE_OFFSET_M = (1.8, 5.4, 5.4, 11.0)   # centre of the right-most lane, from the road centreline
LANES = (1, 2, 2, 3)
SPEED_LIMIT_MPS = (40 / 3.6, 50 / 3.6, 60 / 3.6, 100 / 3.6)
ROAD_LABEL = (CODE["straight"], CODE["straight"], CODE["straight"], CODE["highway"])

R_RIGHT_M, R_LEFT_M = 9.0, 14.0          # intersection turn radii (lane centre)
R_RAMP_M, R_LOOP_M = 60.0, 40.0          # interchange ramp and cloverleaf loop radii
RAMP_LIMIT_MPS = 60 / 3.6
RB_ISLAND_M, RB_ENTRY_M = 12.0, 10.0     # roundabout circulating and entry/exit radii
U_TURN_R_M = 6.0
LOT_TURN_R_M, LOT_SPEED_MPS = 6.0, 3.0
INTERCHANGE_ENTRY_M = 150.0


@dataclass(frozen=True)
class Node:
    """A junction. ``entry_m``: distance from the centre where its manoeuvres start."""

    x: float
    y: float
    control: str           # signal | stop | twoway | roundabout | interchange
    entry_m: float
    cycle_s: float = 0.0
    offset_s: float = 0.0
    split: float = 0.5     # share of the cycle that is green for the east-west axis


@dataclass(frozen=True)
class Edge:
    """A directed road segment from node ``u`` to node ``v``.

    ``d0``/``d1``: unit travel direction leaving ``u`` / arriving at ``v``;
    ``bump_*``: optional S-curve (signed total bend angle, radius, start distance
    from ``u``); ``via``: sharp centreline corners ``(x, y, radius)`` rounded off
    by arcs (ring highway).
    """

    u: int
    v: int
    road: int
    d0: tuple[float, float]
    d1: tuple[float, float]
    length_m: float
    bump_theta: float = 0.0
    bump_r_m: float = 0.0
    bump_start_m: float = 0.0
    via: tuple[tuple[float, float, float], ...] = ()


@dataclass(frozen=True)
class Lot:
    """A parking lot on the right of edge ``edge``; its access joins the lane
    ``join_m`` metres from the edge's start node."""

    edge: int
    join_m: float
    aisle_m: float
    stall_left: bool


def _right(d: tuple[float, float]) -> tuple[float, float]:
    return (d[1], -d[0])


class RoadNetwork:
    """The directed road graph with all-pairs fastest routes."""

    def __init__(self, nodes: list[Node], edges: list[Edge], lots: list[Lot]) -> None:
        self.nodes = nodes
        self.edges = edges
        self.lots = lots
        self.edge_of: dict[tuple[int, int], int] = {(e.u, e.v): i for i, e in enumerate(edges)}
        self.out: list[list[int]] = [[] for _ in nodes]
        for e in edges:
            self.out[e.u].append(e.v)
        n = len(nodes)
        w = np.array([self.edge_time_s(i) for i in range(len(edges))])
        g = csr_matrix((w, ([e.u for e in edges], [e.v for e in edges])), shape=(n, n))
        self.time_s, self.pred = shortest_path(g, method="D", directed=True, return_predecessors=True)
        # edge graph: edge a->b may be followed by b->c unless c == a
        ne = len(edges)
        self.into: list[np.ndarray] = [np.array([i for i, e in enumerate(edges) if e.v == k]) for k in range(n)]
        src, dst = [], []
        for i, e in enumerate(edges):
            for c in self.out[e.v]:
                if c != e.u:
                    src.append(i)
                    dst.append(self.edge_of[(e.v, c)])
        lg = csr_matrix((w[dst], (src, dst)), shape=(ne, ne))
        self.e_time, self.e_pred = shortest_path(lg, method="D", directed=True, return_predecessors=True)
        self.grid_nodes = np.array([i for i, nd in enumerate(nodes) if nd.control != "interchange"])
        self.interchanges = np.array([i for i, nd in enumerate(nodes) if nd.control == "interchange"])

    # ------------------------------------------------------------------ routing
    def edge_time_s(self, i: int) -> float:
        """Free-flow travel time of edge ``i`` plus the expected delay at its end node (s)."""
        e = self.edges[i]
        ctrl = self.nodes[e.v].control
        delay = {"signal": 15.0, "stop": 6.0, "roundabout": 5.0, "interchange": 0.0,
                 "twoway": 6.0 if e.road == LOCAL else 0.0}[ctrl]
        return e.length_m / SPEED_LIMIT_MPS[e.road] + delay

    def path(self, a: int, b: int) -> list[int]:
        """Fastest node path from ``a`` to ``b`` (inclusive)."""
        out = [b]
        while out[-1] != a:
            p = int(self.pred[a, out[-1]])
            if p < 0:
                raise ValueError(f"no route from {a} to {b}")
            out.append(p)
        return out[::-1]

    def route_no_reverse(self, prev: int, start: int, goal: int) -> list[int]:
        """Fastest node path ``start .. goal`` without any U-turn, arriving at
        ``start`` from ``prev`` (routing on the edge graph, so the first hop is
        never back to ``prev`` and no node is left the way it was entered)."""
        if start == goal:
            return [start]
        e0 = self.edge_of[(prev, start)]
        into = self.into[goal]
        f = into[int(np.argmin(self.e_time[e0, into]))]
        if not np.isfinite(self.e_time[e0, f]):
            return self.path(start, goal)
        chain = [f]
        while chain[-1] != e0:
            chain.append(int(self.e_pred[e0, chain[-1]]))
        return [start] + [self.edges[e].v for e in chain[::-1][1:]]

    # ----------------------------------------------------------------- geometry
    def lane_point(self, node: int, d: tuple[float, float], along_m: float, road: int) -> tuple[float, float]:
        """Point on the right-most lane of direction ``d`` at ``along_m`` from ``node``'s centre."""
        nd = self.nodes[node]
        w = LANE_OFFSET_M[road]
        r = _right(d)
        return (nd.x + along_m * d[0] + w * r[0], nd.y + along_m * d[1] + w * r[1])

    def trace_edge(self, b: PathBuilder, ei: int, speed: float, until_m: float | None = None) -> None:
        """Drive edge ``ei`` from the exit of its start node to the entry of its end
        node (or to ``until_m`` metres from the start node, straight edges only).
        ``speed``: multiplier of the speed limit."""
        e = self.edges[ei]
        vl = SPEED_LIMIT_MPS[e.road] * speed
        lab = ROAD_LABEL[e.road]
        lanes = LANES[e.road]
        w = LANE_OFFSET_M[e.road]
        if e.bump_r_m > 0:
            px, py = self.lane_point(e.u, e.d0, e.bump_start_m, e.road)
            b.straight_to(px, py, vl, lab, lanes)
            th, r = e.bump_theta, e.bump_r_m
            cl = CODE["curve"]
            b.arc(r, th, vl, cl)
            b.arc(r, -2 * th, vl, cl)
            b.arc(r, th, vl, cl)
        for cx, cy, rad in e.via:
            d_now = b.heading
            # next centreline direction: towards the end node from the corner
            nv = self.nodes[e.v]
            dx, dy = nv.x - cx, nv.y - cy
            nn = math.hypot(dx, dy)
            d_out = (dx / nn, dy / nn)
            turn = d_now[0] * d_out[1] - d_now[1] * d_out[0]
            ro = _right(d_out)
            c = intersect_lines((b.x, b.y), d_now, (cx + w * ro[0], cy + w * ro[1]), d_out)
            r_lane = rad + w if turn > 0 else rad - w
            a = (c[0] - b.x) * d_now[0] + (c[1] - b.y) * d_now[1] - r_lane
            b.straight(a, vl, lab, lanes)
            b.arc(r_lane, math.copysign(math.pi / 2, turn), vl, lab, lanes)
        if until_m is not None:
            px, py = self.lane_point(e.u, e.d0, until_m, e.road)
        else:
            px, py = self.lane_point(e.v, e.d1, -self.nodes[e.v].entry_m, e.road)
        b.straight_to(px, py, vl, lab, lanes)

    def trace_node(self, b: PathBuilder, e_in: int, e_out: int, speed: float) -> int:
        """Drive through the node between edges ``e_in`` and ``e_out`` (from its entry
        on the in-lane to its exit on the out-lane). Returns the manoeuvre code."""
        ei, eo = self.edges[e_in], self.edges[e_out]
        node = ei.v
        nd = self.nodes[node]
        d_in, d_out = ei.d1, eo.d0
        w_in, w_out = LANE_OFFSET_M[ei.road], LANE_OFFSET_M[eo.road]
        cross = d_in[0] * d_out[1] - d_in[1] * d_out[0]
        dot = d_in[0] * d_out[0] + d_in[1] * d_out[1]
        ex, ey = self.lane_point(node, d_out, nd.entry_m, eo.road)
        vl = min(SPEED_LIMIT_MPS[ei.road], SPEED_LIMIT_MPS[eo.road]) * speed
        if nd.control == "roundabout":
            turn = math.pi if dot < -0.5 else (0.0 if dot > 0.5 else math.copysign(math.pi / 2, cross))
            lab = CODE["u_turn"] if dot < -0.5 else CODE["roundabout"]
            re_, rc = RB_ENTRY_M, RB_ISLAND_M
            xc = math.sqrt((re_ + rc) ** 2 - (w_in + re_) ** 2)
            alpha = math.pi / 2 - math.atan2(w_in + re_, xc)
            b.straight(nd.entry_m - xc, vl, lab)
            b.arc(re_, -alpha, vl, lab)
            b.arc(rc, turn + 2 * alpha, vl, lab)
            b.arc(re_, -alpha, vl, lab)
            b.straight_to(ex, ey, vl, lab)
            return lab
        if dot > 0.5:                                     # straight through
            both_hw = ei.road == HIGHWAY and eo.road == HIGHWAY
            lanes = LANES[ei.road] if ei.road == eo.road else 1
            b.straight_to(ex, ey, vl, ROAD_LABEL[ei.road] if both_hw or nd.control != "interchange"
                          else CODE["ramp"], lanes)
            return CODE["straight"]
        if dot < -0.5:                                    # U-turn ("bulb" turn)
            lab = CODE["u_turn"]
            v_u = min(vl, 6.0)
            b.straight_to(nd.x, nd.y, v_u, lab)
            lat = w_in + w_out
            r, r1 = max(U_TURN_R_M, 0.5 * lat + 0.5), U_TURN_R_M
            beta = math.acos((lat + 2 * r1) / (2 * r + 2 * r1))
            b.arc(r1, -beta, v_u, lab)
            b.arc(r, math.pi + 2 * beta, v_u, lab)
            b.arc(r1, -beta, v_u, lab)
            b.straight_to(ex, ey, v_u, lab)
            return lab
        # 90-degree turns: corner of the in-lane and out-lane lines
        c = intersect_lines((b.x, b.y), d_in, (ex, ey), d_out)
        if nd.control == "interchange":
            lab = CODE["ramp"]
            vl = RAMP_LIMIT_MPS * speed
            if cross < 0:                                 # right movement: direct ramp
                a = (c[0] - b.x) * d_in[0] + (c[1] - b.y) * d_in[1] - R_RAMP_M
                b.straight(a, vl, lab)
                b.arc(R_RAMP_M, -math.pi / 2, vl, lab)
            else:                                         # left movement: cloverleaf loop
                a = (c[0] - b.x) * d_in[0] + (c[1] - b.y) * d_in[1] + R_LOOP_M
                b.straight(a, vl, lab)
                b.arc(R_LOOP_M, -1.5 * math.pi, vl, lab)
            b.straight_to(ex, ey, vl, lab)
            return lab
        r = R_LEFT_M if cross > 0 else R_RIGHT_M
        lab = CODE["left_turn"] if cross > 0 else CODE["right_turn"]
        a = (c[0] - b.x) * d_in[0] + (c[1] - b.y) * d_in[1] - r
        b.straight(a, vl, lab)
        b.arc(r, math.copysign(math.pi / 2, cross), vl, lab)
        b.straight_to(ex, ey, vl, lab)
        return lab

    def approach_control(self, e_in: int) -> str:
        """What a vehicle arriving over edge ``e_in`` must obey at its end node:
        signal | stop | yield | none."""
        e = self.edges[e_in]
        c = self.nodes[e.v].control
        if c == "twoway":
            return "stop" if e.road == LOCAL else "none"
        if c == "roundabout":
            return "yield"
        if c == "interchange":
            return "none"
        return c

    def signal_wait_s(self, node: int, d_in: tuple[float, float], t_s: float) -> float:
        """Seconds until the approach from direction ``d_in`` turns green at time ``t_s``."""
        nd = self.nodes[node]
        ph = (t_s + nd.offset_s) % nd.cycle_s
        g = nd.split * nd.cycle_s
        if abs(d_in[0]) > 0.5:    # east-west axis: green on [0, g)
            return 0.0 if ph < g else nd.cycle_s - ph
        return 0.0 if ph >= g else g - ph

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of all nodes, metres."""
        xs = [n.x for n in self.nodes]
        ys = [n.y for n in self.nodes]
        return min(xs), max(xs), min(ys), max(ys)


def build_network(grid_blocks: int, block_m: float, ring_margin_m: float,
                  rng: np.random.Generator) -> RoadNetwork:
    """Build the city. ``rng`` decides controls, curved segments and lots."""
    G, B, M = grid_blocks, block_m, ring_margin_m
    nodes: list[Node] = []
    idx: dict[tuple[int, int], int] = {}
    for i in range(G + 1):
        for j in range(G + 1):
            av, ah = i % 5 == 0, j % 5 == 0
            interior = 0 < i < G and 0 < j < G
            u = rng.random()
            if av and ah:
                ctrl = "signal"
            elif av or ah:
                ctrl = "signal" if u < 0.2 else "twoway"
            else:
                ctrl = "roundabout" if (interior and u < 0.1) else ("signal" if u < 0.16 else "stop")
            entry = 22.0 if ctrl == "roundabout" else (17.0 if (av or ah) else 14.0)
            cyc = float(rng.uniform(60, 100))
            idx[(i, j)] = len(nodes)
            nodes.append(Node(i * B, j * B, ctrl, entry, cyc, float(rng.uniform(0, cyc)),
                              float(rng.uniform(0.4, 0.6))))
    edges: list[Edge] = []

    def add(u: int, v: int, road: int, **kw) -> None:
        a, b = nodes[u], nodes[v]
        L = math.hypot(b.x - a.x, b.y - a.y)
        d = ((b.x - a.x) / L, (b.y - a.y) / L)
        edges.append(Edge(u, v, road, d, d, L, **kw))

    for i in range(G + 1):
        for j in range(G + 1):
            for di, dj in ((1, 0), (0, 1)):
                if i + di > G or j + dj > G:
                    continue
                u, v = idx[(i, j)], idx[(i + di, j + dj)]
                road = ARTERIAL if (di == 1 and j % 5 == 0) or (dj == 1 and i % 5 == 0) else LOCAL
                avail = B - nodes[u].entry_m - nodes[v].entry_m
                kw_f: dict = {}
                kw_r: dict = {}
                if rng.random() < (0.3 if road == LOCAL else 0.15) and avail > 60:
                    th = math.radians(rng.uniform(12, 22) if road == LOCAL else rng.uniform(5, 9))
                    th *= 1 if rng.random() < 0.5 else -1
                    blen = avail * rng.uniform(0.55, 0.85)
                    r = blen / (4 * math.sin(abs(th)))
                    kw_f = dict(bump_theta=th, bump_r_m=r, bump_start_m=nodes[u].entry_m + (avail - blen) / 2)
                    kw_r = dict(bump_theta=-th, bump_r_m=r, bump_start_m=nodes[v].entry_m + (avail - blen) / 2)
                add(u, v, road, **kw_f)
                add(v, u, road, **kw_r)

    # ring highway with interchanges at the arterial ends, counter-clockwise order
    ext = G * B
    art = [k * B for k in range(0, G + 1, 5)]
    ring: list[tuple[float, float, tuple[int, int] | None]] = []
    ring += [(ext + M, y, (G, round(y / B))) for y in art]
    ring += [(x, ext + M, (round(x / B), G)) for x in art[::-1]]
    ring += [(-M, y, (0, round(y / B))) for y in art[::-1]]
    ring += [(x, -M, (round(x / B), 0)) for x in art]
    first = len(nodes)
    for x, y, g in ring:
        nodes.append(Node(x, y, "interchange", INTERCHANGE_ENTRY_M))
        k = len(nodes) - 1
        add(idx[g], k, CONNECTOR)
        add(k, idx[g], CONNECTOR)
    corners = {0: (ext + M, ext + M), 1: (-M, ext + M), 2: (-M, -M), 3: (ext + M, -M)}
    rk = 0.6 * M
    nr = len(ring)
    per_side = len(art)
    for a in range(nr):
        b = (a + 1) % nr
        ua, ub = first + a, first + b
        pa, pb = nodes[ua], nodes[ub]
        if (a + 1) % per_side == 0:                       # crosses a corner
            cx, cy = corners[a // per_side]
            l1 = math.hypot(cx - pa.x, cy - pa.y)
            l2 = math.hypot(pb.x - cx, pb.y - cy)
            d0 = ((cx - pa.x) / l1, (cy - pa.y) / l1)
            d1 = ((pb.x - cx) / l2, (pb.y - cy) / l2)
            L = l1 + l2 - (2 - math.pi / 2) * rk
            edges.append(Edge(ua, ub, HIGHWAY, d0, d1, L, via=((cx, cy, rk),)))
            edges.append(Edge(ub, ua, HIGHWAY, (-d1[0], -d1[1]), (-d0[0], -d0[1]), L, via=((cx, cy, rk),)))
        else:
            add(ua, ub, HIGHWAY)
            add(ub, ua, HIGHWAY)

    lots: list[Lot] = []
    for k, e in enumerate(edges):
        if e.road not in (LOCAL, ARTERIAL) or e.bump_r_m > 0:
            continue
        lo = nodes[e.u].entry_m + 12.0
        hi = e.length_m - nodes[e.v].entry_m - 12.0 - LOT_TURN_R_M
        if hi > lo and rng.random() < 0.25:
            lots.append(Lot(k, float(rng.uniform(lo, hi)), float(rng.uniform(20, 60)), bool(rng.random() < 0.5)))
    return RoadNetwork(nodes, edges, lots)
