"""Merge models the mapper left apart: align each to the largest, then triangulate and adjust.

A smaller model is aligned to the largest by a similarity (``tgt_from_src``):

- through the images both models registered (COLMAP lets models share up to
  ``max_model_overlap`` images), with pycolmap's ``align_reconstructions_via_reprojections``,
  which uses the 3D points those images observe in both;
- otherwise through common points: 3D-3D pairs from a keypoint triangulated in both models
  (in an image both registered, e.g. the one image they share at a break), or from a
  verified inlier match between an image of one model and an image of the other whose
  keypoints are triangulated in both (the cross matches at the break). LO-RANSAC
  (``estimate_sim3d_robust``) fits the similarity; it is accepted only if at least
  :data:`MIN_CORRESPONDENCES` pairs reproject within :data:`MAX_REPROJ_ERROR` px in the
  target model's images, so two unrelated scenes are never forced together.

The aligned images join the target with their poses; then every point is triangulated again
from the database's matches (``triangulate_points``: tracks now cross the seam) and a global
bundle adjustment refines poses and points. Models that cannot be aligned stay apart.
"""

from __future__ import annotations

import logging
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.colmap import pycolmap

log = logging.getLogger(__name__)

#: Fewest common 3D-3D pairs that must agree with an alignment (after reprojection).
MIN_CORRESPONDENCES = 12
#: A 3D-3D pair agrees with an alignment if its aligned point reprojects within this, px.
MAX_REPROJ_ERROR = 4.0
#: LO-RANSAC's 3D threshold, as a share of the median camera-to-point distance.
RANSAC_TOLERANCE = 0.01
#: Fewest shared registered images for an alignment through shared images.
MIN_SHARED_IMAGES = 2


@dataclass
class Alignment:
    tgt_from_src: object  # pycolmap.Sim3d
    via: str              # "shared images" or "common points"
    support: int          # shared images, or common 3D points that agree

    def describe(self, source_size: int) -> str:
        what = "shared images" if self.via == "shared images" else "agreeing common points"
        return f"a {source_size}-image model aligned through {self.support} {what}"


def registered(model) -> set[int]:
    return {i for i, im in model.images.items() if im.has_pose}


def align(target, source, database: Path) -> Alignment | None:
    """The similarity taking ``source`` into ``target``'s frame, or ``None`` if neither way
    finds one (see the module docstring)."""
    shared = registered(target) & registered(source)
    if len(shared) >= MIN_SHARED_IMAGES:
        sim = pycolmap.align_reconstructions_via_reprojections(source, target)
        if sim is not None:
            return Alignment(sim, "shared images", len(shared))
    pairs = common_points(target, source, database)
    if len(pairs) < MIN_CORRESPONDENCES:
        return None
    src = np.array([source.point3D(s).xyz for s, _, _, _ in pairs])
    tgt = np.array([target.point3D(t).xyz for _, t, _, _ in pairs])
    depth = np.median([np.linalg.norm(target.point3D(t).xyz
                                      - target.image(i).projection_center())
                       for _, t, i, _ in pairs])
    ransac = pycolmap.RANSACOptions()
    ransac.max_error = RANSAC_TOLERANCE * float(depth)
    ransac.random_seed = 0
    found = pycolmap.estimate_sim3d_robust(src, tgt, ransac)
    if found is None:
        return None
    sim = found["tgt_from_src"]
    agree = sum(_reprojection_error(target, image_id, point2D_idx, sim * xyz)
                < MAX_REPROJ_ERROR
                for xyz, (_, _, image_id, point2D_idx) in zip(src, pairs))
    if agree < MIN_CORRESPONDENCES:
        return None
    return Alignment(sim, "common points", int(agree))


def common_points(target, source, database: Path) -> list[tuple[int, int, int, int]]:
    """``(source point3D, target point3D, target image, its point2D)`` for each pair of 3D
    points, one in each model, seen by the same keypoint of an image both registered, or by
    the two keypoints of a verified inlier match between a target image and a source image;
    each point pair once."""
    in_target, in_source = registered(target), registered(source)
    out: dict[tuple[int, int], tuple[int, int]] = {}

    def collect(t_image: int, s_image: int, matches) -> None:
        t_points, s_points = target.image(t_image).points2D, source.image(s_image).points2D
        for t_idx, s_idx in matches:
            t, s = t_points[int(t_idx)], s_points[int(s_idx)]
            if t.has_point3D() and s.has_point3D():
                out.setdefault((s.point3D_id, t.point3D_id), (t_image, int(t_idx)))

    for image_id in sorted(in_target & in_source):
        n = len(target.image(image_id).points2D)
        collect(image_id, image_id, zip(range(n), range(n)))
    with pycolmap.Database.open(str(database)) as db:
        pair_ids, counts = db.read_two_view_geometry_num_inliers()
        for pair_id, count in zip(pair_ids, counts):
            a, b = pycolmap.pair_id_to_image_pair(pair_id)
            ab, ba = a in in_target and b in in_source, b in in_target and a in in_source
            if count == 0 or not (ab or ba):
                continue
            matches = db.read_two_view_geometry(a, b).inlier_matches
            if ab:
                collect(a, b, matches)
            if ba:
                collect(b, a, matches[:, ::-1])
    return [(s, t, image, idx) for (s, t), (image, idx) in out.items()]


