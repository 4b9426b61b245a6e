"""The report's Plotly figures, built from :mod:`curation.report.collect`'s numbers (no lake access).

Each function returns a ``plotly.graph_objects.Figure`` (or None when there is nothing to draw),
the cluster browser's a plain figure dict;
:mod:`curation.report.render` serialises them (numpy arrays travel as typed arrays) and the page
draws them with the plotly.js bundled inline.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import plotly.graph_objects as go
import plotly.io as pio

from curation.report.collect import (
    REASONS,
    BrowserItem,
    MapData,
    ReportData,
    metric_stratum,
)

#: one colour per selection reason, on the map and in the charts
REASON_COLORS: dict[str, str] = {"novel_cluster": "#d62728", "novel_singleton": "#9467bd",
                                 "familiar": "#2ca02c", "random_fill": "#7f7f7f"}
#: member groups of the cluster browser's futures plot, drawn in this order (selected on top)
MEMBER_GROUPS: tuple[tuple[str, str], ...] = (("members", "#1f77b4"), ("labeled", "#ff7f0e"),
                                              ("selected", "#d62728"))
_LAYOUT: dict[str, Any] = {"template": "none", "font": {"size": 11}, "hovermode": "closest",
                           "paper_bgcolor": "white", "plot_bgcolor": "white"}


def _fig(height: int, **layout: Any) -> go.Figure:
    return go.Figure(layout={**_LAYOUT, "height": height, "margin": {"l": 50, "r": 20, "t": 30, "b": 40},
                             **layout})


# ---- where ------------------------------------------------------------------------------------------
def map_figure(m: MapData) -> go.Figure:
    """States in the map frame coloured by novelty, selected states on top, log paths underneath;
    a dropdown shows one drive-log date or all."""
    fig = _fig(640, xaxis={"title": "x (m, map frame)", "scaleanchor": "y", "zeroline": False},
               yaxis={"title": "y (m)", "zeroline": False}, legend={"orientation": "h", "y": -0.12},
               coloraxis={"colorscale": "Viridis", "cmin": 0, "cmax": novelty_scale(m),
                          "colorbar": {"title": {"text": "novelty"}, "len": 0.6}})
    owner: list[str] = []  # the date of each trace
    for di, d in enumerate(m.dates):
        p = m.paths[d]
        fig.add_trace(go.Scattergl(x=p["x"], y=p["y"], mode="lines", name="drive-log paths",
                                   legendgroup="paths", showlegend=di == 0, hoverinfo="skip",
                                   line={"color": "rgba(120,120,120,0.45)", "width": 1}))
        owner.append(d)
        s = m.states[d]
        hover = "cluster %{customdata[0]}<br>novelty %{customdata[1]:.2f}<extra>" + d + "</extra>"
        if m.scored:
            marker = {"size": 4, "color": np.nan_to_num(s["novelty"], nan=0.0), "coloraxis": "coloraxis",
                      "opacity": 0.75}
        else:
            marker = {"size": 4, "color": "#1f77b4", "opacity": 0.5}
            hover = "cluster %{customdata[0]}<extra>" + d + "</extra>"
        fig.add_trace(go.Scattergl(x=s["x"], y=s["y"], mode="markers", name="states (sampled)",
                                   legendgroup="states", showlegend=di == 0, marker=marker,
                                   customdata=np.stack([s["cluster"], np.nan_to_num(s["novelty"], nan=-1)], axis=1).astype(np.float32),
                                   hovertemplate=hover))
        owner.append(d)
        sel = m.selected[d]
        reasons = np.asarray(sel["reason"], dtype=object)
        for r in REASONS:
            k = np.flatnonzero(reasons == r) if len(reasons) else np.zeros(0, np.int64)
            fig.add_trace(go.Scattergl(
                x=sel["x"][k], y=sel["y"][k], mode="markers",
                name=f"selected: {r}", legendgroup=r, showlegend=di == 0,
                marker={"size": 8, "symbol": "x", "color": REASON_COLORS[r],
                        "line": {"width": 0.5, "color": REASON_COLORS[r]}},
                text=[sel["state_id"][i] for i in k], hovertemplate="%{text}<extra>" + r + "</extra>"))
            owner.append(d)
    buttons = [{"label": "all dates", "method": "restyle", "args": [{"visible": [True] * len(owner)}]}]
    buttons += [{"label": d, "method": "restyle", "args": [{"visible": [o == d for o in owner]}]} for d in m.dates]
    fig.update_layout(updatemenus=[{"buttons": buttons, "x": 0, "xanchor": "left", "y": 1.08, "yanchor": "bottom",
                                    "direction": "down", "showactive": True}])
    return fig


def novelty_scale(m: MapData, q: float = 95.0) -> float:
    """Top of the map's colour scale: the ``q``-th percentile of the drawn states' novelty (a
    distance, unbounded: SPEC §5), so a few far-off states do not wash out the rest; 1 when none
    is scored above 0."""
    values = np.concatenate([s["novelty"][np.isfinite(s["novelty"])] for s in m.states.values()] or [np.zeros(0)])
    top = float(np.percentile(values, q)) if len(values) else 0.0
    return round(top, 2) if top > 0 else 1.0


# ---- what -------------------------------------------------------------------------------------------
# The browser draws two small figures for each of a few hundred clusters: they are plain dicts (Plotly's
# figure JSON) sharing one layout per kind, since building and validating a go.Figure for each would
# take most of the report's time and repeat the same layout a few hundred times in the page.

def _plain_layout(**layout: Any) -> dict[str, Any]:
    return json.loads(pio.to_json(_fig(300, margin={"l": 45, "r": 10, "t": 10, "b": 40},
                                       legend={"orientation": "h", "y": -0.25}, **layout).layout, validate=False))


#: the layouts the browser's figures share (``layout_ref`` of :func:`futures_figure` / :func:`sizes_figure`)
BROWSER_LAYOUTS: dict[str, dict[str, Any]] = {}


def browser_layouts() -> dict[str, dict[str, Any]]:
    """``layout_ref`` → the layout of that kind of browser figure."""
    if not BROWSER_LAYOUTS:
        BROWSER_LAYOUTS["futures"] = _plain_layout(
            xaxis={"title": {"text": "forward (m)"}, "zeroline": True},
            yaxis={"title": {"text": "left (m)"}, "scaleanchor": "x", "zeroline": True}, showlegend=True)
        BROWSER_LAYOUTS["sizes"] = _plain_layout(
            xaxis={"type": "category", "title": {"text": "drive-log date"}},
            yaxis={"title": {"text": "states"}, "rangemode": "tozero"})
    return BROWSER_LAYOUTS


def futures_figure(it: BrowserItem) -> dict[str, Any]:
    """The drawn members' future paths in the vehicle frame (forward x, left y), by group: one
    line trace per group, paths separated by gaps."""
    data = []
    for group, color in MEMBER_GROUPS:
        paths = it.futures.get(group, [])
        if not paths:
            continue
        xs: list[float | None] = []
        ys: list[float | None] = []
        for p in paths:
            xs += [0.0, *np.round(p[:, 0], 2).tolist(), None]
            ys += [0.0, *np.round(p[:, 1], 2).tolist(), None]
        data.append({"type": "scatter", "x": xs, "y": ys, "mode": "lines", "name": f"{group} ({len(paths)})",
                     "hoverinfo": "skip", "opacity": 0.9 if group != "members" else 0.45,
                     "line": {"color": color, "width": 1.5 if group != "members" else 1}})
    return {"data": data, "layout_ref": "futures"}


def sizes_figure(it: BrowserItem) -> dict[str, Any]:
    """Members per drive-log date (bars) and the cluster's size as the nights came in (line)."""
    d = [s[0] for s in it.sizes]
    return {"data": [
        {"type": "bar", "x": d, "y": [s[1] for s in it.sizes], "name": "members from that date",
         "marker": {"color": "#9ecae1"}},
        {"type": "scatter", "x": d, "y": [s[2] for s in it.sizes], "mode": "lines+markers",
         "name": "size after that night", "line": {"color": "#08519c"}},
    ], "layout_ref": "sizes"}


