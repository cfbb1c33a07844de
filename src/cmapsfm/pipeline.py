"""The pipeline: the stages in order, and the choices that join the selection to the model.

``reconstruct`` resolves ``--variant auto`` (the tournament's winner, selecting first when
there is none, and the originals instead when this workspace measured them doing better) and
the ``topN`` candidates of ``best-per-image``, then builds the model (:mod:`cmapsfm.sfm`).
``auto`` never ends below the originals: when the variant's model is not whole (it split, or
left images out) or there is no usable model at all, the originals are built with the same
options too and the better is kept; with ``--repair auto`` the cheap repair is tried on both
before a mapping repair on either.
``run`` is ``frames`` (for a video), ``enhance``, ``select-colormap``, ``reconstruct`` and,
when asked, ``dense``, then the HTML report.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Literal

from .core import atomic
from .core.errors import OptionsError, TooFewMatchesError
from .core.executor import Executor, using
from .core.options import (
    DenseOptions,
    EnhanceOptions,
    FeatureOptions,
    FramesOptions,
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
from .video.stage import FramesResult, extract_frames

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
                ws, variant, recipes(ws, variant, opts, enhance_opts, feature_opts),
                margin=opts.originals_margin)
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
        variant = check_variant(variant, per_image=True)
        if other is None:
            result = build_model(ws, variant, opts, enhance_opts=enhance_opts,
                                 feature_opts=feature_opts, candidates=candidates, notes=notes,
                                 on_error=on_error, executor=pool, verbose=verbose)
        else:
            result = _Guard(ws, variant, other, opts, enhance_opts, feature_opts, candidates,
                            notes, on_error, pool, verbose).run()
        if opts.variant == "auto" and result.variant == variant != "original" \
                and result.report.checked is None:
            better = measurements.originals_do_better(
                ws, variant, recipes(ws, variant, opts, enhance_opts, feature_opts),
                margin=opts.originals_margin)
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


Built = ReconstructResult | TooFewMatchesError


class _Guard:
    """``auto``'s build of ``variant``, checked against ``other`` when its model is not whole:
    the better (:func:`measurements.beats_originals`; one of the two is the originals) is kept
    in place, the other in ``checked/<name>/``.

    With ``--repair auto`` the cheap repairs (merge) are tried on both before a mapping repair
    on either: the mapping repairs go to the better of the two, continuing its models, and to
    the other only when that one stays broken.
    """

    def __init__(self, ws: Workspace, variant: str, other: str, opts: ReconstructOptions,
                 enhance_opts: EnhanceOptions, feature_opts: FeatureOptions | None,
                 candidates: list[str], notes: list[str], on_error: str, executor: Executor,
                 verbose: bool) -> None:
        self.ws, self.variant, self.other, self.opts = ws, variant, other, opts
        self.kwargs = dict(enhance_opts=enhance_opts, feature_opts=feature_opts,
                           on_error=on_error, executor=executor, verbose=verbose)
        self.mine = dict(candidates=candidates, notes=notes)
        self.built: dict[str, Built] = {}
        # A rerun may find the other's build in place (it was kept, or a kill left it there).
        here = atomic.read_json(ws.models().state_file).get("features", {}).get("variant")
        self.in_place = other if here == other else variant

    def run(self) -> ReconstructResult:
        staged = self.opts.repair == "auto"
        variant, other = self.variant, self.other
        if _whole(self.build(variant, defer=staged)):
            return self.built[variant]
        log.info("'%s' gave %s: building %s to check", variant, _gave(self.built[variant]),
                 _called(other))
        self.build(other, defer=staged)
        if staged:  # the better first; the other only if that one stays broken
            for name in self.ranked():
                if _whole(self.built[name]):
                    break
                if self.waiting(name) and _whole(self.build(name, defer=False)):
                    break
        return self.keep()

    def build(self, name: str, defer: bool) -> Built:
        """Build ``name`` in place (resuming its earlier build, if any)."""
        self.put_in_place(name)
        try:
            self.built[name] = build_model(
                self.ws, name, self.opts, defer_mapping_repairs=defer, **self.kwargs,
                **(self.mine if name == self.variant else {}))
        except TooFewMatchesError as failed:
            self.built[name] = failed
        return self.built[name]

    def rank(self, name: str) -> tuple[int, int]:
        """Registered images, then points; a build that failed ranks last."""
        built = self.built.get(name)
        if not isinstance(built, ReconstructResult):
            return (-1, -1)
        return (built.report.registered_images, built.report.points3D)

    def ranked(self) -> tuple[str, str]:
        """The two builds, the one that would be kept now first."""
        orig, var = ("original", self.other) if self.variant == "original" else \
            (self.other, self.variant)
        if measurements.beats_originals(self.rank(var), self.rank(orig),
                                        self.opts.originals_margin):
            return var, orig
        return orig, var

    def waiting(self, name: str) -> bool:
        """Whether a mapping repair (or, for a failed build, any) is still to try."""
        built = self.built[name]
        return not isinstance(built, ReconstructResult) or bool(built.report.repairs_waiting)

    def keep(self) -> ReconstructResult:
        variant, other = self.variant, self.other
        mine, theirs = self.built[variant], self.built[other]
        best, loser = self.ranked()
        if self.rank(best) == (-1, -1):
            raise TooFewMatchesError(f"{mine}; {_called(other)}, built to check, gave no "
                                     f"usable model either: {theirs}") from None
        self.put_in_place(best)
        where = "the originals are" if loser == "original" else f"'{loser}' is"
        near = f"; '{loser}' has at most {self.opts.originals_margin * 100:g}% more points, " \
            "a near tie" if self.rank(best) < self.rank(loser) else ""
        sentence = (f"Features from '{variant}' gave {_gave(mine)}; {_called(other)}, built to "
                    f"check, gave {_gave(theirs)}: kept {_called(best)} ({where} in "
                    f"checked/){near}.")
        log.warning("%s", sentence)
        kept = self.built[best]
        kept.report.checked = sentence
        kept.report.write(self.ws.models().report_json, self.ws.models().report_md)
        return kept

    def put_in_place(self, name: str) -> None:
        """Move the build in place to ``checked/<its name>/`` and ``name``'s, if any, in."""
        if self.in_place != name:
            self.ws.models().move_to(self.ws.checked_models(self.in_place))
            if self.ws.checked_models(name).exists():
                self.ws.checked_models(name).move_to(self.ws.models())
            self.in_place = name


