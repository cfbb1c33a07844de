"""The pipeline: the stages in order, and the choices that join the selection to the model.

``reconstruct`` resolves ``--variant auto`` (the tournament's winner, selecting first when
there is none, and the originals instead when this workspace measured them doing better) and
the ``topN`` candidates of ``best-per-image``, then builds the model (:mod:`cmapsfm.sfm`).
``auto`` never ends below the originals: when the variant's model is not whole (it split, or
left images out) or there is no usable model at all, the originals are built with the same
options too and the better is kept.
``run`` is ``enhance``, ``select-colormap``, ``reconstruct`` and, when asked, ``dense``, then
the HTML report.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Literal

from .core.errors import OptionsError, TooFewMatchesError
from .core.executor import Executor, using
from .core.options import (
    DenseOptions,
    EnhanceOptions,
    FeatureOptions,
    InputOptions,
    ReconstructOptions,
    ReportOptions,
    SelectOptions,
)
from .core.workspace import Workspace
from .dense.stage import DenseResult, dense
from .image.batch import BatchResult
from .image.stages import enhance
from .image.variants import NO_COLORMAP, PER_IMAGE, check_variant
from .page import PageResult, report_page
from .select.selection import (
    SelectionResult,
    read_ranking,
    read_selection,
    read_winner,
    select_colormap,
)
from .sfm import measurements
from .sfm.reconstruct import ReconstructResult, build_model, image_names, recipes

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


def reconstruct(ws: Workspace, opts: ReconstructOptions | None = None, *,
                enhance_opts: EnhanceOptions | None = None,
                select_opts: SelectOptions | None = None,
                feature_opts: FeatureOptions | None = None, on_error: str = "fail",
                executor: Executor | None = None, verbose: bool = False) -> ReconstructResult:
    """The ``reconstruct`` stage: ``ws.source`` into ``ws.sparse_dir`` with features from
    ``opts.variant`` (``opts.dense`` is :func:`run`'s business).

    ``auto`` takes select-colormap's winner (running the selection first if there is none), and
    falls back to the originals when a measurement in this workspace shows they do better.
    """
    opts = opts or ReconstructOptions()
    enhance_opts = enhance_opts or EnhanceOptions()
    image_names(ws)  # a folder that cannot be reconstructed fails before any selection
    ws.save_options("reconstruct", opts)
    ws.save_options("features", feature_opts or FeatureOptions())
    with using(executor) as pool:
        notes: list[str] = []
        variant = opts.variant
        if variant == "auto":
            variant = read_winner(ws)
            if variant is None:
                log.info("no colormap selected yet: running select-colormap first")
                variant = select_colormap(ws, select_opts, enhance_opts=enhance_opts,
                                          feature_opts=feature_opts, on_error=on_error,
                                          executor=pool).winner
            better = measurements.originals_do_better(
                ws, variant, recipes(ws, variant, opts, enhance_opts, feature_opts))
            if better is not None:
                notes.append(f"{better}; using the originals")
                variant = "original"
        candidates: list[str] = []
        if variant == PER_IMAGE:
            candidates = expand_variants(ws, opts.per_image_candidates, select_opts=select_opts,
                                         enhance_opts=enhance_opts, feature_opts=feature_opts,
                                         executor=pool, per_image=False)
        # The variant to check against when auto's choice is not whole: the originals, or
        # when the tournament chose them, its best other candidate.
        other = None
        if opts.variant == "auto":
            other = "original" if variant != "original" else \
                None if notes else _runner_up(ws)
        try:
            result = build_model(ws, check_variant(variant, per_image=True), opts,
                                 enhance_opts=enhance_opts, feature_opts=feature_opts,
                                 candidates=candidates, notes=notes, on_error=on_error,
                                 executor=pool, verbose=verbose)
        except TooFewMatchesError as failed:
            if other is None:
                raise
            result = _other_after_failure(ws, variant, other, failed, opts, enhance_opts,
                                          feature_opts, on_error, pool, verbose)
        if other is not None and not result.report.whole and result.variant == variant:
            result = _check_against(ws, result, other, opts, enhance_opts, feature_opts,
                                    on_error, pool, verbose)
        elif opts.variant == "auto" and variant != "original":
            better = measurements.originals_do_better(
                ws, variant, recipes(ws, variant, opts, enhance_opts, feature_opts))
            if better is not None:  # this run measured worse than the originals did
                log.warning("%s; using the originals", better)
                result = build_model(ws, "original", opts, enhance_opts=enhance_opts,
                                     feature_opts=feature_opts,
                                     notes=[f"{better}; using the originals"],
                                     on_error=on_error, executor=pool, verbose=verbose)
        if opts.variant == "auto":
            _note_selection(ws, result)
    return result


def _note_selection(ws: Workspace, result: ReconstructResult) -> None:
    """Put the tournament's verdict (and a link to its chart) into the report."""
    record = read_selection(ws)
    if not record:
        return
    result.report.selection = {"winner": record.get("winner"), "verdict": record.get("verdict"),
                               "chart": "../selection/tournament.png"}
    paths = ws.models()
    result.report.write(paths.report_json, paths.report_md)


def _runner_up(ws: Workspace) -> str | None:
    """The selection's best candidate other than the originals, if it ranked one."""
    ranking = read_ranking(ws) or []
    return next((r["name"] for r in ranking if r["name"] != "original"), None)


def _called(variant: str) -> str:
    return "the originals" if variant == "original" else f"'{variant}'"


def _build_to_check(ws: Workspace, variant: str, other: str, opts: ReconstructOptions,
                    enhance_opts: EnhanceOptions, feature_opts: FeatureOptions | None,
                    on_error: str, executor: Executor, verbose: bool) -> ReconstructResult:
    """Move ``variant``'s build to ``checked/<variant>/`` and build ``other`` in its place
    (resuming an earlier check of it)."""
    main = ws.models()
    main.move_to(ws.checked_models(variant))
    if ws.checked_models(other).exists():
        ws.checked_models(other).move_to(main)
    return build_model(ws, other, opts, enhance_opts=enhance_opts, feature_opts=feature_opts,
                       on_error=on_error, executor=executor, verbose=verbose)


def _put_back(ws: Workspace, variant: str, other: str) -> None:
    """Undo :func:`_build_to_check`: ``other``'s build to ``checked/<other>/``, ``variant``'s
    back in place."""
    ws.models().move_to(ws.checked_models(other))
    ws.checked_models(variant).move_to(ws.models())


def _other_after_failure(ws: Workspace, variant: str, other: str, failed: TooFewMatchesError,
                         opts: ReconstructOptions, enhance_opts: EnhanceOptions,
                         feature_opts: FeatureOptions | None, on_error: str,
                         executor: Executor, verbose: bool) -> ReconstructResult:
    """``auto``'s variant gave no usable model: build ``other`` with the same options; the
    variant's database and fragments stay in ``checked/<variant>/``."""
    log.warning("'%s' gave no usable model: building %s to check", variant, _called(other))
    try:
        kept = _build_to_check(ws, variant, other, opts, enhance_opts, feature_opts, on_error,
                               executor, verbose)
    except TooFewMatchesError as also:
        raise TooFewMatchesError(f"{failed}; {_called(other)}, built to check, gave no "
                                 f"usable model either: {also}") from None
    theirs = kept.report
    sentence = (f"Features from '{variant}' gave no usable model ({failed}); "
                f"{_called(other)}, built to check, gave {theirs.registered_images}/"
                f"{theirs.images} images in {len(theirs.models)} model(s) with "
                f"{theirs.points3D} points: kept {_called(other)} ('{variant}' is in "
                "checked/).")
    log.warning("%s", sentence)
    kept.report.checked = sentence
    kept.report.write(ws.models().report_json, ws.models().report_md)
    return kept


def _check_against(ws: Workspace, result: ReconstructResult, other: str,
                   opts: ReconstructOptions, enhance_opts: EnhanceOptions,
                   feature_opts: FeatureOptions | None, on_error: str, executor: Executor,
                   verbose: bool) -> ReconstructResult:
    """Build ``other`` beside a variant whose model is not whole; keep the better by
    registered images, then points. The other stays in ``checked/<variant>/``."""
    variant, main = result.variant, ws.models()
    mine = result.report
    log.info("'%s' gave %d of %d images in %d model(s): building %s to check",
             variant, mine.registered_images, mine.images, len(mine.models), _called(other))
    try:
        built = _build_to_check(ws, variant, other, opts, enhance_opts, feature_opts,
                                on_error, executor, verbose)
    except TooFewMatchesError as failed:  # only the variant's model is left
        _put_back(ws, variant, other)
        result.report.checked = (f"Features from '{variant}' gave {mine.registered_images}/"
                                 f"{mine.images} images; {_called(other)}, built to check, "
                                 f"gave no usable model ({failed}): kept '{variant}'.")
        result.report.write(main.report_json, main.report_md)
        return result
    theirs = built.report
    told = (f"features from '{variant}' gave {mine.registered_images}/{mine.images} images in "
            f"{len(mine.models)} model(s) with {mine.points3D} points; {_called(other)}, "
            f"built to check, gave {theirs.registered_images}/{theirs.images} in "
            f"{len(theirs.models)} with {theirs.points3D}")
    if (theirs.registered_images, theirs.points3D) > (mine.registered_images, mine.points3D):
        kept, sentence = built, f"{told}: kept {_called(other)} ('{variant}' is in checked/)"
    else:
        _put_back(ws, variant, other)
        where = "the originals are" if other == "original" else f"'{other}' is"
        kept, sentence = result, f"{told}: kept '{variant}' ({where} in checked/)"
    log.warning("%s", sentence)
    kept.report.checked = sentence[0].upper() + sentence[1:] + "."
    kept.report.write(main.report_json, main.report_md)
    return kept


@dataclass(frozen=True)
class PipelineOptions:
    """The options of every stage ``run`` calls."""

    input: InputOptions = field(default_factory=InputOptions)
    features: FeatureOptions = field(default_factory=FeatureOptions)
    enhance: EnhanceOptions = field(default_factory=EnhanceOptions)
    select: SelectOptions = field(default_factory=SelectOptions)
    reconstruct: ReconstructOptions = field(default_factory=ReconstructOptions)
    dense: DenseOptions = field(default_factory=DenseOptions)
    report: ReportOptions = field(default_factory=ReportOptions)


@dataclass
class RunResult:
    """What each stage of :func:`run` gave; ``None`` for a stage it did not run."""

    enhanced: BatchResult | None
    selection: SelectionResult | None
    reconstruction: ReconstructResult
    dense: DenseResult | None
    page: PageResult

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
        return out


def run(ws: Workspace, opts: PipelineOptions | None = None, *,
        start: Literal["enhance", "reconstruct"] = "enhance", executor: Executor | None = None,
        verbose: bool = False) -> RunResult:
    """``enhance``, ``select-colormap`` (for ``--variant auto``), ``reconstruct`` and, with
    ``opts.reconstruct.dense``, ``dense``; a rerun resumes where the last one stopped.

    ``start="reconstruct"`` is the ``reconstruct`` command: no enhanced images are written,
    and an earlier selection is taken as it is (one is run only if there is none).
    """
    opts = opts or PipelineOptions()
    on_error = opts.input.on_error
    enhanced = selection = dense_result = None
    with using(executor) as pool:
        if start == "enhance":
            enhanced = enhance(ws, opts.enhance, on_error=on_error, executor=pool)
            log.info("enhanced %d images: %d written, %d already done, %d failed, in %.1f s",
                     enhanced.images, enhanced.written, enhanced.skipped, enhanced.failed,
                     enhanced.seconds)
            if opts.reconstruct.variant == "auto":
                selection = select_colormap(ws, opts.select, enhance_opts=opts.enhance,
                                            feature_opts=opts.features, on_error=on_error,
                                            executor=pool)
                log.info("selected: %s (%s). %s", selection.winner, selection.cost(),
                         selection.verdict)
        reconstruction = reconstruct(ws, opts.reconstruct, enhance_opts=opts.enhance,
                                     select_opts=opts.select, feature_opts=opts.features,
                                     on_error=on_error, executor=pool, verbose=verbose)
        if opts.reconstruct.dense:
            dense_result = dense(ws, opts.dense, on_error=on_error, executor=pool,
                                 verbose=verbose)
    page = report_page(ws, opts.report)
    return RunResult(enhanced, selection, reconstruction, dense_result, page)
