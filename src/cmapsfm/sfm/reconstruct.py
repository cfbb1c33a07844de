"""Sparse SfM of one variant: features from its pixels, everything else from the originals.

Resume: the database keeps extracted images and matched pairs (COLMAP's matchers skip pairs that
exist); ``state/reconstruct.json`` records the recipe of each step (:class:`StageState`), and a
changed recipe redoes that step and those after it, never silently mixes two. The one
exception is ``--repair``: a change that only adds repairs (or a call that deferred some)
repairs the models built with the repairs not yet tried on them, without mapping again; one
that drops a repair already tried (``off`` after ``auto``) maps again.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

from ..core import atomic
from ..core.colmap import link_latest_log, logs_to, pycolmap
from ..core.cost import CostMeter
from ..core.errors import (
    InputError,
    NoBaselineError,
    NoOneSceneError,
    OptionsError,
    TooFewMatchesError,
)
from ..core.executor import Executor, using
from ..core.options import EnhanceOptions, FeatureOptions, ReconstructOptions, to_dict
from ..core.state import StageState
from ..core.workspace import ModelPaths, Workspace
from ..image.batch import readable_images, scan_inputs
from ..image.variants import PER_IMAGE, check_variant
from ..match.features import extract_variant_features, features_of, features_recipe, import_cameras
from ..match.matching import pair_counts
from ..match.pairing import match_pairs
from ..match.per_image import choose_per_image, copy_features
from ..model.report import Attempt, Report, build_report, save_report
from ..model.sparse import read_models, write_models
from . import measurements, usable
from .mapping import global_ba_points_for, map_sparse, mapper_for
from .repair import FIRST, hopeless, is_whole, methods_of, no_baseline, repair
from .rigid import not_one_scene

log = logging.getLogger(__name__)

STEPS = ("features", "matching", "mapping")


@dataclass
class ReconstructResult:
    variant: str
    report: Report
    report_path: Path
    model_dir: Path

    def summary(self) -> dict:
        return self.report.summary()

    @property
    def failures(self) -> dict[str, str]:
        """Images left out with ``on_error="skip"``."""
        return self.report.unreadable


def image_names(ws: Workspace) -> list[str]:
    """The input images; fewer than 2 cannot be reconstructed."""
    names = scan_inputs(ws).names
    if len(names) < 2:
        raise InputError(f"need at least 2 images to reconstruct, found {len(names)}", ws.source)
    return names


def build_model(ws: Workspace, variant: str, opts: ReconstructOptions | None = None, *,
                enhance_opts: EnhanceOptions | None = None,
                feature_opts: FeatureOptions | None = None, paths: ModelPaths | None = None,
                candidates: Sequence[str] = (), notes: Sequence[str] = (),
                defer_later_repairs: bool = False, on_error: str = "fail",
                executor: Executor | None = None, verbose: bool = False) -> ReconstructResult:
    """Database, features, matches and models of one variant, with their report.

    Each step (features, matching, mapping with its repairs) resumes from what
    ``state/reconstruct.json`` records (see the module docstring). Per-image and per-pair work
    runs on the executor; mapping runs here, on its threads.

    Parameters
    ----------
    ws : Workspace
        Its ``source`` images are reconstructed.
    variant : str
        ``original``, ``enhanced``, a colormap, or ``best-per-image`` choosing among
        ``candidates`` (at least two concrete variants).
    opts, enhance_opts, feature_opts
        The ``reconstruct``, ``enhance`` and ``features`` options (defaults when ``None``).
    paths : ModelPaths, optional
        Where the build goes; the workspace's main reconstruction by default.
    notes : sequence of str
        Warnings the caller adds to the report.
    defer_later_repairs : bool
        Try only the first repairs (:data:`FIRST`) now; the report lists the rest as waiting
        and a later call tries them on the models built, without mapping again.
    on_error : {"fail", "skip"}
        An image that does not decode stops the build, or is left out and listed.
    executor : Executor, optional
        Shared pool; a local one of one worker per core by default.
    verbose : bool
        COLMAP's log to stderr instead of ``logs/colmap.log``.

    Returns
    -------
    ReconstructResult
        The variant, its :class:`Report` (also written to ``reports/``) and model folder.

    Raises
    ------
    InputError
        Fewer than two readable images, or an unreadable one with ``on_error="fail"``.
    TooFewMatchesError
        No verified pair, or no model of the minimum size (the fragments are kept).
    """
    opts = opts or ReconstructOptions()
    if opts.mapper == "auto":  # resolved once, so the recipes and repairs see the mapper
        opts = replace(opts, mapper=mapper_for(opts, len(image_names(ws))))
    check_variant(variant, per_image=True)
    if variant == PER_IMAGE and len(candidates) < 2:
        raise OptionsError("best-per-image needs at least 2 candidate variants to choose from")
    logs_to(ws.colmap_log, verbose)
    with using(executor) as pool:
        build = _start(ws, variant, opts, enhance_opts or EnhanceOptions(),
                       feature_opts or FeatureOptions(), paths or ws.models(), candidates,
                       on_error, pool)
        choice = _features(build, candidates)
        pairs_verified = _matching(build)
        pool.release()  # mapping runs here: the matching workers' memory is not needed
        models, waiting = _mapping(build, pairs_verified, defer_later_repairs)
    report = _report(build, models, waiting, notes, candidates, choice)
    link_latest_log(ws.colmap_log)
    measurements.record(ws, report, build.recipe)
    return ReconstructResult(variant=variant, report=report,
                             report_path=build.paths.report_json,
                             model_dir=build.paths.model_dir(0))


@dataclass
class _Build:
    """One variant's build in progress: what every step reads, and its records."""

    ws: Workspace
    paths: ModelPaths
    variant: str
    opts: ReconstructOptions
    enhance_opts: EnhanceOptions
    feature_opts: FeatureOptions
    recipe: dict
    names: list[str]
    unreadable: dict[str, str]
    state: StageState
    pool: Executor
    costs: CostMeter

    @property
    def map_threads(self) -> int:
        return self.opts.mapper_threads or self.pool.threads

    def second_features(self, name: str):
        """Features of ``name`` from the other of the originals and the enhanced images
        (the pooled repair's second opinion)."""
        second = "enhanced" if self.variant == "original" else "original"
        return features_of(self.ws.source, name, second, self.opts, self.enhance_opts,
                           self.feature_opts)


