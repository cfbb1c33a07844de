"""The pipeline: the stages in order, and the choices that join the selection to the model.

``reconstruct`` hands the tournament's part to :mod:`cmapsfm.sfm.stage` (which knows nothing
of tournaments): ``--variant auto``'s winner, selecting first when there is none, and its
runner-up; the ``topN`` candidates of ``best-per-image``; the verdict, into the report.
``run`` is ``frames`` (for a video), ``select-colormap`` (it makes its own enhanced images, so
a set nothing links is a no before any is written), ``enhance``, ``reconstruct`` and, when
asked, ``dense``, then the HTML report.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

from .core.errors import NoBaselineError, OptionsError, TooFewMatchesError
from .core.executor import Executor, using
from .core.options import EnhanceOptions, FeatureOptions, PipelineOptions, SelectOptions
from .core.workspace import Workspace
from .dense.stage import DenseResult, dense
from .image.batch import BatchResult, scan_inputs
from .image.stages import enhance
from .image.variants import NO_COLORMAP, PER_IMAGE, check_variant
from .model.report import save_report
from .page import PageResult, report_page
from .select.selection import (
    SelectionResult,
    read_ranking,
    read_selection,
    read_winner,
    select_colormap,
)
from .sfm import stage as sfm_stage
from .sfm.reconstruct import ReconstructResult, image_names
from .sfm.usable import min_model_size
from .survey.texture import TextureResult, texture
from .video.stage import FramesResult, extract_frames

__all__ = ["PipelineOptions", "RunResult", "expand_variants", "reconstruct", "run", "select"]

log = logging.getLogger(__name__)


def expand_variants(ws: Workspace, spec: str, *, select_opts: SelectOptions | None = None,
                    enhance_opts: EnhanceOptions | None = None,
                    feature_opts: FeatureOptions | None = None,
                    executor: Executor | None = None, per_image: bool = True) -> list[str]:
    """``original,enhanced,top3,jet`` -> variant names; ``topN`` is the selection's best N
    colormaps (running select-colormap first if needed)."""
    out: list[str] = []
    for item in (s.strip() for s in spec.split(",") if s.strip()):
        if item.startswith("top") and item[3:].isdigit():
            ranking = read_ranking(ws)
            if ranking is None:
                select_colormap(ws, select_opts, enhance_opts=enhance_opts,
                                feature_opts=feature_opts, executor=executor)
                ranking = read_ranking(ws)
            maps = [r["name"] for r in ranking if r["name"] not in NO_COLORMAP]
            out += maps[: int(item[3:])]
        else:
            out.append(check_variant(item, per_image))
    if not out:
        raise OptionsError(f"no variants in {spec!r}")
    return list(dict.fromkeys(out))


def reconstruct(ws: Workspace, opts: PipelineOptions | None = None, *,
                executor: Executor | None = None, verbose: bool = False) -> ReconstructResult:
    """The ``reconstruct`` stage (:func:`cmapsfm.sfm.stage.reconstruct`) with the tournament's
    part: for ``--variant auto`` its winner (running select-colormap first when there is
    none) and runner-up, for ``topN`` candidates its ranking; the verdict goes into the report.

    Parameters
    ----------
    ws : Workspace
        The images and where the model goes.
    opts : PipelineOptions, optional
        Its ``reconstruct``, ``select``, ``enhance``, ``features`` and ``input`` parts.
    executor : Executor, optional
        Shared pool; a local one of one worker per core by default.
    verbose : bool
        COLMAP's log to stderr instead of ``logs/colmap.log``.
    """
    opts = opts or PipelineOptions()
    r, on_error = opts.reconstruct, opts.input.on_error
    image_names(ws)  # a folder that cannot be reconstructed fails before any selection
    with using(executor) as pool:
        winner = runner_up = None
        evidence = True
        if r.variant == "auto":
            winner = read_winner(ws)
            if winner is None:
                log.info("no colormap selected yet: running select-colormap first")
                winner = select(ws, opts, executor=pool).winner
            runner_up = _runner_up(ws)
            evidence = not raise_if_no(ws).get("no_evidence", False)
        candidates: list[str] = []
        if r.variant == PER_IMAGE:
            candidates = expand_variants(ws, r.per_image_candidates, select_opts=opts.select,
                                         enhance_opts=opts.enhance,
                                         feature_opts=opts.features, executor=pool,
                                         per_image=False)
        result = sfm_stage.reconstruct(ws, r, winner=winner, runner_up=runner_up,
                                       candidates=candidates, evidence=evidence,
                                       enhance_opts=opts.enhance,
                                       feature_opts=opts.features, on_error=on_error,
                                       executor=pool, verbose=verbose)
        if r.variant == "auto":
            _note_selection(ws, result)
    return result


def select(ws: Workspace, opts: PipelineOptions | None = None, *,
           executor: Executor | None = None) -> SelectionResult:
    """``select-colormap`` told what a usable model needs, so that a set whose first pairs
    link under no candidate is weighed at once and, when nothing can make a model, recorded
    as a no that ``reconstruct`` raises before any build."""
    opts = opts or PipelineOptions()
    needed = min_model_size(opts.reconstruct.min_model_size, len(scan_inputs(ws).names))
    return select_colormap(ws, opts.select, enhance_opts=opts.enhance,
                           feature_opts=opts.features, on_error=opts.input.on_error,
                           model_size=needed, executor=executor)


def raise_if_no(ws: Workspace) -> dict:
    """The selection's record; a :class:`TooFewMatchesError` when it weighed the set and
    found no model possible, a :class:`NoBaselineError` when its frames hold no depth."""
    record = read_selection(ws)
    if record.get("evidence", {}).get("possible") is False:
        raise TooFewMatchesError(f"too few matches, nothing built. {record['verdict']}",
                                 ws.source)
    if record.get("depth", {}).get("possible") is False:
        raise NoBaselineError(f"no depth, nothing built. {record['verdict']}", ws.source)
    return record


def _note_selection(ws: Workspace, result: ReconstructResult) -> None:
    """Put the tournament's verdict (and a link to its chart) into the report."""
    record = read_selection(ws)
    if not record:
        return
    result.report = save_report(ws.models(), "selection", {"selection": {
        "winner": record.get("winner"), "verdict": record.get("verdict"),
        "chart": "../selection/tournament.png"}})


