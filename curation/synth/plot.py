"""Figure of a synthetic lake: network map with a few log paths, and future paths
in the vehicle frame (the quantity trajectory-states are built from)."""

from __future__ import annotations

import math
import os

import numpy as np

from .config import SynthConfig
from .fleet import make_network
from .geometry import PathBuilder, eval_path
from .network import HIGHWAY, RB_ISLAND_M, RoadNetwork

__all__ = ["plot_lake", "network_lines"]


def network_lines(net: RoadNetwork, step_m: float = 4.0) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """Lane centre polylines of every directed edge: list of (x (K,), y (K,), road type)."""
    out = []
    for i, e in enumerate(net.edges):
        x0, y0 = net.lane_point(e.u, e.d0, net.nodes[e.u].entry_m, e.road)
        b = PathBuilder(x0, y0, math.atan2(e.d0[1], e.d0[0]))
        net.trace_edge(b, i, 1.0)
        if not b._rows:
            continue
        p = b.build()
        s = np.linspace(0, p.total_length, max(2, int(p.total_length / step_m)))
        x, y, _, _ = eval_path(p, s)
        out.append((x, y, e.road))
    return out


def plot_lake(lake_dir: str | os.PathLike, cfg: SynthConfig, out_png: str | os.PathLike,
              n_logs: int = 6, n_futures: int = 400) -> None:
    """Draw ``n_logs`` logs of the lake on the map and ``n_futures`` 6-s future
    paths (x forward, y left) sampled from it; writes ``out_png``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pyarrow.dataset as ds

    net = make_network(cfg)
    t = ds.dataset(os.path.join(os.fspath(lake_dir), "drive_logs"), format="parquet",
                   partitioning="hive").to_table(columns=["log_id", "timestamp_us", "x", "y", "yaw", "maneuver"])
    df = {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}
    ids = np.unique(df["log_id"])
    rng = np.random.default_rng(1)

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(16, 8), gridspec_kw=dict(width_ratios=[1.15, 1]))
    for x, y, road in network_lines(net):
        ax1.plot(x, y, color="#9a9a9a" if road == HIGHWAY else "#c8c8c8",
                 lw=1.2 if road == HIGHWAY else 0.6, zorder=1)
    for nd in net.nodes:
        if nd.control == "roundabout":
            ax1.add_patch(plt.Circle((nd.x, nd.y), RB_ISLAND_M - 3, color="#d9e8d0", zorder=1))
        elif nd.control == "signal":
            ax1.plot(nd.x, nd.y, "s", ms=2.5, color="#e3a3a3", zorder=1)
    for lot in net.lots:
        e = net.edges[lot.edge]
        jx, jy = net.lane_point(e.u, e.d0, lot.join_m, e.road)
        ax1.plot(jx + 14 * e.d0[1], jy - 14 * e.d0[0], "s", ms=4, color="#cfd8ee", zorder=1)
    chosen = rng.choice(ids, size=min(n_logs, len(ids)), replace=False)
    colors = plt.cm.tab10(np.arange(len(chosen)))
    for c, lid in zip(colors, chosen, strict=True):
        m = df["log_id"] == lid
        ax1.plot(df["x"][m], df["y"][m], color=c, lw=1.1, zorder=3, label=str(lid))
        ax1.plot(df["x"][m][0], df["y"][m][0], "o", color=c, ms=5, zorder=4)
    ax1.set_aspect("equal")
    ax1.set_title(f"{len(chosen)} logs on the road network (o = start)")
    ax1.set_xlabel("x east [m]")
    ax1.set_ylabel("y north [m]")
    ax1.legend(fontsize=7, loc="lower left")

    # 6-s futures in the vehicle frame at random samples
    lid_all = df["log_id"]
    ts = df["timestamp_us"]
    starts = np.flatnonzero(np.r_[True, lid_all[1:] != lid_all[:-1]])
    ends = np.r_[starts[1:], len(ts)]
    man = df["maneuver"]
    cmap = {}
    for _ in range(n_futures):
        k = int(rng.integers(len(starts)))
        a, b = starts[k], ends[k]
        i = int(rng.integers(a, b))
        tt = ts[a:b]
        tk = ts[i] + np.arange(0, 6_000_001, 500_000)
        if tk[-1] > tt[-1]:
            continue
        fx = np.interp(tk, tt, df["x"][a:b]) - df["x"][i]
        fy = np.interp(tk, tt, df["y"][a:b]) - df["y"][i]
        h = df["yaw"][i]
        lx = math.cos(h) * fx + math.sin(h) * fy
        ly = -math.sin(h) * fx + math.cos(h) * fy
        lab = str(man[i])
        if lab not in cmap:
            cmap[lab] = plt.cm.tab20(len(cmap) % 20)
        ax2.plot(lx, ly, color=cmap[lab], lw=0.8, alpha=0.8)
    for lab, c in cmap.items():
        ax2.plot([], [], color=c, label=lab)
    ax2.set_aspect("equal")
    ax2.set_title(f"6-s future paths in the vehicle frame ({n_futures} random samples)")
    ax2.set_xlabel("forward [m]")
    ax2.set_ylabel("left [m]")
    ax2.legend(fontsize=7, ncol=2, loc="upper left")
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
