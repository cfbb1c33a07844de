"""Mend a reconstruction that split or left images out, and keep a repair only if it is sound.

Repairs, in the order ``auto`` tries them (each alone by name), until one model holds every
image; the cheap, exact one first:

- ``merge``: align each smaller model to the largest through the images they share or the
  points they have in common (through a shared image or the cross matches at the break), then
  triangulate again and adjust (:mod:`cmapsfm.sfm.merge`); the mapper is not run again, so it
  takes seconds where the others map again, and it declines at once when the
  models have too little in common.
- ``bridge``: map only the images within ``2 * repair_window`` of each break (capture order),
  with the lower registration thresholds of ``relaxed``, one task per break on the executor;
  each such bridge shares images with the models on both sides of its break, and merge's
  checks chain them into one (:func:`cmapsfm.sfm.merge.merge_clusters`). The repair of a
  survey: it maps a few dozen images where the others map every one again. Skipped when the
  breaks' neighbourhoods hold half the images or more (then mapping everything costs little
  more).
- ``window``: match every pair within ``repair_window`` images of each break (and of each
  unregistered image) that the matcher did not try (sequential, spatial and vocabulary-tree
  matching skip most pairs), and the break images' transitive pairs (linked through a common
  neighbour but never tried), then map again.
- ``loops``: match the images outside the largest model with those inside it, the pairs the
  matcher did not try: all of them when they are no more than the pairs matched so far, else
  each outside image with its ``--retrieval-images`` most similar inside (a vocabulary tree of
  the set's own descriptors, or ``--vocab-tree``); then map again. A survey that comes back
  over where it began after a gap is joined by loop closures far from the break in capture
  order, which ``window`` never tries (every 4th frame of subvo_full: 16 frames after a 17 s
  gap link to the first minute by dozens of pairs of 20-29 inliers, and to the frame before
  the gap by one). Its pairs grow as the images outside the model times the retrieved, not
  as the model's size times theirs.
- ``global``: map with the global mapper (GLOMAP), which solves every camera at once from
  the whole match graph instead of growing one model pair by pair: where exhaustive matching
  leaves ``window`` nothing to add, it is the repair that can still register every image
  (Lund: 29 of 29 from the originals' 2-image scrap). On dinoSparseRing (16 views 22.5
  degrees apart, links of 17-20 inliers) it has made 16 images with cameras 26-134 degrees
  wrong, which the rails that compare a repair with the model it replaces cannot see, so a
  global model is also checked against its own pairs' rotations
  (:func:`cmapsfm.sfm.rotations.untrusted`), and its scale must carry through it
  (:func:`cmapsfm.sfm.tracks.unscaled`).
- ``pooled``: give each image at a break the keypoints of a second variant too (the originals,
  or the enhanced images when the model is from the originals), minus those within
  ``POOL_RADIUS`` px of one it has, so neither variant loses what the other found; then match
  the pairs within the window again and map again. New keypoints are appended, so the
  existing matches of these images stay valid, and a rollback restores the old features and
  matches exactly.
- ``relaxed``: map again with lower registration thresholds
  (:data:`cmapsfm.sfm.registration.RELAXED`): a weak link of 20-30 inliers, below COLMAP's
  30, can then hold. pycolmap applies them to every image, so the repair rails below decide.
- ``restart``: map again from ``restarts`` other seeds (another initial pair, other RANSAC
  samples); each is judged by the repair rails and the best that passes is kept. With more
  than one thread COLMAP's incremental mapper is not repeatable even from one seed, so a
  break that sits on a knife's edge is a coin toss; several tosses make it a choice.

``window`` maps again by continuing the largest model (COLMAP's mapper registers the images
it lacks, then makes models of what is left), not from scratch: the images it holds are not
registered again. ``pooled`` maps from scratch (its break images hold more keypoints than the
model knows), and so does ``relaxed``: continued, it bent a model that from scratch it joined
soundly.

``bridge``, ``relaxed``, ``global`` and ``restart`` are skipped when the largest model already
holds every image of its part of the match graph: no mapping joins images with no verified
match to it.

Repair rails: a repair is kept only if the largest model gains images, or there are fewer
models without the largest losing any; the mean reprojection error rises by at most
``MAX_REPROJ_RISE`` px; and the cameras of every old model keep their layout: after a
similarity alignment on the images it shares with the new largest model, none moves by more
than ``MAX_POSE_SHIFT`` of that old model's extent. (A join through one bad pose can keep one
side perfect and shrink the other to a dot; this rail catches it.) A ``global`` model must
also agree with the relative rotations of its own verified pairs.
Otherwise it is rolled back (the matches a ``window`` repair added are deleted) and the report
says why. Every attempt is recorded with its numbers before and after.
"""

