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
from ..core.errors import InputError, OptionsError, TooFewMatchesError
from ..core.executor import Executor, using
from ..core.options import EnhanceOptions, FeatureOptions, ReconstructOptions, to_dict
from ..core.state import StageState
from ..core.workspace import ModelPaths, Workspace
from ..image.batch import readable_images
from ..image.imageio import scan_images
from ..image.variants import PER_IMAGE, check_variant
from . import measurements, usable
from .features import extract_variant_features, features_of, features_recipe, import_cameras
from .mapping import map_sparse, mapper_for, read_models, write_models
from .matching import pair_counts
from .pairing import match_pairs
from .per_image import choose_per_image, copy_features
from .repair import CHEAP, hopeless, is_whole, methods_of, repair
from .report import Attempt, Report, build_report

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
    names = scan_images(ws.source).names
    if len(names) < 2:
        raise InputError(f"need at least 2 images to reconstruct, found {len(names)}", ws.source)
    return names


def build_model(ws: Workspace, variant: str, opts: ReconstructOptions | None = None, *,
                enhance_opts: EnhanceOptions | None = None,
                feature_opts: FeatureOptions | None = None, paths: ModelPaths | None = None,
                candidates: Sequence[str] = (), notes: Sequence[str] = (),
                defer_mapping_repairs: bool = False, on_error: str = "fail",
                executor: Executor | None = None, verbose: bool = False) -> ReconstructResult:
    """Database, features, matches and models of ``variant`` in ``paths`` (default: the
    workspace's main reconstruction); the report written beside them.

    ``variant`` is ``original``, ``enhanced``, a colormap, or ``best-per-image`` choosing among
    ``candidates`` (concrete variants). Per-image and per-pair work runs on ``executor``
    (default: a local pool, one worker per core); mapping runs here, on its threads. An image
    that does not decode stops it (``on_error="fail"``) or is left out (``"skip"``, listed in
    the report).

    Repairs continue from the models already built: a later call whose mapping recipe differs
    only in ``opts.repair`` (or an earlier call that deferred them) tries the repairs not yet
    tried on those models instead of mapping again. ``defer_mapping_repairs`` tries only the
    cheap ones now (:data:`CHEAP`); the report lists the rest as waiting.
    """
    opts = opts or ReconstructOptions()
    if opts.mapper == "auto":  # resolved once, so the recipes and repairs see the mapper
        opts = replace(opts, mapper=mapper_for(opts, len(image_names(ws))))
    enhance_opts = enhance_opts or EnhanceOptions()
    feature_opts = feature_opts or FeatureOptions()
    paths = paths or ws.models()
    check_variant(variant, per_image=True)
    if variant == PER_IMAGE and len(candidates) < 2:
        raise OptionsError("best-per-image needs at least 2 candidate variants to choose from")
    logs_to(ws.colmap_log, verbose)
    recipe = recipes(ws, variant, opts, enhance_opts, feature_opts)
    if variant == PER_IMAGE:
        recipe["features"]["candidates"] = list(candidates)
    choice: dict[str, str] = {}
    costs = CostMeter(prefix=f"reconstruct ({variant})")
    with using(executor) as pool:
        threads = pool.threads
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
        with costs.stage("features") as workers:
            import_cameras(paths.database_path, ws.source, names, opts)
            if variant == PER_IMAGE:
                choice = choose_per_image(ws, names, list(candidates), opts, enhance_opts, pool,
                                          workers, feature_opts)
                copy_features(paths.database_path, choice,
                              {c: ws.per_image_models(c).database_path for c in candidates})
            else:
                extracted = extract_variant_features(paths.database_path, ws.source, variant,
                                                     opts, enhance_opts, workers, pool,
                                                     feature_opts)
                state.note("peak_thresholds", {**state.get("peak_thresholds", {}),
                                               **extracted.peak_thresholds})
        state.record("features", recipe["features"])
        if not state.current("matching", recipe["matching"]):
            if state.get("matching_started") != recipe["matching"]:  # else: resume it
                with pycolmap.Database.open(str(paths.database_path)) as db:
                    db.clear_matches()
                    db.clear_two_view_geometries()
                state.invalidate("matching")
                state.note("matching_started", recipe["matching"])
            with costs.stage("matching") as workers:
                pairing = match_pairs(paths.database_path, opts, pool, workers,
                                      tree=paths.vocab_tree)
            state.note("pairs", f"{pairing.matcher} ({pairing.why})")
            state.record("matching", recipe["matching"])
        # Matched once: a rerun must not pair again from the links a repair added.
        pairs_verified = pair_counts(paths.database_path)[1]
        if pairs_verified == 0:
            raise TooFewMatchesError(
                f"too few matches: no image pair has enough verified matches with features "
                f"from '{variant}' (try --variant original, another colormap, or more overlap)",
                ws.source)
        wanted = methods_of(opts.repair)
        tried = [a["method"] for a in state.get("repair", [])]
        now = [m for m in wanted if not defer_mapping_repairs or m in CHEAP]
        pending = [m for m in now if m not in tried]
        continues = (_but_repair(state.get("mapping")) == _but_repair(recipe["mapping"])
                     and set(tried) <= set(wanted))
        models = read_models(paths) if continues else []
        # A build that gave no usable model left its models in fragments/: repairs continue
        # from them, and a call with nothing new to try fails again without mapping.
        fragments = read_models(paths.fragments) if continues else []
        try:
            if not models and not fragments:
                models = _map_and_repair(ws, paths, names, variant, opts, enhance_opts,
                                         feature_opts, threads, pool, costs, state,
                                         pairs_verified, now)
            elif not models or (not is_whole(models, names) and pending):
                if pending:
                    log.info("'%s': continuing the repairs of the models built (%s)", variant,
                             ", ".join(pending))
                models = _map_and_repair(ws, paths, names, variant, opts, enhance_opts,
                                         feature_opts, threads, pool, costs, state,
                                         pairs_verified, pending, models + fragments)
        except TooFewMatchesError:
            state.record("mapping", recipe["mapping"])
            raise
        state.record("mapping", recipe["mapping"])
        tried = [a["method"] for a in state.get("repair", [])]
        waiting = [] if is_whole(models, names) or state.get("hopeless") else \
            [m for m in wanted if m not in tried]
    warnings = list(notes)
    warnings += [f"a model the mapper made does not count and is kept in "
                 f"{paths.fragments.sparse_dir}: {why}" for why in state.get("fragments", [])]
    comparison = measurements.originals_do_better(
        ws, variant, recipe, (models[0].num_reg_images(), models[0].num_points3D()),
        margin=opts.originals_margin)
    if comparison and comparison not in warnings:
        warnings.insert(0, comparison[0].upper() + comparison[1:] + ".")
    report = build_report(variant, paths.database_path, models, costs, warnings)
    report.repair = [Attempt(**a) for a in state.get("repair", [])]
    report.repairs_waiting = waiting
    if variant == PER_IMAGE:
        choice = choice or atomic.read_json(ws.per_image_choice).get("choice", {})
        report.per_image = {c: sorted(n for n, v in choice.items() if v == c)
                            for c in candidates}
    report.options = {**to_dict(opts), "features": to_dict(feature_opts)}
    report.pairs = state.get("pairs", "")
    report.unreadable = unreadable
    report.peak_thresholds = {n: t for n, t in state.get("peak_thresholds", {}).items()
                              if n in set(names)}
    report.write(paths.report_json, paths.report_md)
    link_latest_log(ws.colmap_log)
    measurements.record(ws, report, recipe)
    return ReconstructResult(variant=variant, report=report, report_path=paths.report_json,
                             model_dir=paths.model_dir(0))


