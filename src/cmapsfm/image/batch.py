"""Run one per-image task over every input image: in parallel, resumable, failure-aware.

Used by the stages that turn each input image into one output file (``enhance``, ``colormap
apply``), and by :func:`readable_images`, which checks that the images decode before a stage
that reads them all. An image is skipped on a rerun when the workspace ledger records it as
finished from the same source file (size and modification time) with the same task signature.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol

from ..core import progress
from ..core.errors import CmapsfmError, InputError
from ..core.executor import Executor, using
from ..core.workspace import Workspace
from .imageio import ImageScan, read_image, scan_images

log = logging.getLogger(__name__)


class ImageTask(Protocol):
    """Per-image work on image ``name``: read ``src`` (the original), write ``dst`` atomically.

    Must be picklable; ``signature`` changes whenever the task would write other pixels.
    """

    signature: str

    def __call__(self, name: str, src: Path, dst: Path) -> None: ...


def scan_inputs(ws: Workspace) -> ImageScan:
    """The input images of ``ws``; names that differ only by case are two images wherever the
    workspace keeps them apart."""
    return scan_images(ws.source, case_twins=ws.case_sensitive)


@dataclass
class BatchResult:
    """Counts of one batch run; ``failures`` maps image names to their one-line error."""

    output_dir: Path | None
    images: int = 0
    written: int = 0
    skipped: int = 0
    failed: int = 0
    seconds: float = 0.0
    failures: dict[str, str] = field(default_factory=dict)
    #: The usable image names the run found in the input folder (failed ones included).
    names: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        """The ``--json`` object: images, written, skipped, failed, seconds."""
        return {"images": self.images, "written": self.written, "skipped": self.skipped,
                "failed": self.failed, "seconds": round(self.seconds, 3)}


def run_batch(ws: Workspace, *, stage: str, task: ImageTask, output_dir: Path | None,
              output_path: Callable[[str], Path] | None, executor: Executor | None = None,
              on_error: str = "fail",
              progress_label: str | None = None) -> BatchResult:
    """Apply ``task`` to every image of ``ws.source`` through ``executor`` (default: a local
    pool, one worker per core); see the module docstring.

    Raises
    ------
    InputError
        With ``on_error="fail"``, the first bad image (outputs finished so far are kept).
    """
    start = time.perf_counter()
    if output_dir is not None:  # what a killed run was writing: never a finished output
        ws.clear_partial(output_dir)
    scan = scan_inputs(ws)
    result = BatchResult(output_dir=output_dir, images=len(scan.names) + len(scan.rejected),
                         names=list(scan.names))
    for name, why in scan.rejected:
        _fail(result, on_error, InputError(why, ws.input_path(name)), name)

    ledger = ws.ledger(stage)
    done = ledger.load()
    todo: list[tuple[str, dict]] = []
    for name in scan.names:
        src = ws.input_path(name)
        try:
            st = src.stat()
        except OSError as err:
            _fail(result, on_error, InputError(f"cannot read: {err.strerror}", src), name)
            continue
        record = {"key": name, "size": st.st_size, "mtime_ns": st.st_mtime_ns,
                  "signature": task.signature}
        prev = done.get(name)
        if prev is not None and all(prev.get(k) == record[k] for k in record) \
                and (output_path is None or output_path(name).exists()):
            result.skipped += 1
        else:
            todo.append((name, record))

    items = [(name, ws.input_path(name), output_path(name) if output_path else None)
             for name, _ in todo]
    with progress.bar(progress_label or stage, len(todo)) as advance, \
            using(executor) as pool:
        for outcome in pool.map(_Apply(task), items):
            name, record = todo[outcome.index]
            if outcome.error is not None:
                _fail(result, on_error, outcome.error, name)
            else:
                ledger.append([record])
                result.written += 1
            advance(1)
    result.seconds = time.perf_counter() - start
    return result


class _Apply:
    """``task(name, src, dst)`` for an item ``(name, src, dst)``."""

    def __init__(self, task: ImageTask) -> None:
        self.task = task

    def __call__(self, item: tuple[str, Path, Path]) -> None:
        self.task(*item)


def _fail(result: BatchResult, on_error: str, err: CmapsfmError, name: str) -> None:
    if on_error == "fail":
        raise err
    log.warning("skipped: %s", err)
    result.failed += 1
    result.failures[name] = str(err)


def readable_images(ws: Workspace, *, on_error: str = "fail",
                    executor: Executor | None = None) -> tuple[list[str], dict[str, str]]:
    """``(images that decode, {name: one-line error} of those that do not)``.

    Each image is decoded once (a JPEG at a reduced DCT scale) and remembered by size and
    modification time, so later stages and reruns check only new or changed files. With
    ``on_error="fail"`` the first bad file raises :class:`InputError`; with ``"skip"`` it is
    named in a warning and left out.
    """
    result = run_batch(ws, stage="readable", task=_Decodes(), output_dir=None, output_path=None,
                       executor=executor, on_error=on_error, progress_label="checking images")
    return [n for n in result.names if n not in result.failures], result.failures


class _Decodes:
    """Picklable check: the image decodes (nothing is written)."""

    signature = "decodes:1"

    def __call__(self, name: str, src: Path, dst: None) -> None:
        read_image(src, at_least=64)
