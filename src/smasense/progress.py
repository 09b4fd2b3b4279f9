"""Progress bars (rich) for anything that runs longer than a few seconds."""

from __future__ import annotations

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
