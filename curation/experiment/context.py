"""Everything one experiment job needs, in one frozen object handed to every job function, and the
job runner that sends it once to each worker process.

A job function is a module-level ``fn(ctx, job) -> list[row]``; :func:`run_jobs` calls it in this
process (``workers`` ≤ 1) or in a pool of spawned worker processes, each of which receives the
context once, at start-up, instead of once per job."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from curation.retrain.data import StateArrays
from curation.retrain.training import TrainConfig

J = TypeVar("J")
JobFn = Callable[["ExperimentContext", Any], list[dict[str, Any]]]


@dataclass(frozen=True)
class ExperimentContext:
    """The splits and settings of one experiment.

    train / test / val: the states of each split (val None when there is none); sizes: the pool
    size after each round, shares: the same as shares of the training split; model: ``mlp``,
    ``knn`` or ``command`` (then ``command`` is the user's command line and ``work_dir`` the local
    folder its runs write to); candidates: the validation schedule's α values; strata: (n_test,)
    stratum index per test state (:func:`curation.experiment.common.frequency_strata`), or None.
    ``singleton`` ((n_train,) bool, is the state alone in its cluster within the training split) is
    derived."""

    train: StateArrays
    test: StateArrays
    val: StateArrays | None
    sizes: tuple[int, ...]
    shares: tuple[float, ...]
    train_config: TrainConfig
    model: str = "mlp"
    schedule_slope: float = 2.0
    candidates: tuple[float, ...] = ()
    strata: np.ndarray | None = None
    command: str | None = None
    work_dir: Path | None = None
    singleton: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if len(self.sizes) != len(self.shares):
            raise ValueError(f"sizes {self.sizes} and shares {self.shares} differ in length")
        if (self.command is None) != (self.model != "command"):
            raise ValueError("model 'command' goes with a command line, and only it")
        if self.command is not None and self.work_dir is None:
            raise ValueError("a training command needs work_dir")
        _, inv, counts = np.unique(self.train.cluster_id, return_inverse=True, return_counts=True)
        object.__setattr__(self, "singleton", counts[inv.reshape(-1)] == 1)


_WORKER: ExperimentContext | None = None  # the context of this worker process (set by _install)


def _install(ctx: ExperimentContext) -> None:
    global _WORKER
    _WORKER = ctx


def _call(task: tuple[JobFn, Any]) -> list[dict[str, Any]]:
    fn, job = task
    assert _WORKER is not None, "worker started without its context"
    return fn(_WORKER, job)


def run_jobs(ctx: ExperimentContext, fn: JobFn, jobs: Sequence[J], workers: int = 1,
             progress: Callable[[int, int, str], None] | None = None, label: str = "experiment",
             ) -> list[dict[str, Any]]:
    """The rows of ``fn(ctx, job)`` for every job (in completion order with several workers)."""
    rows: list[dict[str, Any]] = []
    results: Iterable[list[dict[str, Any]]]
    if workers <= 1:
        results = (fn(ctx, job) for job in jobs)
        for i, r in enumerate(results):
            rows += r
            if progress is not None:
                progress(i + 1, len(jobs), label)
        return rows
    import multiprocessing as mp

    # spawned, not forked: a fork of a process whose DuckDB, numba or torch thread pools are running
    # can deadlock in the child; the context is sent once to each worker
    with mp.get_context("spawn").Pool(workers, initializer=_install, initargs=(ctx,)) as pool:
        for i, r in enumerate(pool.imap_unordered(_call, [(fn, job) for job in jobs])):
            rows += r
            if progress is not None:
                progress(i + 1, len(jobs), label)
    return rows