def _start(ws: Workspace, variant: str, opts: ReconstructOptions, enhance_opts: EnhanceOptions,
           feature_opts: FeatureOptions, paths: ModelPaths, candidates: Sequence[str],
           on_error: str, pool: Executor) -> _Build:
    """The readable images, the recipes, and the state of an earlier build (a database
    made from another features recipe, or left by a killed repair, is removed)."""
    recipe = recipes(ws, variant, opts, enhance_opts, feature_opts)
    if variant == PER_IMAGE:
        recipe["features"]["candidates"] = list(candidates)
    names, unreadable = readable_images(ws, on_error=on_error, executor=pool)
    if len(names) < 2:
        raise InputError(f"need at least 2 readable images to reconstruct, found "
                         f"{len(names)}", ws.source)
    # A fixed or a newly broken file changes the images mapped: map them again.
    recipe["mapping"]["images"] = hashlib.sha256("\n".join(names).encode()).hexdigest()
    state = StageState.load(paths.state_file, STEPS, valid=paths.database_path.exists())
    # A repair killed halfway may have left added matches or pooled features behind.
    if not state.current("features", recipe["features"]) or state.get("repairing"):
        paths.remove_database()
        state.clear()
    else:
        paths.check_database()
    return _Build(ws, paths, variant, opts, enhance_opts, feature_opts, recipe, names,
                  unreadable, state, pool, CostMeter(prefix=f"reconstruct ({variant})"))


def _features(b: _Build, candidates: Sequence[str]) -> dict[str, str]:
    """Cameras from the originals and keypoints from the variant's pixels (images already in
    the database are skipped); for ``best-per-image``, the variant chosen for each image."""
    choice: dict[str, str] = {}
    with b.costs.stage("features") as workers:
        import_cameras(b.paths.database_path, b.ws.source, b.names, b.opts)
        if b.variant == PER_IMAGE:
            choice = choose_per_image(b.ws, b.names, list(candidates), b.opts, b.enhance_opts,
                                      b.pool, workers, b.feature_opts)
            copy_features(b.paths.database_path, choice,
                          {c: b.ws.per_image_models(c).database_path for c in candidates})
        else:
            extracted = extract_variant_features(b.paths.database_path, b.ws.source, b.variant,
                                                 b.opts, b.enhance_opts, workers, b.pool,
                                                 b.feature_opts)
            b.state.note("peak_thresholds", {**b.state.get("peak_thresholds", {}),
                                             **extracted.peak_thresholds})
    b.state.record("features", b.recipe["features"])
    return choice


def _matching(b: _Build) -> int:
    """Match the pairs ``--matcher`` picks (an interrupted matching resumes); the number of
    verified pairs, counted before any repair adds links."""
    if not b.state.current("matching", b.recipe["matching"]):
        if b.state.get("matching_started") != b.recipe["matching"]:  # else: resume it
            with pycolmap.Database.open(str(b.paths.database_path)) as db:
                db.clear_matches()
                db.clear_two_view_geometries()
            b.state.invalidate("matching")
            b.state.forget_spent("matching", "mapping", "repair")
            b.state.note("matching_started", b.recipe["matching"])
        with b.costs.stage("matching") as workers:
            pairing = match_pairs(b.paths.database_path, b.opts, b.pool, workers,
                                  tree=b.paths.vocab_tree)
        b.state.note("pairs", f"{pairing.matcher} ({pairing.why})")
        b.state.record("matching", b.recipe["matching"])
    pairs_verified = pair_counts(b.paths.database_path)[1]
    if pairs_verified == 0:
        raise TooFewMatchesError(
            f"too few matches: no image pair has enough verified matches with features "
            f"from '{b.variant}' (try --variant original, another colormap, or more overlap)",
            b.ws.source)
    return pairs_verified