def _whole(built: Built) -> bool:
    return isinstance(built, ReconstructResult) and built.report.whole


def _gave(built: Built) -> str:
    """What a build gave, in words."""
    if not isinstance(built, ReconstructResult):
        return f"no usable model ({built})"
    r = built.report
    waiting = f" (repairs not tried: {', '.join(r.repairs_waiting)})" \
        if r.repairs_waiting else ""
    return (f"{r.registered_images}/{r.images} images in {len(r.models)} model(s) with "
            f"{r.points3D} points{waiting}")


@dataclass(frozen=True)
class PipelineOptions:
    """The options of every stage ``run`` calls."""

    input: InputOptions = field(default_factory=InputOptions)
    frames: FramesOptions = field(default_factory=FramesOptions)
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
    frames: FramesResult | None = None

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
    """``frames`` (a workspace made for a video), ``enhance``, ``select-colormap`` (for
    ``--variant auto``), ``reconstruct`` and, with ``opts.reconstruct.dense``, ``dense``; a
    rerun resumes where the last one stopped.

    ``start="reconstruct"`` is the ``reconstruct`` command: no enhanced images are written,
    and an earlier selection is taken as it is (one is run only if there is none).
    """
    opts = opts or PipelineOptions()
    on_error = opts.input.on_error
    enhanced = selection = dense_result = frames = None
    with using(executor) as pool:
        if ws.video is not None and start == "enhance":
            frames = extract_frames(ws, opts.frames, executor=pool)
            log.info("%s", frames.message())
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
        page = report_page(ws, opts.report, executor=pool)
    return RunResult(enhanced, selection, reconstruction, dense_result, page, frames)
