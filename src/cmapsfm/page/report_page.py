"""``reports/report.html``: one page with every stage that ran in a workspace."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path

from ..core import atomic, progress
from ..core.errors import WorkspaceError
from ..core.executor import Executor
from ..core.options import ReportOptions
from ..core.workspace import Workspace
from ..image.batch import scan_inputs
from ..match.viewgraph import read_links
from ..model.report import load_report
from ..model.sparse import read_models
from ..select.selection import read_selection
from .html import document
from .sections import SECTIONS, Sources

log = logging.getLogger(__name__)


@dataclass
class PageResult:
    """The page written, the sections it holds (their anchors) and how long it took."""

    path: Path
    sections: list[str]
    seconds: float

    def summary(self) -> dict:
        return {"report": str(self.path), "sections": self.sections,
                "seconds": round(self.seconds, 3)}


def load_sources(ws: Workspace, opts: ReportOptions) -> Sources:
    """Read what the page shows; a workspace where nothing has run yet is an error."""
    paths = ws.models()
    report = load_report(paths)
    selection = read_selection(ws)
    models = read_models(paths) if paths.has_model(0) else []
    if report is None and not selection and not models:
        raise WorkspaceError("nothing to report yet: run 'cmapsfm run', 'select-colormap' or "
                             "'reconstruct' first", ws.root)
    names, links = read_links(ws.database_path) if ws.database_path.exists() else \
        (scan_inputs(ws).names, {})
    return Sources(ws=ws, opts=opts, enhance_opts=ws.saved_options("enhance"), report=report,
                   selection=selection, names=names, links=links, models=models)


@progress.logged("report")
def report_page(ws: Workspace, opts: ReportOptions | None = None, *,
                executor: Executor | None = None) -> PageResult:
    """The ``report`` stage: ``ws.report_html`` from what is in ``ws`` now, each section only
    when its stage ran.

    Parameters
    ----------
    ws : Workspace
    opts : ReportOptions, optional
        How many samples and points the pictures draw.
    executor : Executor, optional
        The tiles' keypoints are counted on it when given (a run's pool, already started),
        else in this process.

    Returns
    -------
    PageResult
        The path, the sections drawn and the time taken.
    """
    start = time.perf_counter()
    src = replace(load_sources(ws, opts or ReportOptions()), executor=executor)
    sections = [s for s in (build(src) for build in SECTIONS) if s is not None]
    atomic.write_text(ws.report_html, document(
        "cmapsfm report", f"{ws.source} -> {ws.root}", sections))
    seconds = time.perf_counter() - start
    log.info("report page: %s (%.1f s)", ws.report_html, seconds)
    return PageResult(ws.report_html, [s.id for s in sections], seconds)
