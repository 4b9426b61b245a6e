"""The summary's centroid index on disk, and the sort-free unique of small integers: each gives
exactly what the plain computation gives."""
from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy

from curation.cluster import kernels as K
from curation.cluster.store import read_micro_clusters
from curation.cluster import StreamConfig
from curation.cluster.index import (INDEX_DIR, Centroids, build_in_background, centroid_index, load_index,
                                    save_index, summary_digest)
from curation.cluster.stage import run_cluster
from curation.cluster.unique import unique_ints
from curation.lake import Lake
from curation.states import run_states
from curation.synth import SynthConfig, synthesize


COARSE = StreamConfig(exact_max_states=500, exact_max_pairs=0)


def _summary(rng: np.random.Generator, m: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    w = rng.integers(1, 9, m).astype(np.float64)
    return rng.normal(0, 2.0, (m, 27)) * w[:, None], w


@pytest.mark.unit
def test_saved_index_answers_as_the_built_one(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    lin, w = _summary(rng)
    lake = Lake(tmp_path / "lake")
    built = build_in_background(lin, w).result()
    digest = summary_digest(lin, w)
    save_index(lake, built, digest)
    got = load_index(lake, digest)
    assert got is not None
    q = Centroids(lin, w).rows(slice(None)) + rng.normal(0, 0.1, (4000, 27))
    for kw in ({"k": 8, "distance_upper_bound": 1.0}, {"k": 21}):
        a, b = built.query(q, **kw), got.query(q, **kw)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert np.array_equal(got.mean, built.mean) and np.array_equal(got.axes, built.axes)
    # built in the summary's order, written in leaf order with the summary's rows, and mapped as
    # it lies (read-only: nothing moved or copied at the load)
    assert built.rows is None and got.rows is not None
    assert isinstance(got.tree.data, np.memmap) and not got.tree.data.flags.writeable
    assert np.array_equal(np.asarray(built.tree.data)[got.rows], got.tree.data)
    assert np.array_equal(got.tree.indices, np.arange(len(w)))
    save_index(lake, got, digest)                   # in leaf order already: written as it lies
    again = load_index(lake, digest, leaf_order=False)
    assert again is not None and again.rows is not None and np.array_equal(again.rows, got.rows)
    assert np.array_equal(np.asarray(built.tree.data)[again.rows], again.tree.data)
    assert np.array_equal(again.tree.indices, np.arange(len(w)))
    a, b = built.query(q, k=21), again.query(q, k=21)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    # the background build is the plain build
    plain = centroid_index(Centroids(lin, w), leaf_order=False)
    assert np.array_equal(plain.tree.data, built.tree.data) and np.array_equal(plain.tree.indices, built.tree.indices)


@pytest.mark.unit
def test_an_index_built_in_another_memory_order_answers_as_the_plain_one(tmp_path: Path) -> None:
    """A tree built over the centroids laid out in a given order (a night's: the loaded tree's leaf
    order, then the new rows) has the plain build's rotation and answers, bit for bit; put in leaf
    order, or saved and loaded, it still does."""
    rng = np.random.default_rng(9)
    lin, w = _summary(rng)
    plain = centroid_index(Centroids(lin, w), leaf_order=False)
    old = centroid_index(Centroids(lin[:3000], w[:3000]))        # yesterday's tree, in leaf order
    assert old.rows is not None
    order = np.concatenate([old.rows, np.arange(3000, len(w))])
    q = Centroids(lin, w).rows(rng.integers(0, len(w), 2000)) + rng.normal(0, 0.15, (2000, 27))
    lake = Lake(tmp_path / "lake")
    digest = summary_digest(lin, w)
    built = build_in_background(lin, w, order=order).result()
    assert np.array_equal(built.rows, order) and np.array_equal(built.tree.data, np.asarray(plain.tree.data)[order])
    assert np.array_equal(built.mean, plain.mean) and np.array_equal(built.axes, plain.axes)
    save_index(lake, built, digest)
    loaded = load_index(lake, digest)
    assert loaded is not None and sorted(loaded.rows.tolist()) == list(range(len(w)))
    assert np.array_equal(loaded.tree.indices, np.arange(len(w)))
    for got in (built, centroid_index(Centroids(lin, w), order=order), loaded):
        for kw in ({"k": 8, "distance_upper_bound": 4.0}, {"k": 21}, {"k": 1}):
            want = plain.query(q, **kw)
            have = got.query(q, **kw)
            assert np.array_equal(want[0], have[0]) and np.array_equal(want[1], have[1])
        assert np.array_equal(got.points(np.arange(50)), plain.points(np.arange(50)))
    with pytest.raises(ValueError, match="order"):
        centroid_index(Centroids(lin, w), order=order[:-1])


@pytest.mark.unit
def test_an_index_of_the_earlier_format_is_read(tmp_path: Path) -> None:
    """Files written before the index kept its rows (format 2: the points in the summary's order)
    are read as they were written."""
    import curation.cluster.index as I

    rng = np.random.default_rng(10)
    lin, w = _summary(rng, 800)
    lake = Lake(tmp_path / "lake")
    digest = summary_digest(lin, w)
    plain = centroid_index(Centroids(lin, w), leaf_order=False)
    # a format-2 file as its writer wrote it: the tree's state arrays as they lie, no rows
    import scipy
    folder = tmp_path / "lake" / I.INDEX_DIR
    folder.mkdir(parents=True)
    arrays = I._state_arrays(plain) | {"meta": np.array(json.dumps({"format": 2, "digest": digest,
                                                                      "scipy": scipy.__version__, "m": 800}))}
    with open(folder / f"{digest[:16]}{I._SUFFIX}", "wb") as f:
        for name in I._ARRAYS[:-1]:
            np.lib.format.write_array(f, np.asarray(arrays[name]), allow_pickle=False)
    got = load_index(lake, digest, leaf_order=False)
    assert got is not None and got.rows is None and np.array_equal(got.tree.data, plain.tree.data)
    got = load_index(lake, digest)
    assert got is not None and got.rows is not None
    q = Centroids(lin, w).rows(slice(None)) + rng.normal(0, 0.1, (800, 27))
    a, b = plain.query(q, k=5), got.query(q, k=5)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


@pytest.mark.unit
def test_queries_in_spatial_order_answer_as_in_the_given_order() -> None:
    """The index searches the rows in grid order and puts the answers back: each row's neighbours
    and distances are those of the plain search in the rows' own order."""
    rng = np.random.default_rng(8)
    lin, w = _summary(rng)
    idx = centroid_index(Centroids(lin, w))
    near = Centroids(lin, w).rows(rng.integers(0, len(w), 3000)) + rng.normal(0, 0.15, (3000, 27))
    q = np.vstack([near, rng.normal(0, 2.0, (2000, 27))])[rng.permutation(5000)]
    order = idx.order(q)
    assert sorted(order.tolist()) == list(range(len(q))) and not np.array_equal(order, np.arange(len(q)))
    plain = centroid_index(Centroids(lin, w), leaf_order=False)     # the points in the summary's order
    assert plain.rows is None and idx.rows is not None
    assert np.array_equal(np.asarray(plain.tree.data)[idx.rows], idx.tree.data)
    for kw in ({"k": 8, "distance_upper_bound": 4.0}, {"k": 21}, {"k": 1}):
        d0, i0 = plain.tree.query(plain.rotate(q), **kw)
        for got in (idx.query(q, **kw), idx.query(q, ordered=True, **kw)):
            assert np.array_equal(d0, got[0]) and np.array_equal(i0, got[1])
    from curation.cluster.summary import _d_rows, nearest_within

    C = Centroids(lin, w)
    got = nearest_within(C, q, 4.0, index=idx, chunk=700)
    want = -np.ones(len(q), np.int64)
    d0, i0 = plain.tree.query(plain.rotate(q), k=8, distance_upper_bound=4.0 * (1 + 1e-9))
    for r in range(len(q)):
        cand = i0[r][np.isfinite(d0[r])]
        if len(cand):
            d = _d_rows(np.repeat(q[r:r + 1], len(cand), axis=0), C.rows(cand))
            if d.min() <= 4.0:
                want[r] = cand[int(np.argmin(d))]
    assert np.array_equal(got, want) and (got >= 0).sum() > 100


@pytest.mark.unit
def test_an_index_of_another_summary_or_a_bad_file_is_not_used(tmp_path: Path, caplog: pytest.LogCaptureFixture
                                                                ) -> None:
    rng = np.random.default_rng(4)
    lin, w = _summary(rng)
    lake = Lake(tmp_path / "lake")
    digest = summary_digest(lin, w)
    save_index(lake, centroid_index(Centroids(lin, w)), digest)
    lin2 = lin.copy()
    lin2[17, 3] += 1e-9                       # one centroid moved: another summary
    assert summary_digest(lin2, w) != digest
    assert load_index(lake, summary_digest(lin2, w)) is None
    w2 = w.copy()
    w2[5] += 1
    assert load_index(lake, summary_digest(lin, w2)) is None
    folder = Path(lake.root) / INDEX_DIR
    (only,) = list(folder.iterdir())
    only.write_bytes(only.read_bytes()[:1000])    # a torn file
    with caplog.at_level(logging.WARNING, logger="curation.cluster.index"):
        assert load_index(lake, digest) is None
    assert "could not be read" in caplog.text


@pytest.mark.unit
def test_an_index_written_by_another_scipy_is_not_used(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(5)
    lin, w = _summary(rng, 500)
    lake = Lake(tmp_path / "lake")
    digest = summary_digest(lin, w)
    monkeypatch.setattr(scipy, "__version__", "0.0.1")
    save_index(lake, centroid_index(Centroids(lin, w)), digest)
    monkeypatch.undo()
    assert load_index(lake, digest) is None


@pytest.mark.unit
def test_saving_keeps_one_index(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    lake = Lake(tmp_path / "lake")
    for _ in range(3):
        lin, w = _summary(rng, 300)
        save_index(lake, centroid_index(Centroids(lin, w)), summary_digest(lin, w))
    assert len(list((Path(lake.root) / INDEX_DIR).iterdir())) == 1


def add_day(src: Path, lake: Path, d: str) -> None:
    shutil.copytree(src / "drive_logs" / f"date={d}", lake / "drive_logs" / f"date={d}")


@pytest.fixture(scope="module")
def three_days(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("idx") / "lake"
    synthesize(root, SynthConfig(vehicles=2, days=3, seed=11, rows_target=45_000))
    return root


def test_a_night_on_the_saved_index_equals_a_night_that_builds_it(three_days: Path, tmp_path: Path,
                                                                   caplog: pytest.LogCaptureFixture) -> None:
    """Nights 2 and 3 of an approximate summary start from the index the night before saved; the
    same nights without it (deleted before each) give the same tables."""
    lakes = {}
    for kind in ("saved", "built"):
        lake = tmp_path / kind
        for i, d in enumerate(["2024-01-01", "2024-01-02", "2024-01-03"]):
            add_day(three_days, lake, d)
            run_states(lake)
            if kind == "built":
                shutil.rmtree(lake / INDEX_DIR, ignore_errors=True)
            caplog.clear()
            with caplog.at_level(logging.INFO, logger="curation.cluster.stage"):
                s = run_cluster(lake, config=COARSE)
            assert (lake / INDEX_DIR).is_dir() and len(list((lake / INDEX_DIR).iterdir())) == 1
            if i:
                assert s.mode == "incremental" and not s.counts["exact"]
                used = "centroid index: the saved one" in caplog.text
                assert used == (kind == "saved"), caplog.text
                assert "index_load_s" in s.timings
                # the night's tree is saved with its points in its leaf order (the summary's row of
                # each saved with them): the next night maps it as it lies, moving nothing
                (saved,) = list((lake / INDEX_DIR).iterdir())
                with open(saved, "rb") as f:
                    meta = json.loads(str(np.lib.format.read_array(f)))
                got = load_index(Lake(lake), meta["digest"], leaf_order=False)
                assert got is not None and got.rows is not None
                assert np.array_equal(got.tree.indices, np.arange(got.tree.n))
                assert isinstance(got.tree.data, np.memmap)
        lakes[kind] = Lake(lake)
    for name, drop in (("micro_clusters", ["created_run", "updated_run"]), ("assignments", ["run_id", "states_run_id"]),
                       ("clusters", ["first_seen_run", "first_seen_at", "last_seen_run", "last_seen_at"])):
        a, b = ((read_micro_clusters(lakes[k]) if name == "micro_clusters" else lakes[k].read(name)).drop_columns(drop)
                for k in ("saved", "built"))
        key = a.column_names[0] if name != "assignments" else "state_id"
        assert a.sort_by(key).equals(b.sort_by(key)), name


@pytest.mark.unit
@pytest.mark.parametrize("seed", range(6))
def test_unique_ints_is_np_unique(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cases = [rng.integers(0, 40, 1000), rng.integers(0, 50_000, 3000).astype(np.int32), np.array([7]),
             rng.integers(-5, 5, 100), rng.integers(0, 10**12, 100), np.zeros(0, np.int64), rng.normal(size=50)]
    for x in cases:
        for flags in ((False, False, False), (True, False, False), (False, True, False), (False, False, True),
                      (True, True, True)):
            want = np.unique(x, *flags)
            got = unique_ints(x, return_index=flags[0], return_inverse=flags[1], return_counts=flags[2])
            want, got = (want, got) if isinstance(want, tuple) else ((want,), (got,))
            assert len(want) == len(got)
            for a, b in zip(want, got, strict=True):
                assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)


@pytest.mark.unit
@pytest.mark.parametrize("seed", range(4))
def test_counting_kernels_equal_their_sorting_forms(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, k = int(rng.integers(1, 3000)), int(rng.integers(1, 60))
    keys = rng.integers(0, k, n)
    assert np.array_equal(K.stable_order_nb(keys, k), np.argsort(keys, kind="stable"))
    b = rng.integers(0, 25, n)
    w = rng.random(n)
    pa, pb, ps = K.pair_weights_nb(keys, k, b, 25, w)
    up, inv = np.unique(keys * 25 + b, return_inverse=True)
    order = np.lexsort((pb, pa))
    assert np.array_equal((pa * 25 + pb)[order], up)
    assert np.array_equal(ps[order], np.bincount(inv, weights=w))   # the same sums, bit for bit
    lin = rng.normal(size=(n, 27)) * 5
    wt = rng.integers(0, 9, n).astype(np.float64)
    cen = lin / np.maximum(wt, 1e-300)[:, None]
    assert np.array_equal(K.group_centroid_sum_nb(keys, k, lin, wt), K.group_sum_nb(keys, k, cen, wt))


@pytest.mark.unit
def test_micro_novelty_is_the_nearest_familiar_centroid() -> None:
    from curation.cluster.novelty import cluster_centroids, micro_novelty, nearest_familiar_distance
    rng = np.random.default_rng(5)
    lin, w = _summary(rng, 3000)
    cl = rng.integers(0, 200, 3000) * 3
    lab = (rng.random(3000) < 0.05).astype(np.int64)
    got, counts = micro_novelty(lin, w, cl, lab)
    cen = lin / w[:, None]
    _, ccen, inv = cluster_centroids(cen, cl, w)
    familiar = np.bincount(inv, weights=lab) > 0
    todo = np.flatnonzero(~familiar[inv])
    want = np.zeros(3000)
    want[todo] = nearest_familiar_distance(cen, inv, ccen, familiar, todo)
    assert np.array_equal(got, want) and counts["familiar_clusters"] == int(familiar.sum())


def test_the_stored_rows_are_released_before_the_absorption(three_days: Path, tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """The plan's stored rows map the snapshot's files (their pages count in the process's RSS):
    nothing holds them once the summary is loaded, so they are gone when the absorption runs."""
    import gc
    import weakref

    import curation.cluster.stage as stage

    lake = tmp_path / "lake"
    for d in ["2024-01-01", "2024-01-02"]:
        add_day(three_days, lake, d)
        run_states(lake)
        if d == "2024-01-01":
            run_cluster(lake, config=COARSE)
    refs: list[weakref.ref] = []
    alive: list[bool] = []
    plan, absorb = stage._plan, stage.absorb_within_budget

    def planned(*a, **k):
        out = plan(*a, **k)
        refs.append(weakref.ref(out[-1]))
        return out

    def absorbing(*a, **k):
        gc.collect()
        alive.append(refs[0]() is not None)
        return absorb(*a, **k)

    monkeypatch.setattr(stage, "_plan", planned)
    monkeypatch.setattr(stage, "absorb_within_budget", absorbing)
    s = run_cluster(lake, config=COARSE)
    assert s.mode == "incremental" and alive == [False]
