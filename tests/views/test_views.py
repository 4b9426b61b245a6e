"""The analyst views of ``sql/views/`` on a hand-built lake, exact rows."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import pyarrow as pa
import pytest

from curation.select.testing import SEEN_AT, tagged_state, write_clusters_for, write_tagged_states
from curation.shell import connect_lake

T0 = 1_704_067_200_000_000
S = 1_000_000
D1, D2 = dt.date(2024, 1, 1), dt.date(2024, 1, 2)
VIEWS = ["cluster_summary", "labeled_coverage", "novel_states_by_date_vehicle", "novelty_over_time",
         "selections_per_run", "state_labels"]


def sid(log: str, t: int) -> str:
    return f"{log}@{T0 + t * S}"


# clusters: 1 = {A0, A1, B0} (A0 labeled → familiar), 2 = {A2, C0} (novel), singletons 3 = A3 (novel),
# 4 = B1 (labeled), 5 = C1 (novel); C2 is not clustered yet
ROWS = [
    tagged_state("A", 0, 1, novelty=1.0), tagged_state("A", 1, 1, novelty=2.0), tagged_state("A", 2, 2, novelty=3.0),
    tagged_state("A", 3, 3),
    tagged_state("B", 0, 1, vehicle_id="v2", novelty=4.0), tagged_state("B", 1, 4, vehicle_id="v2", novelty=5.0),
    tagged_state("C", 0, 2, date="2024-01-02", novelty=6.0), tagged_state("C", 1, 5, date="2024-01-02"),
    tagged_state("C", 2, None, date="2024-01-02"),
]


def _labels(ids: list[str]) -> pa.Table:
    return pa.table({"state_id": ids, "labeled_at": pa.array([SEEN_AT] * len(ids), pa.timestamp("us", tz="UTC")),
                     "source": ["manifest"] * len(ids), "run_id": ["lab"] * len(ids)})


@pytest.fixture(scope="module")
def views_lake(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("views") / "lake"
    lake = write_tagged_states(root, ROWS)
    write_clusters_for(lake, [r for r in ROWS if r["cluster_id"] is not None])
    lake.write("labels", _labels([sid("A", 0), sid("B", 1)]))
    t1, t2 = SEEN_AT, SEEN_AT + dt.timedelta(days=1)
    sel = pa.table({
        "run_id": ["r1", "r1", "r1", "r2", "r2"],
        "rank": pa.array([0, 1, 2, 0, 1], pa.int64()),
        "state_id": [sid("A", 2), sid("A", 3), sid("C", 0), sid("A", 1), sid("B", 0)],
        "reason": ["novel_cluster", "novel_singleton", "random_fill", "familiar", "familiar"],
        "cluster_id": pa.array([2, 3, 2, 1, 1], pa.int64()),
        "alpha": [0.5] * 3 + [0.0] * 2, "beta": [0.2] * 3 + [1.0] * 2,
        "budget": pa.array([3] * 3 + [2] * 2, pa.int64()), "seed": pa.array([0] * 3 + [7] * 2, pa.int64()),
        "selected_at": pa.array([t1] * 3 + [t2] * 2, pa.timestamp("us", tz="UTC")),
    })
    lake.write("selections", sel)
    return root


def rows(root: Path, view: str) -> list[dict]:
    con, names = connect_lake(root)
    assert view in names
    return con.sql(f"SELECT * FROM {view}").to_arrow_table().to_pylist()


def test_all_views_register(views_lake: Path):
    _, names = connect_lake(views_lake)
    assert sorted(n for n in names if n in VIEWS) == VIEWS


def test_state_labels_is_the_one_novelty_rule(views_lake: Path):
    """The base view agrees, state by state, with the novel counts the other views report."""
    con, _ = connect_lake(views_lake)
    per_day = con.sql("SELECT date, sum(novel_states) FROM novel_states_by_date_vehicle GROUP BY date "
                      "ORDER BY date").fetchall()
    base = con.sql("SELECT date, count(*) FILTER (WHERE is_novel) FROM state_labels GROUP BY date "
                   "ORDER BY date").fetchall()
    assert per_day == base
    unclustered = con.sql("SELECT count(*) FROM state_labels WHERE cluster_id IS NULL AND is_novel IS NOT NULL")
    assert unclustered.fetchall() == [(0,)]


def test_novel_states_by_date_vehicle(views_lake: Path):
    cols = ["states", "novel_states", "in_novel_clusters", "novel_singletons", "labeled_states", "unclustered_states"]
    assert rows(views_lake, "novel_states_by_date_vehicle") == [
        {"date": D1, "vehicle_id": "v1"} | dict(zip(cols, [4, 2, 1, 1, 1, 0], strict=True)),
        {"date": D1, "vehicle_id": "v2"} | dict(zip(cols, [2, 0, 0, 0, 1, 0], strict=True)),
        {"date": D2, "vehicle_id": "v1"} | dict(zip(cols, [3, 2, 1, 1, 0, 1], strict=True)),
    ]


def test_novelty_over_time(views_lake: Path):
    assert rows(views_lake, "novelty_over_time") == [
        {"date": D1, "states": 6, "novel_states": 2, "novel_share": 2 / 6, "mean_novelty": 3.0},
        {"date": D2, "states": 3, "novel_states": 2, "novel_share": 1.0, "mean_novelty": 6.0},
    ]


def test_cluster_summary(views_lake: Path):
    def row(c, size, single, n_lab, rep, first, last):
        return {"cluster_id": c, "size": size, "is_singleton": single, "n_labeled": n_lab,
                "labeled_share": n_lab / size, "is_novel": n_lab == 0, "representative_state_id": rep,
                "mean_radius": 0.5, "first_date": first, "last_date": last,
                "first_seen_at": SEEN_AT, "last_seen_at": SEEN_AT}

    got = rows(views_lake, "cluster_summary")
    for r in got:  # DuckDB hands TIMESTAMPTZ back in the session time zone; compare instants
        r["first_seen_at"], r["last_seen_at"] = r["first_seen_at"].astimezone(dt.UTC), r["last_seen_at"].astimezone(dt.UTC)
    assert got == [
        row(1, 3, False, 1, sid("A", 0), D1, D1),
        row(2, 2, False, 0, sid("A", 2), D1, D2),
        row(3, 1, True, 0, sid("A", 3), D1, D1),
        row(4, 1, True, 1, sid("B", 1), D1, D1),
        row(5, 1, True, 0, sid("C", 1), D2, D2),
    ]


def test_labeled_coverage(views_lake: Path):
    assert rows(views_lake, "labeled_coverage") == [
        {"size_bucket": "1", "bucket_min": 1, "clusters": 3, "clusters_labeled": 1, "cluster_share": 1 / 3,
         "states": 3, "states_labeled": 1, "state_share": 1 / 3},
        {"size_bucket": "2-4", "bucket_min": 2, "clusters": 2, "clusters_labeled": 1, "cluster_share": 0.5,
         "states": 5, "states_labeled": 1, "state_share": 0.2},
    ]


def test_selections_per_run(views_lake: Path):
    got = rows(views_lake, "selections_per_run")
    for r in got:
        r["selected_at"] = r["selected_at"].astimezone(dt.UTC)
    assert got == [
        {"run_id": "r1", "selected_at": SEEN_AT, "alpha": 0.5, "beta": 0.2, "budget": 3, "seed": 0, "selected": 3,
         "novel_cluster": 1, "novel_singleton": 1, "familiar": 0, "random_fill": 1, "clusters": 2},
        {"run_id": "r2", "selected_at": SEEN_AT + dt.timedelta(days=1), "alpha": 0.0, "beta": 1.0, "budget": 2,
         "seed": 7, "selected": 2, "novel_cluster": 0, "novel_singleton": 0, "familiar": 2, "random_fill": 0,
         "clusters": 1},
    ]


def test_views_work_before_the_first_labels_run(tmp_path: Path):
    """Tables a lake has not written yet read as empty, so every view binds from the first run."""
    lake = write_tagged_states(tmp_path / "lake", ROWS[:3])
    con, names = connect_lake(lake.root)
    assert sorted(n for n in names if n in VIEWS) == sorted(VIEWS)
    assert con.sql("SELECT count(*) FROM selections_per_run").fetchall() == [(0,)]
    # nothing labeled: every state of the fixture is novel
    got = con.sql("SELECT sum(novel_states), sum(states) FROM novelty_over_time").fetchall()[0]
    assert got[0] == got[1] == 3
