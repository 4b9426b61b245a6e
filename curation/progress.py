"""Progress reporting: a callable ``progress(done, total, what)`` that the stages call.

The library never prints; the CLI passes a rich progress bar, tests pass nothing (a no-op).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

ProgressFn = Callable[[int, int, str], None]


def null_progress(done: int, total: int, what: str) -> None:  # noqa: ARG001
    """The no-op progress callback."""


@contextmanager
def rich_progress(enabled: bool = True) -> Iterator[ProgressFn]:
    """Yield a progress callback drawing one rich bar per distinct ``what`` on stderr.

    Falls back to the no-op when disabled or when stderr is not a terminal.
    """
    if not enabled or not sys.stderr.isatty():
        yield null_progress
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=True,
    )
    tasks: dict[str, TaskID] = {}

    def update(done: int, total: int, what: str) -> None:
        if what not in tasks:
            tasks[what] = bar.add_task(what, total=total)
        bar.update(tasks[what], completed=done, total=total)

    with bar:
        yield update