def _reprojection_error(model, image_id: int, point2D_idx: int, xyz: np.ndarray) -> float:
    image = model.image(image_id)
    in_camera = image.cam_from_world() * xyz
    if in_camera[2] <= 0:
        return float("inf")
    uv = model.camera(image.camera_id).img_from_cam(in_camera)
    return float(np.linalg.norm(np.asarray(uv) - image.points2D[point2D_idx].xy))


def merge_models(models: list, database: Path, images: Path, scratch: Path, threads: int
                 ) -> tuple[list, list[str]]:
    """Merge every model that can be aligned (directly, or through one merged before it) into
    the largest; returns the models (the merged one first, coloured from ``images``, the others
    as they were) and one line per merge. With nothing aligned, the input list itself is
    returned."""
    if len(models) < 2:
        return models, []
    target, rest, notes = models[0], list(models[1:]), []
    while rest:
        aligned = [(m, align(target, m, database)) for m in rest]
        joined = [(m, a) for m, a in aligned if a is not None]
        if not joined:
            break
        union = pycolmap.Reconstruction(target)
        for model, alignment in joined:
            _add_images(union, model, alignment.tgt_from_src)
            notes.append(alignment.describe(model.num_reg_images()))
            log.info("merge: %s", notes[-1])
        target = _triangulate_and_adjust(union, database, images, scratch, threads)
        rest = [m for m, a in aligned if a is None]
    if not notes:
        return models, []
    return [target, *rest], notes


def merge_clusters(models: list, database: Path, images: Path, scratch: Path, threads: int
                   ) -> tuple[list, list[str]]:
    """Join the models of overlapping clusters (one database) into one.

    From the largest, each model is aligned to an already placed one it shares the most
    registered images with (:func:`align`: the same checks as :func:`merge_models`), and the
    similarities are chained into the largest's frame; then every point is triangulated once
    from the database and one global bundle adjustment refines the whole. Returns the models
    (the joined one first, coloured from ``images``; those no placed model aligned with, as
    they were) and one line per join.
    """
    if len(models) < 2:
        return models, []
    models = sorted(models, key=lambda m: (-m.num_reg_images(), -m.num_points3D()))
    names = [{m.image(i).name for i in registered(m)} for m in models]
    placed = {0: pycolmap.Sim3d()}  # model index -> largest_from_model
    order, notes, failed = [], [], set()
    while True:
        candidates = sorted(
            ((len(names[i] & names[j]), i, j) for i in range(len(models)) if i not in placed
             for j in placed if names[i] & names[j] and (i, j) not in failed), reverse=True)
        for shared, i, j in candidates:
            alignment = align(models[j], models[i], database)
            if alignment is None:
                failed.add((i, j))
                continue
            placed[i] = placed[j] * alignment.tgt_from_src
            order.append(i)
            notes.append(alignment.describe(models[i].num_reg_images()))
            log.info("clusters: %s", notes[-1])
            break
        else:
            break
    if not order:
        return models, []
    union = pycolmap.Reconstruction(models[0])
    for i in order:
        _add_images(union, models[i], placed[i])
    joined = _triangulate_and_adjust(union, database, images, scratch, threads)
    return [joined, *(m for k, m in enumerate(models) if k not in placed)], notes


def _add_images(union, model, tgt_from_src) -> None:
    """Add ``model``'s registered images that ``union`` lacks, with their poses mapped into
    ``union``'s frame; their keypoints come without 3D points (triangulated afterwards)."""
    moved = pycolmap.Reconstruction(model)
    moved.transform(tgt_from_src)
    for image_id in sorted(registered(moved) - registered(union)):
        image = moved.image(image_id)
        if union.exists_image(image_id):  # there, but not registered: give it the pose
            frame_id = union.image(image_id).frame_id
            union.frame(frame_id).rig_from_world = moved.frame(image.frame_id).rig_from_world
            union.register_frame(frame_id)
            continue
        if not union.exists_camera(image.camera_id):
            union.add_camera_with_trivial_rig(moved.camera(image.camera_id))
        keypoints = pycolmap.Point2DList([pycolmap.Point2D(p.xy) for p in image.points2D])
        fresh = pycolmap.Image(name=image.name, camera_id=image.camera_id, image_id=image_id,
                               points2D=keypoints)
        union.add_image_with_trivial_frame(fresh, image.cam_from_world())


def _triangulate_and_adjust(union, database: Path, images: Path, scratch: Path,
                            threads: int):
    """Triangulate ``union``'s points afresh from the database (COLMAP's point triangulator
    holds the poses), then a global bundle adjustment of poses, intrinsics and points; the
    points are coloured from ``images`` (the originals), as the mapper's are."""
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = threads
    scratch.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".tmp-merge-", dir=scratch) as tmp:
        merged = pycolmap.triangulate_points(union, database, images, tmp, clear_points=True,
                                             options=options)
    # The adjuster itself, not pycolmap.bundle_adjustment: that one also logs to stderr.
    ba = pycolmap.BundleAdjustmentOptions()
    ba.print_summary = False
    ba.ceres.solver_options.num_threads = threads
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in sorted(registered(merged)):
        config.add_image(image_id)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    pycolmap.create_default_bundle_adjuster(ba, config, merged).solve()
    merged.extract_colors_for_all_images(str(images))
    return merged