def _but_repair(mapping: dict | None) -> dict | None:
    """A mapping recipe without its repair: models it made can be repaired further."""
    return None if mapping is None else {k: v for k, v in mapping.items() if k != "repair"}


def _map_and_repair(ws: Workspace, paths: ModelPaths, names: list[str], variant: str,
                    opts: ReconstructOptions, enhance_opts: EnhanceOptions,
                    feature_opts: FeatureOptions, threads: int,
                    executor: Executor, costs: CostMeter, state: StageState,
                    pairs_verified: int, methods: list[str], built: list | None = None) -> list:
    """Map (or take the models ``built`` before, usable ones and fragments alike); when the
    result is not whole, try the repairs ``methods`` (recorded in ``state`` after any tried
    before on ``built``)."""
    earlier = state.get("repair", []) if built is not None else []
    if built is None:
        impossible = hopeless(paths.database_path, names, opts)
        if impossible:  # no mapping can make a model: say so before mapping at all
            state.note("hopeless", impossible)
            raise TooFewMatchesError(f"too few matches: not mapped, since {impossible}",
                                     ws.source)
        with costs.stage("mapping"):
            models = map_sparse(paths, ws.source, opts, threads, len(names), executor).models
    else:
        models = sorted(built, key=lambda r: (-r.num_reg_images(), -r.num_points3D()))
    attempts = []
    skipped = None
    if methods and not is_whole(models, names):
        skipped = hopeless(paths.database_path, names, opts)
        if skipped:
            log.info("no repair tried: %s", skipped)
    if methods and not is_whole(models, names) and not skipped:
        with costs.stage("repair"):  # also when there is no model at all
            state.note("repairing", True)
            second = "enhanced" if variant == "original" else "original"
            repaired, attempts = repair(
                paths, ws.source, names, models, opts, threads, executor,
                lambda name: features_of(ws.source, name, second, opts, enhance_opts,
                                         feature_opts), methods)
            if repaired is not models:
                write_models(paths, repaired)
                models = repaired
    state.data.pop("repairing", None)  # finished: kept, or rolled back
    state.note("hopeless", skipped)
    attempts = earlier + [dataclasses.asdict(a) for a in attempts]
    state.note("repair", attempts)
    tried = (f"; repairs tried: {', '.join(a['method'] for a in attempts)}" if attempts else
             f"; no repair tried: {skipped}" if skipped else "")
    if not models:
        raise TooFewMatchesError(
            f"too few matches: the mapper built no model from '{variant}' features "
            f"({pairs_verified} verified pairs{tried})", ws.source)
    kept, fragments, reasons = usable.split(models, len(names), opts.min_model_size)
    write_models(paths.fragments, fragments)  # kept for inspection, never taken as a result
    if len(kept) < len(models):
        write_models(paths, kept)
    if not kept:
        raise TooFewMatchesError(
            f"no usable model from '{variant}' features: the largest has {reasons[0]}{tried}; "
            f"the fragments are in {paths.fragments.sparse_dir}", ws.source)
    state.note("fragments", reasons)
    return kept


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
    if opts.matcher == "spatial":
        matching["max_distance"] = opts.spatial_max_distance
    if opts.matcher in ("vocabtree", "auto") or opts.loop_detection:
        matching["vocab_tree"] = opts.vocab_tree
    mapper = mapper_for(opts, len(image_names(ws))) if opts.mapper == "auto" else opts.mapper
    mapping = {"mapper": mapper, "min_model_size": opts.min_model_size, "seed": opts.seed,
               "repair": opts.repair, "repair_window": opts.repair_window}
    if mapper == "clustered":
        mapping.update(cluster_size=opts.cluster_size, cluster_overlap=opts.cluster_overlap)
    return {"features": features, "matching": matching, "mapping": mapping}