from __future__ import annotations

import logging
import shutil
import sqlite3
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from ..core.colmap import pycolmap
from ..core.executor import Executor
from ..core.graph import component_sizes
from ..core.options import ReconstructOptions
from ..core.turning import TURNING_SHARE
from ..core.workspace import ModelPaths
from ..match.matching import match_database, tried_pairs, user_vocab_tree
from ..match.pairing import transitive_pairs
from ..match.retrieval import similar_pairs
from ..match.viewgraph import capture_breaks, capture_order, model_of, part_of, read_links
from ..model.groundtruth import similarity
from ..model.report import Attempt
from .clusters import map_clusters
from .mapping import run_mapper
from .merge import merge_clusters, merge_models
from .panorama import turning
from .rotations import untrusted
from .tracks import unscaled
from .usable import min_model_size

log = logging.getLogger(__name__)

#: Largest rise of the mean reprojection error a repair may cause, pixels.
MAX_REPROJ_RISE = 0.5
#: Largest camera-centre shift of already registered images, as a fraction of the model extent.
MAX_POSE_SHIFT = 0.02
#: Most transitive pairs the ``window`` repair adds per break image.
TRANSITIVE_PAIRS = 20
#: A second variant's keypoint within this distance (px) of one the image has is a duplicate.
POOL_RADIUS = 1.5

#: ``second_features(name) -> (keypoints (N, 6) float32, descriptors (N, 128) uint8)``: the
#: second variant's features of one image, for the ``pooled`` repair.
SecondFeatures = Callable[[str], tuple[np.ndarray, np.ndarray]]


def state_of(models: list, names: list[str]) -> dict:
    """Models' sizes, registered images, mean reprojection error of the largest."""
    main = models[0] if models else None
    return {"models": [m.num_reg_images() for m in models],
            "registered_images": len(model_of(models)), "images": len(names),
            "main_registered": main.num_reg_images() if main else 0,
            "main_points3D": main.num_points3D() if main else 0,
            "mean_reprojection_error":
                round(main.compute_mean_reprojection_error(), 4) if main else 0.0}


def is_whole(models: list, names: list[str]) -> bool:
    return len(models) == 1 and models[0].num_reg_images() == len(names)


def break_images(models: list, names: list[str]) -> list[str]:
    """Images on either side of each break in capture order, and the unregistered ones."""
    where = model_of(models)
    order = capture_order(names)
    out = []
    for a, b in capture_breaks(order, where):
        out += [n for n in (a, b) if n not in out]
    return out + [n for n in order if n not in where and n not in out]


def hopeless(database: Path, names: list[str], opts: ReconstructOptions) -> str | None:
    """Why no repair can make a model of the minimum size, or ``None`` if one might.

    Every pair has been tried and the match graph's largest connected part holds fewer images
    than a usable model needs: no matching or mapping setting joins images that share no
    verified match (``pooled`` adds keypoints only to images already linked at a break).
    """
    size = min_model_size(opts.min_model_size, len(names))
    links = read_links(database)[1]
    largest = max(component_sizes(names, links), default=0)
    every_pair = len(names) * (len(names) - 1) // 2
    if largest < size and len(tried_pairs(database)) >= every_pair:
        return (f"the match graph's largest connected part has {largest} of {len(names)} "
                f"images, fewer than a usable model needs ({size}), and every pair was "
                "matched: no repair can join images that share no verified match")
    return None


def no_baseline(database: Path, names: list[str], opts: ReconstructOptions) -> str | None:
    """Why the verified pairs hold no depth to map, or ``None`` if they might: nearly every
    pair is the camera turning on the spot or not moving (:mod:`.panorama`), and the pairs
    with a baseline join fewer images than a usable model needs. Other features of the same
    frames would only find the same homographies."""
    size = min_model_size(opts.min_model_size, len(names))
    turn = turning(database, names)
    if turn is None or turn.largest >= size or turn.rotations < TURNING_SHARE * turn.pairs:
        return None
    how = ("each pair's homography is near the identity at any focal length: the views do "
           "not move" if turn.still else
           f"at a focal length of {turn.focal:.0f} px each pair's homography is a rotation")
    return (f"{turn.rotations} of {turn.pairs} verified pairs are the camera turning alone "
            f"or not moving ({how}): the pairs with a baseline join at most {turn.largest} of "
            f"{len(names)} images, fewer than a usable model needs ({size}); a panorama or a "
            "still view holds no depth to triangulate")


