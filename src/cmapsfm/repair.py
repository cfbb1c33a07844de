"""Mend a reconstruction that split or left images out, and keep a repair only if it is sound.

Repairs, in the order ``auto`` tries them (each alone by name), until one model holds every
image:

- ``window``: match every pair within ``repair_window`` images of each break (and of each
  unregistered image) that the matcher did not try (sequential, spatial and vocabulary-tree
  matching skip most pairs), then map again.
- ``relaxed``: map again with lower registration thresholds (:data:`cmapsfm.mapping.RELAXED`):
  a weak link of 20-30 inliers, below COLMAP's 30, can then hold. pycolmap applies them to
  every image, so the guard rails below decide.

Guard rails: a repair is kept only if the largest model gains images, or there are fewer
models without the largest losing any; the mean reprojection error rises by at most
``MAX_REPROJ_RISE`` px; and the cameras of every old model keep their layout: after a
similarity alignment on the images it shares with the new largest model, none moves by more
than ``MAX_POSE_SHIFT`` of that old model's extent. (A join through one bad pose can keep one
side perfect and shrink the other to a dot; this rail catches it.)
Otherwise it is rolled back (the matches a ``window`` repair added are deleted) and the report
says why. Every attempt is recorded with its numbers before and after.
"""

from __future__ import annotations

import logging
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .colmap import pycolmap
from .mapping import run_mapper
from .options import ReconstructOptions
from .viewgraph import capture_breaks, capture_order, model_of
from .workspace import ModelPaths

log = logging.getLogger(__name__)

#: Largest rise of the mean reprojection error a repair may cause, pixels.
MAX_REPROJ_RISE = 0.5
#: Largest camera-centre shift of already registered images, as a fraction of the model extent.
MAX_POSE_SHIFT = 0.02


@dataclass
class Attempt:
    method: str
    where: list[str]
    before: dict
    after: dict
    kept: bool
    why: str
    seconds: float

    def to_dict(self) -> dict:
        return asdict(self)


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


def repair(paths: ModelPaths, source: Path, names: list[str], models: list,
           opts: ReconstructOptions, threads: int, matching) -> tuple[list, list[Attempt]]:
    """Try the repairs ``opts.repair`` names; returns the models to keep and the attempts.

    ``matching`` is ``(matching_options, verification_options)`` for the ``window`` repair.
    """
    methods = ["window", "relaxed"] if opts.repair == "auto" else [opts.repair]
    attempts: list[Attempt] = []
    for method in methods:
        if is_whole(models, names):
            break
        start = time.perf_counter()
        where = break_images(models, names)
        before = state_of(models, names)
        added: list[tuple[str, str]] = []
        if method == "window":
            added = _match_window(paths.database_path, names, where, opts.repair_window,
                                  matching)
            if not added:
                attempts.append(Attempt(method, where, before, before, False,
                                        "every pair within the window was already matched",
                                        round(time.perf_counter() - start, 3)))
                continue
            candidate = run_mapper(paths, source, opts, threads, len(names))
        elif opts.mapper != "incremental":
            attempts.append(Attempt(method, where, before, before, False,
                                    "relaxed registration needs the incremental mapper",
                                    round(time.perf_counter() - start, 3)))
            continue
        else:
            candidate = run_mapper(paths, source, opts, threads, len(names), relaxed=True)
        after = state_of(candidate, names)
        kept, why = judge(models, candidate, before, after)
        if not kept and added:
            _delete_pairs(paths.database_path, added)
        attempts.append(Attempt(method, where, before, after, kept, why,
                                round(time.perf_counter() - start, 3)))
        log.info("repair %s: %s -> %s: %s", method, before["models"], after["models"], why)
        if kept:
            models = candidate
    return models, attempts


def judge(old: list, new: list, before: dict, after: dict) -> tuple[bool, str]:
    """Whether to keep ``new`` over ``old`` (the guard rails of the module docstring)."""
    gained = after["main_registered"] > before["main_registered"]
    fewer = (len(after["models"]) < len(before["models"])
             and after["main_registered"] >= before["main_registered"])
    if not (gained or fewer):
        return False, (f"no gain: largest model {before['main_registered']} -> "
                       f"{after['main_registered']} images, {len(before['models'])} -> "
                       f"{len(after['models'])} models")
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
    from .groundtruth import similarity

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


def _match_window(database: Path, names: list[str], where: list[str], window: int,
                  matching) -> list[tuple[str, str]]:
    """Match the untried pairs within ``window`` images (capture order) of the break images."""
    order = capture_order(names)
    index = {n: i for i, n in enumerate(order)}
    with pycolmap.Database.open(str(database)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        pairs = set()
        for n in where:
            i = index[n]
            for j in range(max(0, i - window), min(len(order), i + window + 1)):
                a, b = sorted((order[i], order[j]))
                if a != b and not db.exists_matches(ids[a], ids[b]):
                    pairs.add((a, b))
    if not pairs:
        return []
    pairs_sorted = sorted(pairs)
    with tempfile.NamedTemporaryFile("w", suffix=".txt", delete=False) as f:
        f.write("".join(f"{a} {b}\n" for a, b in pairs_sorted))
        pairs_file = f.name
    try:
        pairing = pycolmap.ImportedPairingOptions()
        pairing.match_list_path = pairs_file
        matching_options, verification_options = matching
        pycolmap.match_image_pairs(database, matching_options=matching_options,
                                   pairing_options=pairing,
                                   verification_options=verification_options,
                                   device=pycolmap.Device.cpu)
    finally:
        Path(pairs_file).unlink(missing_ok=True)
    return pairs_sorted


def _delete_pairs(database: Path, pairs: list[tuple[str, str]]) -> None:
    """Roll back a ``window`` repair: the matches and geometries it added."""
    with pycolmap.Database.open(str(database)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        for a, b in pairs:
            if db.exists_matches(ids[a], ids[b]):
                db.delete_matches(ids[a], ids[b])
            if db.exists_two_view_geometry(ids[a], ids[b]):
                db.delete_two_view_geometry(ids[a], ids[b])
