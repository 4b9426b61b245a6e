"""The report page: every section present, nothing fetched from the network, sampling said."""

from __future__ import annotations

import json
import re
from pathlib import Path

import duckdb
import numpy as np
import pyarrow as pa
import pytest
from markupsafe import escape

from curation.errors import LakeError
from curation.report import ReportConfig, build_report
from curation.report.collect import _ordinal, _paths, draw_members
from curation.report.render import SECTIONS


@pytest.fixture(scope="module")
def page(two_nights_src: Path, tmp_path_factory: pytest.TempPathFactory) -> str:
    out = tmp_path_factory.mktemp("page") / "report.html"
    build_report(two_nights_src, out=out, config=ReportConfig(map_states=1000, seed=1))
    return out.read_text()


def _section(page: str, sid: str) -> str:
    start = page.index(f'<section id="{sid}"')
    return page[start:page.index("</section>", start)]


def test_every_section_is_on_the_page_in_order(page: str) -> None:
    at = [page.index(f'<section id="{sid}" data-section>') for sid, _, _ in SECTIONS]
    assert at == sorted(at)
    for sid, heading, label in SECTIONS:
        assert f"<h2>{escape(heading)}</h2>" in _section(page, sid), sid
        assert f'<a href="#{sid}">{label}</a>' in page


def test_sections_hold_the_lake_after_two_nights(page: str, two_nights_src: Path) -> None:
    from curation.lake import Lake

    lake = Lake(two_nights_src)
    n_states = lake.read("trajectory_states", columns=["state_id"]).num_rows
    n_labeled = len(set(lake.read("labels", columns=["state_id"]).column("state_id").to_pylist()))
    summary = _section(page, "summary")
    assert f"<b>{n_states:,}</b><span>trajectory-states</span>" in summary
    assert f"<b>{n_labeled:,}</b><span>labeled states</span>" in summary
    assert "2024-03-04 … 2024-03-05" in summary
    # the browser lists clusters with their members' futures; the selection table names its reasons
    assert _section(page, "clusters").count("<tr data-id=") > 0
    sel = _section(page, "selection")
    assert "<th>novel_cluster</th>" in sel and "Against the candidates available" in sel
    # labels exist, so the nights chart is the novelty one, not the cold-start notice
    assert "Cold start" not in _section(page, "nights")
    figs = json.loads(re.search(r'<script type="application/json" id="figures">(.*?)</script>', page, re.DOTALL).group(1))
    for key in ("map", "selection", "coverage", "nights"):
        assert figs[key]["data"], key
    # each browsed cluster has both of its figures, sharing the two browser layouts
    browser = json.loads(re.search(r'<script type="application/json" id="browser">(.*?)</script>', page, re.DOTALL).group(1))
    assert browser and all(figs[b["futures"]]["layout_ref"] == "futures" and figs[b["sizes"]]["layout_ref"] == "sizes"
                           for b in browser.values())
    assert {"layout-futures", "layout-sizes"} <= figs.keys()


def test_the_page_works_offline(page: str) -> None:
    """Nothing is fetched: no script, stylesheet, image or font has a URL; plotly.js is inlined
    (its own code mentions URLs, e.g. for map tiles this page does not draw, so only the markup
    and the figures are searched for them)."""
    scripts = re.findall(r"<script\b([^>]*)>(.*?)</script>", page, re.DOTALL)
    assert all("src" not in attrs for attrs, _ in scripts)
    markup = re.sub(r"<script\b[^>]*>.*?</script>", "", page, flags=re.DOTALL)
    assert not re.search(r"<link\b|<img\b|<iframe\b|@import|url\(", markup)
    assert not re.search(r"https?:|(?:src|href)\s*=\s*[\"']?//", markup)
    figures = next(body for attrs, body in scripts if 'id="figures"' in attrs)
    assert "http" not in figures
    bundle = max((body for _, body in scripts), key=len)
    assert len(bundle) > 3_000_000 and "plotly.js" in bundle[:2000]  # the bundle itself, not a reference to it