# ---- why and how much -------------------------------------------------------------------------------
def selection_figure(sel: dict[str, Any]) -> go.Figure | None:
    """Per kind of candidate: what existed (clusters / states) against what the selection reached."""
    if not sel:
        return None
    fig = _fig(320, barmode="group", legend={"orientation": "h", "y": -0.2},
               yaxis={"title": "count", "type": "log"}, xaxis={"type": "category"})
    kinds = [k["kind"] for k in sel["kinds"]]
    series = [("candidate clusters", "clusters", "#c6dbef"), ("clusters reached", "reached", "#3182bd"),
              ("unlabeled candidate states", "unlabeled", "#fdd0a2"), ("states selected", "selected", "#e6550d")]
    for name, key, color in series:
        fig.add_trace(go.Bar(x=kinds, y=[k[key] for k in sel["kinds"]], name=name, marker_color=color,
                             texttemplate="%{y:,}", textposition="outside"))
    if sel["random_fill"]:
        fig.add_trace(go.Bar(x=["random_fill"], y=[sel["random_fill"]], name="random fill",
                             marker_color=REASON_COLORS["random_fill"]))
    return fig


def coverage_figure(coverage: list[dict[str, Any]]) -> go.Figure | None:
    """Share of clusters with a labeled member, and of states labeled, per cluster-size bucket."""
    if not coverage:
        return None
    x = [f"size {r['size_bucket']}" for r in coverage]
    fig = _fig(300, barmode="group", yaxis={"title": "share", "tickformat": ".0%", "rangemode": "tozero"},
               xaxis={"type": "category"}, legend={"orientation": "h", "y": -0.2})
    fig.add_trace(go.Bar(x=x, y=[r["cluster_share"] for r in coverage], name="clusters with a labeled member",
                         customdata=[[r["clusters_labeled"], r["clusters"]] for r in coverage],
                         hovertemplate="%{customdata[0]:,} of %{customdata[1]:,} clusters<extra></extra>"))
    fig.add_trace(go.Bar(x=x, y=[r["state_share"] for r in coverage], name="states labeled",
                         customdata=[[r["states_labeled"], r["states"]] for r in coverage],
                         hovertemplate="%{customdata[0]:,} of %{customdata[1]:,} states<extra></extra>"))
    return fig