def _mapping(b: _Build, pairs_verified: int, defer: bool) -> tuple[list, list[str]]:
    """The models, mapped now or continued from an earlier call's (models and fragments
    alike) with the repairs not tried on them yet; and the repairs still waiting."""
    wanted = methods_of(b.opts.repair)
    tried = [a["method"] for a in b.state.get("repair", [])]
    now = [m for m in wanted if not defer or m in FIRST]
    pending = [m for m in now if m not in tried]
    continues = (_but_repair(b.state.get("mapping")) == _but_repair(b.recipe["mapping"])
                 and set(tried) <= set(wanted))
    models = read_models(b.paths) if continues else []
    if not continues:
        b.state.forget_spent("mapping", "repair")
    # A build that gave no usable model left its models in fragments/: repairs continue
    # from them, and a call with nothing new to try fails again without mapping.
    fragments = read_models(b.paths.fragments) if continues else []
    try:
        if not models and not fragments:
            models = _map_and_repair(b, pairs_verified, now)
        elif not models or (not is_whole(models, b.names) and pending):
            if pending:
                log.info("'%s': continuing the repairs of the models built (%s)", b.variant,
                         ", ".join(pending))
            models = _map_and_repair(b, pairs_verified, pending, models + fragments)
    except TooFewMatchesError:  # a verdict, kept: a later call with nothing new fails alike
        b.state.record("mapping", b.recipe["mapping"])
        raise
    b.state.record("mapping", b.recipe["mapping"])
    tried = [a["method"] for a in b.state.get("repair", [])]
    waiting = [] if is_whole(models, b.names) or b.state.get("hopeless") else \
        [m for m in wanted if m not in tried]
    return models, waiting


def _report(b: _Build, models: list, waiting: list[str], notes: Sequence[str],
            candidates: Sequence[str], choice: dict[str, str]) -> Report:
    """The build's report, counted from the database and the models, written to ``reports/``
    (replacing the parts later stages added to an earlier one)."""
    warnings = list(notes) + b.pool.take_notes()
    warnings += [f"a model the mapper made does not count and is kept in "
                 f"{b.paths.fragments.sparse_dir}: {why}" for why in b.state.get("fragments", [])]
    comparison = measurements.originals_do_better(
        b.ws, b.variant, b.recipe, (models[0].num_reg_images(), models[0].num_points3D()),
        margin=b.opts.originals_margin)
    if comparison and comparison not in warnings:
        warnings.insert(0, comparison[0].upper() + comparison[1:] + ".")
    report = build_report(b.variant, b.paths.database_path, models, b.costs, warnings)
    report.spent = b.state.spend(report.stages)
    report.repair = [Attempt(**a) for a in b.state.get("repair", [])]
    report.repairs_waiting = waiting
    if b.variant == PER_IMAGE:
        choice = choice or atomic.read_json(b.ws.per_image_choice).get("choice", {})
        report.per_image = {c: sorted(n for n, v in choice.items() if v == c)
                            for c in candidates}
    report.options = {**to_dict(b.opts), "features": to_dict(b.feature_opts)}
    report.pairs = b.state.get("pairs", "")
    report.unreadable = b.unreadable
    kept = set(b.names)
    report.peak_thresholds = {n: t for n, t in b.state.get("peak_thresholds", {}).items()
                              if n in kept}
    return save_report(b.paths, "reconstruct", report.to_dict())


def _but_repair(mapping: dict | None) -> dict | None:
    """A mapping recipe without its repair: models it made can be repaired further."""
    return None if mapping is None else {k: v for k, v in mapping.items() if k != "repair"}