def test_the_page_says_what_it_sampled(page: str, two_nights_src: Path) -> None:
    from curation.lake import Lake

    n = Lake(two_nights_src).read("trajectory_states", columns=["state_id"]).num_rows
    assert n > 1000
    sampling = _section(page, "sampling")
    assert f"map: 1,000 of {n:,} states drawn (uniform random, seed 1)" in sampling
    assert "map_states = 1000" in sampling
    figs = json.loads(re.search(r'<script type="application/json" id="figures">(.*?)</script>', page, re.DOTALL).group(1))
    drawn = sum(int(t["customdata"]["shape"].split(",")[0])  # numpy arrays travel as typed arrays
                for t in figs["map"]["data"] if t.get("name") == "states (sampled)")
    assert drawn == 1000


def test_unknown_run_and_empty_lake_are_errors(two_nights_src: Path, tmp_path: Path) -> None:
    with pytest.raises(LakeError, match="no run 'nope'"):
        build_report(two_nights_src, run_id="nope", out=tmp_path / "r.html")
    with pytest.raises(LakeError, match="no trajectory_states"):
        build_report(tmp_path / "empty", out=tmp_path / "r.html")


@pytest.mark.parametrize("field,value", [("map_states", 0), ("members_per_cluster", -1), ("runs_shown", 2.5),
                                         ("map_selected", True)], ids=["zero", "negative", "float", "bool"])
def test_config_rejects_bad_caps(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=f"ReportConfig.{field} must be a positive integer"):
        ReportConfig(**{field: value})


def test_paths_break_between_logs_gaps_and_dates() -> None:
    """Every keyframe (step 1): one NaN vertex where the log changes or samples are > 5 s apart;
    each date's paths start with a real vertex."""
    import datetime as dt

    d1, d2 = dt.date(2024, 3, 4), dt.date(2024, 3, 5)
    states = pa.table({
        "date": [d1, d1, d1, d1, d1, d2, d2],
        "log_id": ["a", "a", "a", "b", "b", "c", "c"],
        "timestamp_us": [0, 500_000, 9_000_000, 0, 500_000, 0, 500_000],
        "x": [0.0, 1.0, 2.0, 10.0, 11.0, 20.0, 21.0],
        "y": [0.0, 0.0, 0.0, 5.0, 5.0, 7.0, 7.0],
    })
    con = duckdb.connect(":memory:")
    con.register("states", states)
    out = _paths(con, 1, ["2024-03-04", "2024-03-05"])
    np.testing.assert_array_equal(out["2024-03-04"]["x"], [0, 1, np.nan, 2, np.nan, 10, 11])
    np.testing.assert_array_equal(out["2024-03-04"]["y"], [0, 0, np.nan, 0, np.nan, 5, 5])
    np.testing.assert_array_equal(out["2024-03-05"]["x"], [20, 21])


def test_draw_members_caps_and_puts_selected_and_labeled_first() -> None:
    rng = np.random.default_rng(0)
    cluster = np.repeat([1, 2, 3], [40, 3, 30])
    selected = np.zeros(len(cluster), bool)
    labeled = np.zeros(len(cluster), bool)
    selected[:20] = True  # cluster 1: 20 selected, 10 labeled
    labeled[20:30] = True
    labeled[43:45] = True  # cluster 3: 2 labeled
    keep, cat = draw_members(cluster, selected, labeled, cap=8, rng=rng)
    assert len(set(keep.tolist())) == len(keep)
    per = {c: keep[cluster[keep] == c] for c in (1, 2, 3)}
    assert [len(per[c]) for c in (1, 2, 3)] == [8, 3, 8]
    # a quarter of the cap (2) is kept for selected and for labeled members, the rest drawn from all
    # that are left: cluster 1 shows at least 2 of each, cluster 3 both its labeled members
    sel1, lab1, _ = np.bincount(cat[per[1]], minlength=3).tolist()
    assert sel1 >= 2 and lab1 >= 2
    assert np.bincount(cat[per[3]], minlength=3).tolist() == [0, 2, 6]
    assert sorted(per[2].tolist()) == [40, 41, 42]