#: ``--repair auto``'s repairs, in the order it tries them.
AUTO = ("merge", "bridge", "window", "global", "loops", "pooled", "relaxed", "restart")
#: The repairs tried on a variant before the originals check builds a second one: ``merge``
#: maps nothing, ``bridge`` maps the breaks' neighbourhoods, ``global`` maps every image in
#: one pass. ``loops`` matches and maps every image again, which costs more than a second
#: build where that build's ``merge`` joins: 24 frames of subvo_pool with a skipped stretch
#: took 274 s with it among these and 216 s without, for the same model.
FIRST = ("merge", "bridge", "global")


def methods_of(spec: str) -> list[str]:
    """The repairs ``--repair spec`` tries, in order (none for ``off``)."""
    return [] if spec == "off" else list(AUTO) if spec == "auto" else [spec]


def repair(paths: ModelPaths, source: Path, names: list[str], models: list,
           opts: ReconstructOptions, threads: int, executor: Executor | None = None,
           second_features: SecondFeatures | None = None,
           methods: list[str] | None = None) -> tuple[list, list[Attempt]]:
    """Try ``methods`` (default: those ``opts.repair`` names) in order, until the model is
    whole; each result is kept only if the repair rails pass (:func:`judge`).

    Parameters
    ----------
    paths : ModelPaths
        The reconstruction: its database (a repair may add matches or features to it) and
        its ``sparse/`` folder for staging.
    source : Path
        The original images (cameras and colours).
    names : list of str
        Every image meant to be registered.
    models : list of pycolmap.Reconstruction
        The models built, largest first.
    opts : ReconstructOptions
        Mapper, window, restarts and the minimum model size.
    threads : int
        Threads for the mapper.
    executor : Executor, optional
        ``window`` and ``pooled`` match on it, as the matcher does.
    second_features : callable, optional
        ``name -> (keypoints, descriptors)`` from a second variant, for ``pooled``.
    methods : list of str, optional
        The repairs in order; :func:`methods_of` ``(opts.repair)`` by default.

    Returns
    -------
    models : list
        The models to keep (``models`` itself when no repair was kept).
    attempts : list of Attempt
        One per repair tried or skipped, with why.
    """
    methods = methods_of(opts.repair) if methods is None else methods
    attempts: list[Attempt] = []
    for method in methods:
        if is_whole(models, names):
            break
        start = time.perf_counter()
        where, before = break_images(models, names), state_of(models, names)
        job = _Job(paths, source, names, models, opts, threads, executor, second_features,
                   where, before)
        tried = _TRIES[method](job)
        if tried.models is None:
            attempts.append(Attempt(method, where, before, before, False, tried.note,
                                    round(time.perf_counter() - start, 3)))
            continue
        after = state_of(tried.models, names)
        kept, why = judge(models, tried.models, before, after,
                          min_model_size(opts.min_model_size, len(names)))
        if kept and method == "global":
            doubt = untrusted(paths.database_path, tried.models[0]) or unscaled(tried.models[0])
            if doubt is not None:
                kept, why = False, f"the global mapper's cameras are not trusted: {doubt}"
        why = f"{why} ({tried.note})" if tried.note else why
        if not kept:
            tried.undo()
        attempts.append(Attempt(method, where, before, after, kept, why,
                                round(time.perf_counter() - start, 3)))
        log.info("repair %s: %s -> %s: %s", method, before["models"], after["models"], why)
        if kept:
            models = tried.models
    return models, attempts


@dataclass
class _Job:
    """What every repair reads: the reconstruction, its models and where they break."""

    paths: ModelPaths
    source: Path
    names: list[str]
    models: list
    opts: ReconstructOptions
    threads: int
    executor: Executor | None
    second_features: SecondFeatures | None
    where: list[str]
    before: dict

    def map(self, opts: ReconstructOptions | None = None, **kwargs) -> list:
        return run_mapper(self.paths, self.source, opts or self.opts, self.threads,
                          len(self.names), **kwargs)