def nights_figure(rd: ReportData) -> go.Figure | None:
    """What each night brought. With labels: its states by novelty class and their mean novelty;
    on a cold-start lake (nothing labeled, so everything is novel by definition): the clusters first
    seen that night instead."""
    if not rd.nights:
        return None
    d = [r["date"].isoformat() for r in rd.nights]
    if rd.n_labeled == 0:
        fig = _fig(300, xaxis={"type": "category", "title": "drive-log date"}, yaxis={"title": "clusters"},
                   legend={"orientation": "h", "y": -0.3})
        fig.add_trace(go.Bar(x=d, y=[r["new_clusters"] for r in rd.nights], name="clusters first seen that night",
                             marker_color="#3182bd"))
        fig.add_trace(go.Bar(x=d, y=[r["clusters"] - r["new_clusters"] for r in rd.nights],
                             name="clusters seen before", marker_color="#c6dbef"))
        fig.update_layout(barmode="stack")
        return fig
    fig = _fig(320, barmode="stack", xaxis={"type": "category", "title": "drive-log date"},
               yaxis={"title": "states"}, legend={"orientation": "h", "y": -0.3},
               margin={"l": 50, "r": 80, "t": 30, "b": 40},
               yaxis2={"title": "mean novelty (novel)", "overlaying": "y", "side": "right",
                       "rangemode": "tozero", "showgrid": False})
    for name, key, color in (("familiar", "familiar_states", "#2ca02c"),
                             ("in novel clusters", "novel_cluster_states", "#d62728"),
                             ("novel singletons", "novel_singleton_states", "#9467bd"),
                             ("not clustered yet", "unclustered", "#bdbdbd")):
        fig.add_trace(go.Bar(x=d, y=[r[key] for r in rd.nights], name=name, marker_color=color))
    fig.add_trace(go.Scatter(x=d, y=[r["mean_novelty_of_novel"] for r in rd.nights], yaxis="y2",
                             mode="lines+markers", name="mean novelty (novel states)", line={"color": "black"}))
    return fig


def metrics_figures(metrics: list[dict[str, Any]], names: tuple[str, ...] = ("minADE_5", "MissRate_2_5")
                    ) -> list[tuple[str, go.Figure]]:
    """One figure per metric: each model's value over the retraining runs (model against the
    constant-velocity baseline), and per stratum when the experiment scored strata."""
    out: list[tuple[str, go.Figure]] = []
    if not metrics:
        return out
    runs = sorted({(str(r["created_at"]), r["run_id"]) for r in metrics})
    order = [r for _, r in runs]
    for name in names:
        rows = [r for r in metrics if metric_stratum(r["metric"])[0] == name]
        if not rows:
            continue
        fig = _fig(300, xaxis={"type": "category", "title": "retraining run", "categoryorder": "array",
                               "categoryarray": order}, yaxis={"title": name}, legend={"orientation": "h", "y": -0.35})
        keys = sorted({(r["model"], metric_stratum(r["metric"])[1] or "") for r in rows})
        for model, stratum in keys:
            pts = sorted((order.index(r["run_id"]), r) for r in rows
                         if r["model"] == model and (metric_stratum(r["metric"])[1] or "") == stratum)
            label = model + (f" · {stratum}" if stratum else "")
            fig.add_trace(go.Scatter(
                x=[r["run_id"] for _, r in pts], y=[r["value"] for _, r in pts], mode="lines+markers", name=label,
                line={"dash": "dot" if model == "constant_velocity" else "solid"},
                customdata=[[r["pool_size"], r["test_states"]] for _, r in pts],
                hovertemplate="%{y:.3f}<br>pool %{customdata[0]:,}, test %{customdata[1]:,}<extra>" + label
                              + "</extra>"))
        out.append((name, fig))
    return out