def _map_and_repair(b: _Build, pairs_verified: int, methods: list[str],
                    built: list | None = None) -> list:
    """Map (or take the models ``built`` before, usable ones and fragments alike); when the
    result is not whole, try the repairs ``methods`` (recorded after any tried before on
    ``built``); the usable models, the rest kept in ``fragments/``."""
    paths, names, state = b.paths, b.names, b.state
    earlier = state.get("repair", []) if built is not None else []
    if built is None:
        impossible = hopeless(paths.database_path, names, b.opts)
        if impossible:  # no mapping can make a model: say so before mapping at all
            state.note("hopeless", impossible)
            raise TooFewMatchesError(f"too few matches: not mapped, since {impossible}",
                                     b.ws.source)
        flat = no_baseline(paths.database_path, names, b.opts)
        if flat:
            state.note("hopeless", flat)
            raise NoBaselineError(f"no depth: not mapped, since {flat}", b.ws.source)
        with b.costs.stage("mapping"):
            models = map_sparse(paths, b.ws.source, b.opts, b.map_threads, len(names),
                                b.pool).models
    else:
        models = sorted(built, key=lambda r: (-r.num_reg_images(), -r.num_points3D()))
    if not earlier:  # a first mapping, before any repair: a rerun finds the same verdict
        _one_scene(b, models)
    models, attempts, skipped = _repairs(b, models, methods)
    attempts = earlier + [dataclasses.asdict(a) for a in attempts]
    state.note("repair", attempts)
    tried = (f"; repairs tried: {', '.join(a['method'] for a in attempts)}" if attempts else
             f"; no repair tried: {skipped}" if skipped else "")
    if not models:
        raise TooFewMatchesError(
            f"too few matches: the mapper built no model from '{b.variant}' features "
            f"({pairs_verified} verified pairs{tried})", b.ws.source)
    kept, fragments, reasons = usable.split(models, len(names), b.opts.min_model_size)
    write_models(paths.fragments, fragments)  # kept for inspection, never taken as a result
    if len(kept) < len(models):
        write_models(paths, kept)
    if not kept:
        raise TooFewMatchesError(
            f"no usable model from '{b.variant}' features: the largest has {reasons[0]}{tried}; "
            f"the fragments are in {paths.fragments.sparse_dir}", b.ws.source)
    state.note("fragments", reasons)
    return kept


def _one_scene(b: _Build, models: list) -> None:
    """Fail when the models take turns along strong links (:mod:`.rigid`); the repairs join
    weak links, and none is weak there. The models are kept in ``fragments/``."""
    moving = not_one_scene(b.paths.database_path, b.names, models)
    if moving:
        b.state.note("hopeless", moving)
        write_models(b.paths.fragments, models)
        write_models(b.paths, [])
        raise NoOneSceneError(f"no one scene: not repaired, since {moving}; the models are "
                              f"in {b.paths.fragments.sparse_dir}", b.ws.source)


def _repairs(b: _Build, models: list, methods: list[str]) -> tuple[list, list, str | None]:
    """``methods`` tried on models that are not whole, unless the match graph says none can
    help; the models (repaired, or as they were), the attempts, and why none was tried."""
    attempts: list = []
    skipped = None
    if methods and not is_whole(models, b.names):
        skipped = hopeless(b.paths.database_path, b.names, b.opts)
        if skipped:
            log.info("no repair tried: %s", skipped)
        else:
            with b.costs.stage("repair"):  # also when there is no model at all
                b.state.note("repairing", True)
                repaired, attempts = repair(b.paths, b.ws.source, b.names, models, b.opts,
                                            b.map_threads, b.pool, b.second_features,
                                            methods)
                if repaired is not models:
                    write_models(b.paths, repaired)
                    models = repaired
    b.state.data.pop("repairing", None)  # finished: kept, or rolled back
    b.state.note("hopeless", skipped)
    return models, attempts, skipped


def recipes(ws: Workspace, variant: str, opts: ReconstructOptions,
            enhance_opts: EnhanceOptions, feature_opts: FeatureOptions | None = None) -> dict:
    """What each step's output depends on (see the module docstring)."""
    features = features_recipe(ws.source, variant, opts, enhance_opts, feature_opts)
    matching = {"matcher": opts.matcher, "max_num_matches": opts.max_num_matches,
                "seed": opts.seed}
    if opts.matcher in ("sequential", "auto"):
        matching.update(overlap=opts.sequential_overlap, loop_detection=opts.loop_detection)
    if opts.matcher == "auto":
        matching["exhaustive_max_images"] = opts.exhaustive_max_images
        matching["retrieval_images"] = opts.retrieval_images
        matching["loop_period"] = opts.loop_period
    if opts.matcher == "spatial":
        matching["max_distance"] = opts.spatial_max_distance
    if opts.matcher in ("vocabtree", "auto") or opts.loop_detection:
        matching["vocab_tree"] = opts.vocab_tree
    images = len(image_names(ws))  # one scan of the inputs for both "auto"s
    mapper = mapper_for(opts, images)
    mapping = {"mapper": mapper, "min_model_size": opts.min_model_size, "seed": opts.seed,
               "repair": opts.repair, "repair_window": opts.repair_window}
    if mapper == "clustered":
        mapping.update(cluster_size=opts.cluster_size, cluster_overlap=opts.cluster_overlap)
    points = global_ba_points_for(opts, images)
    if points != "all":
        mapping["global_ba_points"] = points
    return {"features": features, "matching": matching, "mapping": mapping}