@dataclass
class _Tried:
    """One repair's result: the models it made (``None``: not tried, ``note`` says why),
    what its verdict adds (``note``), and how to take back what it wrote when not kept."""

    models: list | None
    note: str = ""
    undo: Callable[[], None] = lambda: None


def _merge(job: _Job) -> _Tried:
    candidate, merged = merge_models(job.models, job.paths.database_path, job.source,
                                     job.paths.sparse_dir, job.threads)
    if not merged:
        return _Tried(None, "no model to merge: there is at most one" if len(job.models) < 2
                      else "no smaller model aligns with the largest: too few shared images "
                      "and common points, or none that agree")
    return _Tried(candidate, "; ".join(merged))


def _window(job: _Job) -> _Tried:
    database = job.paths.database_path
    added = _match_window(database, job.names, job.where, job.opts, job.executor)
    if not added:
        return _Tried(None, "every pair within the window was already matched")
    return _Tried(job.map(start_from=_continued(job.models, job.opts)),
                  undo=lambda: _delete_pairs(database, added))


def _loops(job: _Job) -> _Tried:
    if not job.opts.retrieval_images:
        return _Tried(None, "no retrieval (--retrieval-images 0)")
    database = job.paths.database_path
    added, how = _match_across(job.paths, job.names, job.models[0], job.opts, job.executor)
    if not added:
        return _Tried(None, f"no pair to add between the largest model and the images outside "
                      f"it ({how}): every one was matched already")
    # From scratch: continued, the mapper bent the largest model where it was weak.
    return _Tried(job.map(), f"{len(added)} pair(s) across the split matched ({how})",
                  undo=lambda: _delete_pairs(database, added))


def _pooled(job: _Job) -> _Tried:
    if job.second_features is None:
        return _Tried(None, "no second variant to pool features from")
    undo = _pool_features(job.paths.database_path, job.names, job.where, job.opts,
                          job.executor, job.second_features)
    # From scratch: the model's images hold fewer keypoints than the database now.
    return _Tried(job.map(), undo=undo)


def _mapping_again(method: Callable[[_Job], _Tried]) -> Callable[[_Job], _Tried]:
    """A repair that maps again: useless where the largest model already holds its whole
    part of the match graph."""
    def tried(job: _Job) -> _Tried:
        if _part_is_whole(job.paths, job.names, job.models):
            return _Tried(None, "the largest model holds every image of its part of the match "
                          "graph: no mapping joins images with no verified match to it")
        return method(job)
    return tried


