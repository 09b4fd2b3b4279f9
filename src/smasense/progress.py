"""Progress bars (rich) for anything that runs longer than a few seconds."""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator
from typing import TypeVar

from rich.console import Console
from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn

T = TypeVar("T")
_console = Console(stderr=True)


def track(items: Iterable[T], description: str, total: int | None = None) -> Iterator[T]:
    """Iterate with a progress bar on stderr (plain, non-animated when not a terminal)."""
    items = list(items) if total is None else items
    n = len(items) if total is None else total
    columns = (TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
               TimeElapsedColumn())
    with Progress(*columns, console=_console, transient=True,
                  disable=not _console.is_terminal) as progress:
        task = progress.add_task(description, total=n)
        for item in items:
            yield item
            progress.advance(task)


class _EpochBar:
    def __init__(self, progress: Progress | None, task) -> None:
        self._progress, self._task = progress, task

    def update(self, done: int, status: str = "") -> None:
        if self._progress is not None:
            self._progress.update(self._task, completed=done, status=status)


@contextlib.contextmanager
def epoch_bar(total: int, description: str, enabled: bool = True) -> Iterator[_EpochBar]:
    """A progress bar updated by hand (training epochs), with a status text beside it."""
    if not enabled:
        yield _EpochBar(None, None)
        return
    columns = (TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
               TimeElapsedColumn(), TextColumn("{task.fields[status]}"))
    with Progress(*columns, console=_console, transient=True,
                  disable=not _console.is_terminal) as progress:
        yield _EpochBar(progress, progress.add_task(description, total=total, status=""))
