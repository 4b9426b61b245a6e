"""``curation retrain``: train on the labeled pool, evaluate on the fixed test split (SPEC §9).

``run_retrain`` is what ``jobs/retrain.py`` (and ``curation retrain``) calls when the labels of a
manifest land. It

1. reads the states and the ``labels`` table; the training pool is every labeled state outside the
   test logs (labeled test states, which selection should never produce, are dropped and counted);
2. trains the reference predictor (or runs the user's ``command``, below) and the
   constant-velocity floor, scores both on every state of the test logs (:mod:`.metrics`);
3. writes ``<lake>/models/<run_id>/model.pt`` + ``model.json`` (config and normalisation), one row
   per model × metric in ``tables/metrics`` (one commit) and one row in ``runs``
   (command ``retrain``; a failed run is recorded with ``status = 'failed'`` and re-raised).

User command hook
-----------------
``command`` is a command line with the placeholders ``{train_manifest}``, ``{test_manifest}`` and
``{output_dir}``. It is split with :func:`shlex.split` first and the placeholders are substituted
inside each argument (so paths with spaces stay one argument; no shell is involved). The job writes

- ``{train_manifest}``: Parquet, the labeled training states: ``state_id``, ``log_id``, ``past_xy``
  (4×2), ``v``, ``a``, ``h``, ``fut_xy`` (12×2, the labels);
- ``{test_manifest}``: Parquet, the test states with the same columns except ``fut_xy``;

and expects ``{output_dir}/predictions.parquet`` with one row per test state and mode:
``state_id`` (string), ``mode`` (int), ``prob`` (float, only ranks the modes), ``fut_xy`` (12×2,
vehicle frame, metres). Every test state needs the same number of modes (≥ 1). A non-zero exit
status, a missing file or a missing state fails the run.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import shlex
import subprocess
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from curation import __version__
from curation.errors import CurationError
from curation.lake import Lake, Location, dumps, files, join, location, name_of, new_run_id, parent_of
from curation.retrain.baseline import constant_velocity
from curation.retrain.data import DEFAULT_TEST_SHARE, StateArrays, load_states, test_split_mask
from curation.retrain.metrics import METRIC_NAMES, compute_metrics
from curation.retrain.table import METRICS, write_metrics
from curation.retrain.training import TrainConfig, train_reference
from curation.tables import RUNS

log = logging.getLogger(__name__)

PLACEHOLDERS = ("train_manifest", "test_manifest", "output_dir")
PREDICTIONS_FILE = "predictions.parquet"


class RetrainError(CurationError):
    """The retraining run cannot proceed (no labels, no test logs, a failing user command)."""

    def __init__(self, message: str, *, run_id: str | None = None, manifest: str | None = None) -> None:
        super().__init__(message)
        self.run_id = run_id
        self.manifest = manifest


@dataclass
class RetrainSummary:
    """The outcome of one retraining run. ``metrics``: model → metric name → value."""

    run_id: str
    lake: str
    manifest_run_id: str | None
    pool_size: int
    test_states: int
    test_logs: int
    model_dir: str | None
    metrics: dict[str, dict[str, float]] = field(default_factory=dict)
    counts: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    metrics_version: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "run_id": self.run_id, "lake": self.lake, "manifest_run_id": self.manifest_run_id,
            "pool_size": self.pool_size, "test_states": self.test_states, "test_logs": self.test_logs,
            "model_dir": self.model_dir, "metrics": self.metrics, "counts": self.counts,
            "timings": {k: round(v, 4) for k, v in self.timings.items()}, "metrics_version": self.metrics_version,
        }


def manifest_run_id(manifest: str | Path, lake: Lake | None = None) -> str:
    """The selection run id of a manifest (its folder's ``summary.json``, else the folder name)."""
    fs = lake or files
    p = location(manifest)
    folder = p if fs.isdir(p) else parent_of(p)
    summary = join(folder, "summary.json")
    if fs.isfile(summary):
        try:
            rid = json.loads(fs.read_text(summary)).get("run_id")
            if rid:
                return str(rid)
        except (OSError, ValueError):
            pass
    return name_of(folder)


def run_retrain(
    lake: Lake | str,
    manifest: str | Path | None = None,
    epochs: int = 30,
    seed: int = 0,
    command: str | None = None,
    *,
    test_share: float = DEFAULT_TEST_SHARE,
    train_config: TrainConfig | None = None,
    run_id: str | None = None,
) -> RetrainSummary:
    """Retrain on the labeled pool and score on the fixed test split; see the module docstring."""
    lake = lake if isinstance(lake, Lake) else Lake(lake)
    run_id = run_id or new_run_id()
    started = dt.datetime.now(dt.UTC)
    cfg = replace(train_config or TrainConfig(), epochs=epochs, seed=seed)
    params = {"manifest": str(manifest) if manifest else None, "command": command, "test_share": test_share,
              "train_config": cfg.to_dict()}
    try:
        summary = _run(lake, run_id, manifest, cfg, command, test_share)
    except BaseException as exc:
        _record(lake, run_id, started, params, "failed", {}, {}, f"{type(exc).__name__}: {exc}")
        raise
    _record(lake, run_id, started, params, "success", summary.counts, summary.timings, None)
    log.info("retrain run %s: pool %d, test %d, minADE_5 %s", run_id, summary.pool_size, summary.test_states,
             {m: round(v.get("minADE_5", float("nan")), 3) for m, v in summary.metrics.items()})
    return summary


def _run(lake: Lake, run_id: str, manifest: str | Path | None, cfg: TrainConfig, command: str | None,
         test_share: float) -> RetrainSummary:
    t_all = time.perf_counter()
    timings: dict[str, float] = {}
    if lake.delta("trajectory_states") is None:
        raise RetrainError(f"no trajectory_states table in {lake.root}: run `curation states` first", run_id=run_id)
    states = load_states(lake)
    labels = lake.read("labels", columns=["state_id"]).column("state_id").combine_chunks().unique()
    labeled = np.isin(states.state_id, np.asarray(labels.to_pylist(), dtype=object))
    test = test_split_mask(states.log_id.tolist(), test_share)
    mrid = None
    counts: dict[str, Any] = {"states": len(states), "labeled": int(labeled.sum())}
    if manifest is not None:
        mpath = location(manifest)
        mfile = join(mpath, "manifest.parquet") if lake.isdir(mpath) else mpath
        if not lake.isfile(mfile):
            raise RetrainError(f"no manifest at {mfile}", run_id=run_id, manifest=str(mpath))
        mrid = manifest_run_id(mpath, lake)
        ids = lake.read_parquet(mfile, columns=["state_id"]).column("state_id").to_pylist()
        m_labeled = int(np.isin(np.asarray(ids, dtype=object), states.state_id[labeled]).sum())
        counts.update(manifest_states=len(ids), manifest_labeled=m_labeled)
        if ids and m_labeled == 0:
            raise RetrainError(f"none of the {len(ids)} states of manifest {mfile} is labeled yet: record the "
                               "returned annotations with `curation labels add` first", run_id=run_id,
                               manifest=str(mfile))
    counts["labeled_in_test_logs_dropped"] = int((labeled & test).sum())
    train = states.take(np.flatnonzero(labeled & ~test))
    held = states.take(np.flatnonzero(test))
    counts.update(pool_size=len(train), test_states=len(held))
    if len(held) == 0:
        raise RetrainError(f"the lake has no test logs (test_share {test_share}, "
                           f"{len(set(states.log_id.tolist()))} logs): nothing to evaluate on", run_id=run_id)
    if len(train) == 0:
        raise RetrainError("the labeled pool outside the test logs is empty: nothing to train on", run_id=run_id)
    timings["load_s"] = time.perf_counter() - t_all

    results: dict[str, dict[str, float]] = {}
    model_dir: Location = lake.path("models", run_id)
    t0 = time.perf_counter()
    # the model files (or the user command's work folder) are written locally; on an object store
    # they are uploaded to <lake>/models/<run_id>/ afterwards
    with lake.local_folder(model_dir) as work_dir:
        if command is None:
            model = train_reference(train.past, train.v, train.a, train.h, train.fut, cfg)
            timings["train_s"] = time.perf_counter() - t0
            model.meta.update(run_id=run_id, manifest_run_id=mrid, test_share=test_share)
            model.save(work_dir)
            pred, prob = model.predict(held.past, held.v, held.a, held.h)
            results["reference"] = compute_metrics(pred, prob, held.fut)
        else:
            pred, prob = run_command(command, train, held, work_dir, shown_dir=model_dir)
            timings["command_s"] = time.perf_counter() - t0
            results["custom"] = compute_metrics(pred, prob, held.fut)
    pred, prob = constant_velocity(held.v, held.h)
    results["constant_velocity"] = compute_metrics(pred, prob, held.fut)

    now = dt.datetime.now(dt.UTC)
    rows = [{"run_id": run_id, "model": m, "pool_size": len(train), "manifest_run_id": mrid, "metric": k,
             "value": vals[k], "test_states": len(held), "seed": cfg.seed, "created_at": now}
            for m, vals in results.items() for k in METRIC_NAMES]
    version = write_metrics(lake, pa.Table.from_pylist(rows, schema=METRICS))
    timings["total_s"] = time.perf_counter() - t_all
    return RetrainSummary(run_id, str(lake.root), mrid, len(train), len(held), len(set(held.log_id.tolist())),
                          str(model_dir), results, counts, timings, version)


def states_table(s: StateArrays, with_future: bool) -> pa.Table:
    """The Parquet layout handed to a user command (see the module docstring)."""
    xy = pa.list_(pa.list_(pa.float64()))
    cols: dict[str, Any] = {
        "state_id": pa.array(s.state_id.tolist(), pa.string()),
        "log_id": pa.array(s.log_id.tolist(), pa.string()),
        "past_xy": pa.array(s.past.tolist(), xy),
        "v": pa.array(s.v), "a": pa.array(s.a), "h": pa.array(s.h),
    }
    if with_future:
        cols["fut_xy"] = pa.array(s.fut.tolist(), xy)
    return pa.table(cols)


def command_argv(command: str, values: dict[str, str]) -> list[str]:
    """Split ``command`` with shlex, then fill the placeholders inside each argument."""
    try:
        argv = shlex.split(command)
    except ValueError as exc:
        raise RetrainError(f"cannot parse the training command {command!r}: {exc}") from exc
    if not argv:
        raise RetrainError("the training command is empty")
    out = []
    for arg in argv:
        for k, v in values.items():
            arg = arg.replace("{" + k + "}", v)
        out.append(arg)
    return out


def run_command(command: str, train: StateArrays, test: StateArrays, output_dir: Path,
                shown_dir: Location | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Run a user's training command (module docstring) and return its pred (n, M, 12, 2), prob (n, M).

    ``output_dir`` is local; ``shown_dir`` is where its files end up (named in error messages)."""
    shown = output_dir if shown_dir is None else shown_dir
    output_dir.mkdir(parents=True, exist_ok=True)
    paths = {"train_manifest": str(output_dir / "train_manifest.parquet"),
             "test_manifest": str(output_dir / "test_manifest.parquet"), "output_dir": str(output_dir)}
    pq.write_table(states_table(train, True), paths["train_manifest"])
    pq.write_table(states_table(test, False), paths["test_manifest"])
    argv = command_argv(command, paths)
    log.info("running training command %s", argv)
    try:
        proc = subprocess.run(argv, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise RetrainError(f"cannot run the training command {argv[0]!r}: {exc}") from exc
    (output_dir / "command.log").write_text(proc.stdout + proc.stderr)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or [""]
        raise RetrainError(f"the training command exited with status {proc.returncode}: {tail[0]} "
                           f"(full output in {join(shown, 'command.log')})")
    return read_predictions(output_dir / PREDICTIONS_FILE, test.state_id)


def read_predictions(path: Path, state_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Read ``predictions.parquet`` into pred (n, M, 12, 2) and prob (n, M), aligned on ``state_ids``."""
    if not path.is_file():
        raise RetrainError(f"the training command wrote no predictions at {path}")
    t = pq.read_table(path)
    missing_cols = {"state_id", "mode", "prob", "fut_xy"} - set(t.column_names)
    if missing_cols:
        raise RetrainError(f"{path} lacks the columns {sorted(missing_cols)}")
    t = t.take(pc.sort_indices(t, sort_keys=[("state_id", "ascending"), ("mode", "ascending")]))
    sid = np.asarray(t.column("state_id").to_pylist(), dtype=object)
    uniq, counts = np.unique(sid, return_counts=True)
    missing = np.setdiff1d(np.asarray(state_ids, dtype=object), uniq)
    if missing.size:
        raise RetrainError(f"{path}: {missing.size} test states have no prediction (e.g. {missing[0]})")
    if counts.min() != counts.max():
        raise RetrainError(f"{path}: every state needs the same number of modes, got {counts.min()}…{counts.max()}")
    m = int(counts[0])
    try:
        fut = np.asarray(t.column("fut_xy").to_pylist(), np.float64).reshape(uniq.size, m, 12, 2)
    except ValueError as exc:
        raise RetrainError(f"{path}: fut_xy must be 12 × [x, y] per row ({exc})") from exc
    prob = np.asarray(t.column("prob").to_pylist(), np.float64).reshape(uniq.size, m)
    pos = np.searchsorted(uniq, np.asarray(state_ids, dtype=object))
    return fut[pos], prob[pos]


def _record(lake: Lake, run_id: str, started: dt.datetime, params: dict[str, Any], status: str,
            counts: dict[str, Any], timings: dict[str, float], error: str | None) -> None:
    row = {"run_id": [run_id], "command": ["retrain"], "status": [status], "started_at": [started],
           "finished_at": [dt.datetime.now(dt.UTC)], "params": [dumps(params)], "partitions": [[]],
           "counts": [dumps(counts)], "timings": [dumps({k: round(v, 4) for k, v in timings.items()})],
           "error": [error], "curation_version": [__version__]}
    try:
        lake.write("runs", pa.table(row, schema=RUNS.remove_metadata()), mode="append")
    except Exception:  # noqa: BLE001 - never mask the run's own error with a bookkeeping one
        if status == "success":
            raise
        log.exception("could not record the failed retrain run %s", run_id)
