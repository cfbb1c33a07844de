"""``reconstruct``: sparse SfM with features from the chosen variant and everything else from the
original images; resumable stage by stage, and honest when the originals do better.

Resume: the database keeps extracted images and matched pairs (COLMAP's matchers skip pairs that
exist); ``state/reconstruct.json`` records the recipe of each step, and a changed recipe redoes
that step and those after it, never silently mixes two.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from . import atomic
from .colmap import link_latest_log, logs_to, pycolmap
from .errors import InputError, TooFewMatchesError
from .executor import Executor, resolve_jobs, using
from .features import (PER_IMAGE, check_variant, extract_variant_features, features_of,
                       features_recipe, import_cameras)
from .imageio import scan_images
from .mapping import map_sparse, read_models, write_models
from .matching import match_database
from .options import EnhanceOptions, ReconstructOptions, SelectOptions, to_dict
from .per_image import choose_per_image, copy_features
from .repair import is_whole, repair
from .report import CostMeter, build_report, summary, write_report
from .workspace import ModelPaths, Workspace

log = logging.getLogger(__name__)


@dataclass
class ReconstructResult:
    variant: str
    report: dict
    report_path: Path
    model_dir: Path

    def summary(self) -> dict:
        return summary(self.report)


def reconstruct(ws: Workspace, opts: ReconstructOptions | None = None,
                enhance_opts: EnhanceOptions | None = None,
                select_opts: SelectOptions | None = None, *,
                verbose: bool = False, executor: Executor | None = None) -> ReconstructResult:
    """Reconstruct ``ws.source`` into ``ws.sparse_dir`` with features from ``opts.variant``.

    Per-image and per-pair work runs on ``executor`` (default: a local pool of ``opts.jobs``
    workers); mapping runs here.

    ``auto`` takes select-colormap's winner (running the selection first if there is none), and
    falls back to the better variant when an earlier measurement shows the originals do better.
    """
    opts = opts or ReconstructOptions()
    enhance_opts = enhance_opts or EnhanceOptions()
    _image_names(ws)  # a folder that cannot be reconstructed fails before any selection
    ws.save_options("reconstruct", opts)
    notes: list[str] = []
    variant = opts.variant
    if variant == "auto":
        from .selection import read_winner, select_colormap

        variant = read_winner(ws)
        if variant is None:
            log.info("no colormap selected yet: running select-colormap first")
            variant = select_colormap(ws, select_opts, enhance_opts, executor).winner
        better = _better_measured(ws, variant, opts)
        if better is not None:
            notes.append(better[1])
            variant = better[0]
    result = build_model(ws, ws.models(), check_variant(variant, per_image=True), opts,
                         enhance_opts, verbose=verbose, notes=notes, executor=executor,
                         select_opts=select_opts)
    if opts.variant == "auto" and variant != "original":
        better = _better_measured(ws, variant, opts)
        if better is not None:  # this run measured worse than the originals did: fall back
            log.warning("%s", better[1])
            return build_model(ws, ws.models(), better[0], opts, enhance_opts, verbose=verbose,
                               notes=[better[1]], executor=executor)
    return result


def _image_names(ws: Workspace) -> list[str]:
    names = scan_images(ws.source).names
    if len(names) < 2:
        raise InputError(f"need at least 2 images to reconstruct, found {len(names)}", ws.source)
    return names


def build_model(ws: Workspace, paths: ModelPaths, variant: str, opts: ReconstructOptions,
                enhance_opts: EnhanceOptions, *, verbose: bool = False,
                notes: list[str] | None = None, executor: Executor | None = None,
                select_opts: SelectOptions | None = None) -> ReconstructResult:
    """Database, features, matches and models of one variant in ``paths``; report written."""
    names = _image_names(ws)
    logs_to(ws.colmap_log, verbose)
    threads = resolve_jobs(opts.jobs)
    recipe = _recipes(ws, variant, opts, enhance_opts)
    candidates: list[str] = []
    choice: dict[str, str] = {}
    costs = CostMeter()
    with using(executor, opts.jobs) as pool:
        if variant == PER_IMAGE:
            from .compare import expand_variants

            candidates = expand_variants(ws, opts.per_image_candidates, select_opts,
                                         enhance_opts, pool, per_image=False)
            recipe["features"]["candidates"] = candidates
        state = _read_state(paths)
        # A repair killed halfway may have left added matches or pooled features behind.
        if state.get("features") != recipe["features"] or state.get("repairing"):
            paths.remove_database()
            state = {}
        with costs.stage("features") as workers:
            import_cameras(paths.database_path, ws.source, names, opts)
            if variant == PER_IMAGE:
                choice = choose_per_image(ws, names, candidates, opts, enhance_opts, pool,
                                          workers)
                copy_features(paths.database_path, choice,
                              {c: ws.per_image_models(c).database_path for c in candidates})
            else:
                extract_variant_features(paths.database_path, ws.source, variant, opts,
                                         enhance_opts, workers, pool)
        state["features"] = recipe["features"]
        if state.get("matching") != recipe["matching"]:
            with pycolmap.Database.open(str(paths.database_path)) as db:
                db.clear_matches()
                db.clear_two_view_geometries()
            state.pop("mapping", None)
        _write_state(paths, state)
        with costs.stage("matching") as workers:
            matched = match_database(paths.database_path, opts, pool, workers)
    state["matching"] = recipe["matching"]
    _write_state(paths, state)
    if matched.pairs_verified == 0:
        raise TooFewMatchesError(
            f"too few matches: no image pair has enough verified matches with features from "
            f"'{variant}' (try --variant original, another colormap, or more overlap)", ws.source)
    models = read_models(paths) if state.get("mapping") == recipe["mapping"] else []
    if not models:
        with costs.stage("mapping"):
            models = map_sparse(paths, ws.source, opts, threads, len(names)).models
        attempts = []
        if opts.repair != "off" and not is_whole(models, names):
            with costs.stage("repair"):  # also when there is no model at all
                _write_state(paths, {**state, "repairing": True})
                second = "enhanced" if variant == "original" else "original"
                repaired, attempts = repair(
                    paths, ws.source, names, models, opts, threads, executor,
                    lambda name: features_of(ws.source, name, second, opts, enhance_opts))
                _write_state(paths, state)  # finished: kept, or rolled back
                if repaired is not models:
                    write_models(paths, repaired)
                    models = repaired
        if not models:
            tried = f"; repairs tried: {', '.join(a.method for a in attempts)}" if attempts else ""
            raise TooFewMatchesError(
                f"too few matches: the mapper built no model from '{variant}' features "
                f"({matched.pairs_verified} verified pairs{tried})", ws.source)
        state["mapping"] = recipe["mapping"]
        state["repair"] = [a.to_dict() for a in attempts]
        _write_state(paths, state)
    warnings = list(notes or [])
    comparison = _compare_with_originals(ws, variant, models, opts)
    if comparison:
        warnings.insert(0, comparison)
    report = build_report(variant, paths.database_path, models, costs, warnings)
    report["repair"] = state.get("repair", [])
    if variant == PER_IMAGE:
        choice = choice or atomic.read_json(ws.per_image_choice).get("choice", {})
        report["per_image"] = {c: sorted(n for n, v in choice.items() if v == c)
                               for c in candidates}
    report["options"] = to_dict(opts)
    write_report(report, paths.report_json, paths.report_md)
    link_latest_log(ws.colmap_log)
    _record_measurement(ws, variant, report, recipe)
    return ReconstructResult(variant=variant, report=report, report_path=paths.report_json,
                             model_dir=paths.model_dir(0))


# -- recipes and resume state --------------------------------------------------------------------
def _recipes(ws: Workspace, variant: str, opts: ReconstructOptions,
             enhance_opts: EnhanceOptions) -> dict:
    features = features_recipe(ws.source, variant, opts, enhance_opts)
    matching = {"matcher": opts.matcher, "max_num_matches": opts.max_num_matches,
                "seed": opts.seed}
    if opts.matcher == "sequential":
        matching.update(overlap=opts.sequential_overlap, loop_detection=opts.loop_detection)
    if opts.matcher == "spatial":
        matching["max_distance"] = opts.spatial_max_distance
    if opts.matcher == "vocabtree" or opts.loop_detection:
        matching["vocab_tree"] = opts.vocab_tree
    mapping = {"mapper": opts.mapper, "min_model_size": opts.min_model_size, "seed": opts.seed,
               "repair": opts.repair, "repair_window": opts.repair_window}
    return {"features": features, "matching": matching, "mapping": mapping}


def _read_state(paths: ModelPaths) -> dict:
    return atomic.read_json(paths.state_file) if paths.database_path.exists() else {}


def _write_state(paths: ModelPaths, state: dict) -> None:
    atomic.write_json(paths.state_file, state)


# -- "do the originals do better?" ----------------------------------------------------------------
def _measurements(ws: Workspace) -> dict:
    return atomic.read_json(ws.measurements_path)


def _comparable(recipe: dict, opts: ReconstructOptions) -> bool:
    """A measurement counts only if it was made with the same matcher and mapper."""
    return recipe.get("matching", {}).get("matcher") == opts.matcher and \
        recipe.get("mapping", {}).get("mapper") == opts.mapper


def _record_measurement(ws: Workspace, variant: str, report: dict, recipe: dict) -> None:
    data = _measurements(ws)
    data[variant] = {"registered_images": report["registered_images"],
                     "points3D": report["points3D"], "images": report["images"],
                     "recipe": recipe}
    atomic.write_json(ws.measurements_path, data)


def _better_measured(ws: Workspace, variant: str, opts: ReconstructOptions):
    """``(better_variant, sentence)`` when a measured variant beat ``variant``, else ``None``."""
    data = {k: v for k, v in _measurements(ws).items() if _comparable(v.get("recipe", {}), opts)}
    if variant not in data or "original" not in data or variant == "original":
        return None
    mine, orig = data[variant], data["original"]
    if (orig["registered_images"], orig["points3D"]) > (mine["registered_images"],
                                                        mine["points3D"]):
        return "original", (
            f"the original images do better than '{variant}': {orig['registered_images']} "
            f"registered images and {orig['points3D']} points against "
            f"{mine['registered_images']} and {mine['points3D']}; using the originals")
    return None


def _compare_with_originals(ws: Workspace, variant: str, models: list,
                            opts: ReconstructOptions) -> str | None:
    if variant == "original":
        return None
    data = _measurements(ws).get("original")
    if not data or not _comparable(data.get("recipe", {}), opts):
        return None
    reg, pts = models[0].num_reg_images(), models[0].num_points3D()
    if reg < data["registered_images"] or pts < data["points3D"]:
        return (f"features from '{variant}' registered {reg} images with {pts} points; the "
                f"original images registered {data['registered_images']} with "
                f"{data['points3D']} points. The originals do better here.")
    return None
