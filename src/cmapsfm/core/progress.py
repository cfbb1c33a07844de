"""Progress bars on stderr, only when stderr is a terminal (batch logs stay clean)."""

from __future__ import annotations

import contextlib
import sys
from typing import Callable, Iterator


def wanted() -> bool:
    """Whether to draw progress bars: stderr is a terminal and the CLI did not say ``--quiet``."""
    return _enabled and sys.stderr.isatty()


_enabled = True


def set_enabled(enabled: bool) -> None:
    """Turn bars off for this process (``--quiet``)."""
    global _enabled
    _enabled = enabled


@contextlib.contextmanager
def bar(description: str, total: int | None) -> Iterator[Callable[[int], None]]:
    """Yield ``advance(n)``; draws a rich progress bar when :func:`wanted`, else does nothing."""
    if not wanted():
        yield lambda n=1: None
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
               TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*columns, console=Console(stderr=True), transient=True) as progress:
        task = progress.add_task(description, total=total)
        yield lambda n=1: progress.advance(task, n)