@_mapping_again
def _bridge(job: _Job) -> _Tried:
    spans = neighbourhoods(capture_order(job.names), job.where, 2 * job.opts.repair_window)
    held = sum(map(len, spans))
    if 2 * held >= len(job.names):
        return _Tried(None, f"the breaks' neighbourhoods hold {held} of {len(job.names)} "
                      "images: mapping every image costs little more")
    staging = job.paths.new_staging_dir("bridge")
    try:
        folders = [staging / str(k) for k in range(len(spans))]
        size = min_model_size(job.opts.min_model_size, len(job.names))
        results = map_clusters(job.paths.database_path, job.source, spans, folders,
                               min_model_size=min(size, min(map(len, spans)) // 2),
                               seed=job.opts.seed, executor=job.executor, relaxed=True)
        bridges = [pycolmap.Reconstruction(str(r.folder)) for r in results
                   if r.folder is not None]
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    if not bridges:
        return _Tried(None, f"no model of the {held} images around the breaks")
    joined, notes = merge_clusters([*job.models, *bridges], job.paths.database_path,
                                   job.source, job.paths.sparse_dir, job.threads)
    mine = {id(b) for b in bridges}
    if not notes or id(joined[0]) in mine:
        return _Tried(None, "no bridge aligned with the models on both sides of its break")
    return _Tried([m for m in joined if id(m) not in mine],
                  f"mapped {held} of {len(job.names)} images around {len(spans)} "
                  f"break(s); {'; '.join(notes)}")


def neighbourhoods(order: list[str], where: list[str], reach: int) -> list[list[str]]:
    """The images within ``reach`` of each ``where`` image in ``order`` (capture order), as
    runs of consecutive images; runs that overlap or touch are one."""
    index = {n: i for i, n in enumerate(order)}
    runs: list[list[int]] = []
    for i in sorted(index[n] for n in where):
        start, end = max(0, i - reach), min(len(order) - 1, i + reach)
        if runs and start <= runs[-1][1] + 1:
            runs[-1][1] = max(runs[-1][1], end)
        else:
            runs.append([start, end])
    return [order[a:b + 1] for a, b in runs]


@_mapping_again
def _global(job: _Job) -> _Tried:
    if job.opts.mapper == "global":
        return _Tried(None, "the model is from the global mapper already")
    return _Tried(job.map(replace(job.opts, mapper="global")))


@_mapping_again
def _restart(job: _Job) -> _Tried:
    candidate, seeds = _best_restart(job.paths, job.source, job.names, job.models,
                                     job.before, job.opts, job.threads)
    return _Tried(candidate, seeds)


@_mapping_again
def _relaxed(job: _Job) -> _Tried:
    if job.opts.mapper != "incremental":
        return _Tried(None, "relaxed registration needs the incremental mapper")
    # From scratch: continued from one side of a real split, it registered the other side
    # onto it and bent the model (see the module docstring).
    return _Tried(job.map(relaxed=True))


_TRIES: dict[str, Callable[[_Job], _Tried]] = {
    "merge": _merge, "window": _window, "bridge": _bridge, "loops": _loops, "pooled": _pooled,
    "global": _global, "restart": _restart, "relaxed": _relaxed}


def _continued(models: list, opts: ReconstructOptions):
    """The model a repair's mapping continues (the largest), or ``None`` to start over: the
    global mapper always starts over."""
    return models[0] if models and opts.mapper == "incremental" else None


def _part_is_whole(paths: ModelPaths, names: list[str], models: list) -> bool:
    """Whether the largest model already registers its whole connected part of the graph."""
    if not models:
        return False
    members = {im.name for im in models[0].images.values() if im.has_pose}
    part = part_of(names, read_links(paths.database_path)[1], next(iter(members)))
    return part <= members


def _best_restart(paths: ModelPaths, source: Path, names: list[str], models: list,
                  before: dict, opts: ReconstructOptions, threads: int) -> tuple[list, str]:
    """The best of ``opts.restarts`` mappings from seeds ``seed+1...`` that pass the repair
    rails (most images in the largest model, then fewer models, then points), or the last
    one tried when none passes; and what each seed gave."""
    size = min_model_size(opts.min_model_size, len(names))
    best, best_key, tried, last = None, None, [], models
    for k in range(1, opts.restarts + 1):
        seed = opts.seed + k
        candidate = run_mapper(paths, source, replace(opts, seed=seed), threads, len(names))
        after = state_of(candidate, names)
        tried.append(f"seed {seed}: {' + '.join(map(str, after['models'])) or 'none'}")
        last = candidate
        if judge(models, candidate, before, after, size)[0]:
            key = (after["main_registered"], -len(after["models"]), after["main_points3D"])
            if best_key is None or key > best_key:
                best, best_key = candidate, key
        if is_whole(candidate, names) and best is candidate:
            break  # nothing can do better than one model with every image
    return (best if best is not None else last), "; ".join(tried)


def judge(old: list, new: list, before: dict, after: dict,
          min_size: int = 2) -> tuple[bool, str]:
    """Whether to keep ``new`` over ``old`` (the repair rails of the module docstring; the new
    largest model must hold at least ``min_size`` images)."""
    gained = after["main_registered"] > before["main_registered"]
    fewer = (len(after["models"]) < len(before["models"])
             and after["main_registered"] >= before["main_registered"])
    if not (gained or fewer):
        return False, (f"no gain: largest model {before['main_registered']} -> "
                       f"{after['main_registered']} images, {len(before['models'])} -> "
                       f"{len(after['models'])} models")
    if after["main_registered"] < min_size:
        return False, (f"the largest model would hold {after['main_registered']} images, "
                       f"fewer than the minimum model size ({min_size})")
    rise = after["mean_reprojection_error"] - before["mean_reprojection_error"]
    if rise > MAX_REPROJ_RISE:
        return False, (f"mean reprojection error rose by {rise:.2f} px "
                       f"(more than {MAX_REPROJ_RISE} px)")
    # Every old model's cameras must keep their layout in the new largest model: a join
    # through a bad pose can keep one side perfect and crush the other.
    shifts = [pose_shift(m, new[0]) for m in old]
    shifts = [x for x in shifts if x is not None]
    shift = max(shifts) if shifts else None
    if shift is not None and not np.isfinite(shift):
        return False, "degenerate: the new model's cameras collapsed onto one another"
    if shift is not None and shift > MAX_POSE_SHIFT:
        return False, (f"registered cameras moved by {shift:.1%} of their model's extent "
                       f"(more than {MAX_POSE_SHIFT:.0%})")
    moved = "n/a" if shift is None else f"{shift:.2%}"
    return True, (f"kept: largest model {before['main_registered']} -> "
                  f"{after['main_registered']} images, {len(before['models'])} -> "
                  f"{len(after['models'])} models, reprojection error "
                  f"{before['mean_reprojection_error']} -> {after['mean_reprojection_error']} "
                  f"px, cameras moved {moved} of the extent")


def pose_shift(old, new) -> float | None:
    """Largest camera-centre distance between ``old`` and ``new`` (aligned by a similarity on
    their shared images) over ``old``'s extent; ``None`` with fewer than 3 shared images."""
    a = {im.name: np.asarray(im.projection_center()) for im in old.images.values()
         if im.has_pose}
    b = {im.name: np.asarray(im.projection_center()) for im in new.images.values()
         if im.has_pose}
    shared = sorted(set(a) & set(b))
    if len(shared) < 3:
        return None
    src = np.array([b[n] for n in shared])
    dst = np.array([a[n] for n in shared])
    extent = float(np.ptp(dst, axis=0).max())
    if float(np.ptp(src, axis=0).max()) <= 1e-9 * max(extent, 1e-12):
        return float("inf")  # the shared cameras coincide in the new model: it is degenerate
    scale, R, t = similarity(src, dst)
    moved = np.linalg.norm(scale * src @ R.T + t - dst, axis=1)
    return float(moved.max() / extent) if extent > 0 else 0.0


def _window_pairs(order: list[str], where: list[str], window: int) -> set[tuple[str, str]]:
    """Pairs ``(a, b)``, ``a < b``, of each ``where`` image with those within ``window`` of it
    in ``order`` (capture order)."""
    index = {n: i for i, n in enumerate(order)}
    return {tuple(sorted((n, order[j]))) for n in where
            for j in range(max(0, index[n] - window), min(len(order), index[n] + window + 1))
            if order[j] != n}


def _match_window(database: Path, names: list[str], where: list[str],
                  opts: ReconstructOptions, executor: Executor | None) -> list[tuple[str, str]]:
    """Match the untried pairs within ``window`` images (capture order) of the break images,
    and their transitive pairs (:func:`transitive_pairs`)."""
    candidates = _window_pairs(capture_order(names), where, opts.repair_window)
    candidates |= set(transitive_pairs(read_links(database)[1], where, TRANSITIVE_PAIRS))
    with pycolmap.Database.open(str(database)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
    tried = tried_pairs(database)
    pairs = sorted(p for p in candidates if tuple(sorted((ids[p[0]], ids[p[1]]))) not in tried)
    if pairs:
        _match_pairs(database, pairs, opts, executor)
    return pairs


def _match_across(paths: ModelPaths, names: list[str], largest, opts: ReconstructOptions,
                  executor: Executor | None) -> tuple[list[tuple[str, str]], str]:
    """Match the untried pairs between the images outside ``largest`` and those inside it:
    all of them when they are no more than the pairs matched so far, else each outside image
    with its ``opts.retrieval_images`` most similar images inside it. Returns the pairs and
    which of the two it was, in words."""
    inside = {im.name for im in largest.images.values() if im.has_pose}
    outside = [n for n in names if n not in inside]
    with pycolmap.Database.open(str(paths.database_path)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
    name_of = {i: n for n, i in ids.items()}
    tried = tried_pairs(paths.database_path)

    def across(a: int, b: int) -> bool:
        return (name_of[a] in inside) != (name_of[b] in inside) and (a, b) not in tried

    # Counted, not listed: a survey split in halves has millions of pairs across.
    untried = len(outside) * len(inside) - sum(1 for a, b in tried
                                                if (name_of[a] in inside) != (name_of[b] in inside))
    if untried <= len(tried):
        found, how = [(min(ids[a], ids[b]), max(ids[a], ids[b])) for a in outside
                      for b in inside], "all pairs across"
    else:
        found = similar_pairs(
            paths.database_path, min(opts.retrieval_images, len(names) - 1),
            tree=user_vocab_tree(opts) if opts.vocab_tree else paths.vocab_tree,
            user_tree=bool(opts.vocab_tree), queries=outside, seed=opts.seed).pairs
        how = f"each outside image's {opts.retrieval_images} most similar, by retrieval"
    pairs = sorted({tuple(sorted((name_of[a], name_of[b]))) for a, b in found if across(a, b)})
    if pairs:
        _match_pairs(paths.database_path, pairs, opts, executor)
    return pairs, how


def _match_pairs(database: Path, pairs: list[tuple[str, str]], opts: ReconstructOptions,
                 executor: Executor | None) -> None:
    """Match and verify the named pairs into ``database``, as the matcher does."""
    with pycolmap.Database.open(str(database)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
    match_database(database, opts, executor, pairs=[(ids[a], ids[b]) for a, b in pairs])


def _pool_features(database: Path, names: list[str], where: list[str],
                   opts: ReconstructOptions, executor: Executor | None,
                   second_features: SecondFeatures) -> Callable[[], None]:
    """Append the second variant's new keypoints to the ``where`` images, match their pairs
    within ``opts.repair_window`` again; returns the function that undoes both exactly."""
    pairs = sorted(_window_pairs(capture_order(names), where, opts.repair_window))
    with pycolmap.Database.open(str(database)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        old_features = {n: (db.read_keypoints(ids[n]),
                            np.asarray(db.read_descriptors(ids[n]).data)) for n in where}
        old_pairs = {}
        for a, b in pairs:
            if db.exists_matches(ids[a], ids[b]):
                old_pairs[(a, b)] = (db.read_matches(ids[a], ids[b]),
                                     db.read_two_view_geometry(ids[a], ids[b])
                                     if db.exists_two_view_geometry(ids[a], ids[b]) else None)
    pooled = {}
    for n in where:
        keypoints, descriptors = old_features[n]
        extra_kp, extra_desc = second_features(n)
        if len(keypoints) and len(extra_kp):
            distance, _ = cKDTree(keypoints[:, :2]).query(extra_kp[:, :2])
            new = distance > POOL_RADIUS
        else:
            new = np.ones(len(extra_kp), bool)
        pooled[n] = (np.vstack([keypoints, extra_kp[new]]).astype(np.float32),
                     np.vstack([descriptors, extra_desc[new]]).astype(np.uint8))
        log.info("pooled %s: %d + %d keypoints", n, len(keypoints), int(new.sum()))
    _write_features(database, ids, pooled)
    _delete_pairs(database, pairs)
    _match_pairs(database, pairs, opts, executor)

    def undo() -> None:
        _delete_pairs(database, pairs)
        _write_features(database, ids, old_features)
        with pycolmap.Database.open(str(database)) as db:
            for (a, b), (matches, geometry) in old_pairs.items():
                db.write_matches(ids[a], ids[b], matches)
                if geometry is not None:
                    db.write_two_view_geometry(ids[a], ids[b], geometry)

    return undo


def _write_features(database: Path, ids: dict[str, int],
                    features: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """Replace images' keypoints and descriptors (pycolmap can update keypoints only, so the
    descriptors row is rewritten in COLMAP's own layout: rows, 128 columns, uint8 blob)."""
    with pycolmap.Database.open(str(database)) as db:
        for name, (keypoints, _) in features.items():
            db.update_keypoints(ids[name], np.ascontiguousarray(keypoints, np.float32))
    con = sqlite3.connect(str(database))
    try:
        with con:
            for name, (_, descriptors) in features.items():
                d = np.ascontiguousarray(descriptors, np.uint8)
                con.execute("UPDATE descriptors SET rows = ?, cols = ?, data = ? "
                            "WHERE image_id = ?", (len(d), 128, d.tobytes(), ids[name]))
    finally:
        con.close()


def _delete_pairs(database: Path, pairs: list[tuple[str, str]]) -> None:
    """Roll back a ``window`` repair: the matches and geometries it added."""
    with pycolmap.Database.open(str(database)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        for a, b in pairs:
            if db.exists_matches(ids[a], ids[b]):
                db.delete_matches(ids[a], ids[b])
            if db.exists_two_view_geometry(ids[a], ids[b]):
                db.delete_two_view_geometry(ids[a], ids[b])
