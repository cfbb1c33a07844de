"""Progress on stderr: bars when stderr is a terminal, else one log line when each stage
starts and one when it ends, with its elapsed time (so a batch log shows where a run is)."""

from __future__ import annotations

import contextlib
import functools
import logging
import sys
import time
from typing import Any, Callable, Iterator

log = logging.getLogger("cmapsfm")


def wanted() -> bool:
    """Whether to draw progress bars: stderr is a terminal and the CLI did not say ``--quiet``."""
    return _enabled and sys.stderr.isatty()


_enabled = True


@contextlib.contextmanager
def shown(enabled: bool) -> Iterator[None]:
    """Bars on or off (``--quiet``, ``--json``) for one command, then as they were."""
    global _enabled
    before, _enabled = _enabled, enabled
    try:
        yield
    finally:
        _enabled = before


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


@contextlib.contextmanager
def step(name: str) -> Iterator[None]:
    """Log ``name`` starting and ending (or stopping), with the seconds it took; silent when
    bars are drawn (a terminal) or with ``-q``."""
    lines = not wanted()
    if lines:
        log.info("%s: started", name)
    start = time.perf_counter()
    try:
        yield
    except BaseException:
        if lines:
            log.info("%s: stopped after %.1f s", name, time.perf_counter() - start)
        raise
    if lines:
        log.info("%s: done in %.1f s", name, time.perf_counter() - start)


def logged(name: str) -> Callable:
    """Decorate a stage function so it runs as one :func:`step`."""
    def decorate(fn: Callable) -> Callable:
        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            with step(name):
                return fn(*args, **kwargs)
        return wrapper
    return decorate
