"""Execution backends: where the independent pieces of a stage run.

``local`` (default): threads of this process. ``ray``: Ray tasks, so that the pieces spread over a
Ray cluster. ``ray.init()`` connects to the cluster named by ``RAY_ADDRESS`` (e.g.
``RAY_ADDRESS=ray://head:10001`` or ``auto``) and otherwise starts a local Ray runtime on this
machine. Results are identical on both backends: the pieces share nothing and are merged in a
fixed order.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

from curation.errors import ConfigError

BACKENDS = ("local", "ray")
T = TypeVar("T")


def check_backend(name: str) -> str:
    if name not in BACKENDS:
        raise ConfigError(f"backend must be one of {BACKENDS}, got {name!r}")
    if name == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ConfigError("backend 'ray' needs the ray package: pip install -c constraints.txt 'curation[ray]'") from None
    return name


def ray_workers() -> int:
    """CPUs of the Ray cluster (starting a local runtime if none is connected)."""
    import ray

    if not ray.is_initialized():
        ray.init(address=os.environ.get("RAY_ADDRESS"), ignore_reinit_error=True, include_dashboard=False,
                 log_to_driver=False)
    resources: dict[str, float] = ray.cluster_resources()  # type: ignore[no-untyped-call]
    return max(1, int(resources.get("CPU", 1)))


def writable(x: Any) -> Any:
    """``x`` with every read-only NumPy array in it (itself, in a tuple / list / dict, or an
    attribute of an object) replaced by a writable copy; ``x`` itself where there is none.

    Ray hands a task its large arrays as read-only views of the object store, and numba compiles
    a kernel again for read-only arguments (a distinct type): on a cold cache every worker would
    compile each kernel anew (about 75 s of the cluster kernels on this machine) instead of loading
    what the driver compiled and cached."""
    import numpy as np

    if isinstance(x, np.ndarray):
        return x if x.flags.writeable else x.copy()
    if isinstance(x, (tuple, list)):
        out = [writable(v) for v in x]
        return x if all(a is b for a, b in zip(out, x, strict=True)) else type(x)(out)
    if isinstance(x, dict):
        copied = {k: writable(v) for k, v in x.items()}
        return x if all(copied[k] is v for k, v in x.items()) else copied
    d = getattr(x, "__dict__", None)
    if d:
        new = {k: writable(v) for k, v in d.items()}
        if any(new[k] is not v for k, v in d.items()):
            y = copy.copy(x)
            y.__dict__.update(new)
            return y
    return x


def _task(fn: Callable[..., T], piece: Any, **shared: Any) -> T:
    """A Ray task: ``fn(piece, **shared)`` on writable copies of what Ray gave read-only."""
    return fn(writable(piece), **{k: writable(v) for k, v in shared.items()})


def map_pieces(fn: Callable[..., T], pieces: Sequence[Any], shared: dict[str, Any], backend: str,
               on_done: Callable[[int], None] | None = None) -> list[T]:
    """``[fn(piece, **shared) for piece in pieces]``, run in parallel on ``backend``, in order."""
    if backend == "ray":
        import ray

        ray_workers()
        remote: Any = ray.remote(_task)
        refs = {k: ray.put(v) for k, v in shared.items()}
        futures = [remote.remote(fn, p, **refs) for p in pieces]
        out: list[T] = []
        for i, ref in enumerate(futures):
            out.append(ray.get(ref))
            if on_done:
                on_done(i + 1)
        return out
    with ThreadPoolExecutor(max_workers=max(1, len(pieces))) as pool:
        futs = [pool.submit(fn, p, **shared) for p in pieces]
        done: list[T] = []
        for i, fut in enumerate(futs):
            done.append(fut.result())
            if on_done:
                on_done(i + 1)
        return done