def _runner_up(ws: Workspace) -> str | None:
    """The selection's best candidate other than the originals, if it ranked one."""
    ranking = read_ranking(ws) or []
    return next((r["name"] for r in ranking if r["name"] != "original"), None)


@dataclass
class RunResult:
    """What each stage of :func:`run` gave; ``None`` for a stage it did not run."""

    enhanced: BatchResult | None
    selection: SelectionResult | None
    reconstruction: ReconstructResult
    dense: DenseResult | None
    page: PageResult
    frames: FramesResult | None = None
    textured: TextureResult | None = None

    @property
    def failures(self) -> dict[str, str]:
        """Every image a stage left out with ``on_error="skip"``, with its error."""
        out: dict[str, str] = {}
        for part in (self.enhanced, self.selection, self.reconstruction, self.dense):
            out.update(getattr(part, "failures", None) or {})
        return out

    def summary(self) -> dict:
        out = {**self.reconstruction.summary(), "variant": self.reconstruction.variant}
        if self.dense is not None:
            out["dense_points"] = self.dense.dense_points
        if self.frames is not None:
            out["frames"] = self.frames.summary()
        return out


def run(ws: Workspace, opts: PipelineOptions | None = None, *,
        start: Literal["enhance", "reconstruct"] = "enhance", executor: Executor | None = None,
        verbose: bool = False) -> RunResult:
    """``frames`` (a workspace made for a video), ``select-colormap`` (for
    ``--variant auto``), ``enhance``, ``reconstruct``, ``dense`` (with
    ``opts.reconstruct.dense``) and the report page; a rerun resumes where the last one
    stopped.

    Parameters
    ----------
    ws : Workspace
    opts : PipelineOptions, optional
        Every stage's options.
    start : {"enhance", "reconstruct"}
        ``"reconstruct"`` is the ``reconstruct`` command: no enhanced images are written, and
        an earlier selection is taken as it is (one is run only if there is none).
    executor : Executor, optional
        One pool for every stage; a local one of one worker per core by default.
    verbose : bool
        COLMAP's log to stderr instead of ``logs/colmap.log``.

    Returns
    -------
    RunResult
        What each stage gave (``None`` for a stage not run).
    """
    opts = opts or PipelineOptions()
    on_error = opts.input.on_error
    enhanced = selection = dense_result = frames = textured = None
    with using(executor) as pool:
        if ws.video is not None and start == "enhance":
            frames = extract_frames(ws, opts.frames, executor=pool)
            log.info("%s", frames.message())
        if start == "enhance":
            if opts.reconstruct.variant == "auto":  # the race makes its own enhanced images
                selection = select(ws, opts, executor=pool)
                raise_if_no(ws)  # a no is the error line, with the verdict in it
                log.info("selected: %s (%s). %s", selection.winner, selection.cost(),
                         selection.verdict)
            enhanced = enhance(ws, opts.enhance, on_error=on_error, executor=pool)
            log.info("enhanced %d images: %d written, %d already done, %d failed, in %.1f s",
                     enhanced.images, enhanced.written, enhanced.skipped, enhanced.failed,
                     enhanced.seconds)
        reconstruction = reconstruct(ws, opts, executor=pool, verbose=verbose)
        if opts.reconstruct.dense:
            dense_result = dense(ws, opts.dense, on_error=on_error, executor=pool,
                                 verbose=verbose)
            if opts.dense.texture and dense_result.mesh_vertices:
                textured = texture(ws, opts.dense)
        page = report_page(ws, opts.report, executor=pool)
    return RunResult(enhanced, selection, reconstruction, dense_result, page, frames,
                     textured)
