"""Frames that link but hold no baseline, read from a build's database: a camera that only
turned, or the same view again (the geometry: :mod:`cmapsfm.core.turning`). A set whose
pairs with a baseline join too few images for a model has nothing to triangulate from,
however many matches verify; the mapper would fit points at any depth to a panorama and call
it a model.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.colmap import pycolmap
from ..core.turning import Turning, turning_of, usable_homography


def turning(database: Path, names: list[str]) -> Turning | None:
    """How far the verified pairs in ``database`` are explained by the camera turning alone
    (``None`` without a verified pair)."""
    with pycolmap.Database.open(str(database)) as db:
        cameras = {c.camera_id: c for c in db.read_all_cameras()}
        images = {im.image_id: im for im in db.read_all_images()}
        pair_ids, geometries = db.read_two_view_geometries()
    pairs, stack, ka, kb = [], [], [], []
    for pair_id, g in zip(pair_ids, geometries):
        a, b = pycolmap.pair_id_to_image_pair(pair_id)
        if len(g.inlier_matches) == 0 or a not in images or b not in images:
            continue
        pairs.append((images[a].name, images[b].name))
        stack.append(usable_homography(g.H))
        ka.append(_intrinsics(cameras[images[a].camera_id]))
        kb.append(_intrinsics(cameras[images[b].camera_id]))
    if not pairs:
        return None
    return turning_of(names, pairs, np.array(stack), np.array(ka), np.array(kb))


def _intrinsics(camera) -> tuple[float, float, float]:
    """``(focal, cx, cy)``: the camera's (prior or guessed) focal length and principal point."""
    return (float(camera.mean_focal_length()), float(camera.principal_point_x),
            float(camera.principal_point_y))