@pytest.mark.parametrize("n,text", [(1, "1st"), (2, "2nd"), (3, "3rd"), (4, "4th"), (11, "11th"), (12, "12th"),
                                    (13, "13th"), (22, "22nd"), (101, "101st"), (112, "112th")],
                         ids=lambda v: str(v))
def test_path_step_is_said_as_an_ordinal(n: int, text: str) -> None:
    assert _ordinal(n) == text


@pytest.mark.parametrize("novelty,top", [
    ({"a": np.arange(0, 101, dtype=np.float32)}, 95.0),  # a distance, not a share: the 95th percentile
    ({"a": np.array([0, 0, 0], np.float32), "b": np.array([np.nan], np.float32)}, 1.0),  # all familiar
    ({"a": np.array([np.nan, np.nan], np.float32)}, 1.0),  # nothing scored (nothing labeled)
    ({"a": np.array([2.0, np.nan], np.float32), "b": np.array([4.0], np.float32)}, 3.9),  # over every date
], ids=["spread", "all-familiar", "unscored", "two-dates"])
def test_map_colour_scale_follows_the_novelty_distances(novelty: dict[str, np.ndarray], top: float) -> None:
    from curation.report.collect import MapData
    from curation.report.figures import novelty_scale

    m = MapData(dates=list(novelty), states={d: {"novelty": v} for d, v in novelty.items()}, selected={}, paths={})
    assert novelty_scale(m) == pytest.approx(top)


def test_cold_start_lake_says_why_novelty_is_not_drawn(tagged_lake: Path, tmp_path: Path) -> None:
    """Clustered, nothing labeled, nothing selected: the nights chart counts new clusters instead
    of a flat line at 1.0, the map draws one colour, and the page says both."""
    page = Path(str(build_report(tagged_lake, out=tmp_path / "r.html"))).read_text()
    assert "Cold start: nothing is labeled yet" in _section(page, "nights")
    assert "novelty is not scored: states are drawn in one colour" in _section(page, "map")
    assert "no selection yet" in _section(page, "selection")
    assert "nothing is labeled yet: every state is novel by definition" in _section(page, "summary")
    figs = json.loads(re.search(r'<script type="application/json" id="figures">(.*?)</script>', page,
                                re.DOTALL).group(1))
    assert [t["name"] for t in figs["nights"]["data"]] == ["clusters first seen that night", "clusters seen before"]


@pytest.mark.parametrize("counts,expected", [
    ({"exact": False, "states": 1000, "micro_clusters": 120, "resolution": "micro-clusters of radius 1 (= 0.1 tau)"},
     ("clustering run c1 took the approximate path: 1,000 states summarised as 120 micro-clusters (micro-clusters "
      "of radius 1 (= 0.1 tau)); its clusters are average linkage over that summary, not exact UPGMA over every "
      "state; 250 of 1,000 clustered states (25.0%) are in clusters marked exact")),
    ({"exact": True, "states": 1000, "micro_clusters": 1000, "resolution": "exact"}, None),
], ids=["coarsened-summary", "exact-summary"])
def test_approximate_clustering_is_a_warning(counts: dict, expected: str | None) -> None:
    from curation.report.collect import ReportData, warnings
    from curation.report.data import Runs

    runs = Runs([{"run_id": "c1", "command": "cluster", "status": "success", "counts": counts}])
    rd = ReportData(lake="x", run_id="c1", generated_at="", config=ReportConfig(), n_states=1000, n_clustered=1000,
                    n_labeled=5, n_exact=250)
    found = [w for w in warnings(rd, runs, "c1") if "approximate" in w]
    assert found == ([expected] if expected else [])
