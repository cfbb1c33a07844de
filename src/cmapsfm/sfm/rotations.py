"""Do a model's cameras agree with the image pairs they were solved from?

The global mapper (GLOMAP) solves every rotation at once by averaging the pairs' relative
rotations. Where those are weak it can return a model that holds every image and passes the
repair rails that compare it with the model it replaces, with cameras tens of degrees wrong.
Such a model no longer agrees with its own evidence: for each registered image, the relative
rotations the model implies to its verified neighbours differ from the ones each pair's inlier
matches give on their own. The thresholds below, and what they give on correct and wrong
models of real sets, are in ``docs/performance.md`` (the rotation rail).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..core.colmap import pycolmap

#: Pairs with fewer verified inliers are not used: COLMAP's own floor for a two-view geometry.
MIN_PAIR_INLIERS = 15
#: An image disagrees when the median angle over its pairs exceeds this (degrees).
MAX_DISAGREEMENT_DEG = 10.0
#: A model is not trusted when more than this share of its checked images disagree.
MAX_DISAGREEING_SHARE = 0.1


def rotation_disagreement(database: Path, model) -> dict[str, float]:
    """Per registered image of ``model`` with at least one checked pair: the median angle
    (degrees) between the model's relative rotation to each verified neighbour and the one an
    essential matrix fitted to that pair's inlier matches alone gives, in the model's cameras.

    OpenCV's five-point RANSAC (2 px, a fixed seed inside each call) fits the essential
    matrix; the angle is to the nearer of its two rotations (COLMAP's own estimator falls
    into the twisted-pair ambiguity on weak pairs: ``docs/performance.md``).
    """
    posed = {im.image_id: im for im in model.images.values() if im.has_pose}
    angles: dict[str, list[float]] = {}
    with pycolmap.Database.open(str(database)) as db:
        pair_ids, geometries = db.read_two_view_geometries()
        keypoints: dict[int, np.ndarray] = {}
        for pair_id, geometry in zip(pair_ids, geometries):
            a, b = pycolmap.pair_id_to_image_pair(pair_id)
            matches = np.asarray(geometry.inlier_matches).reshape(-1, 2)
            if a not in posed or b not in posed or len(matches) < MIN_PAIR_INLIERS:
                continue
            for i in (a, b):
                if i not in keypoints:
                    keypoints[i] = np.asarray(db.read_keypoints(i))[:, :2].astype(np.float64)
            camera_a, camera_b = (model.cameras[posed[i].camera_id] for i in (a, b))
            rotations = _pair_rotations(camera_a.cam_from_img(keypoints[a][matches[:, 0]]),
                                        camera_b.cam_from_img(keypoints[b][matches[:, 1]]),
                                        2.0 / max(camera_a.mean_focal_length(), 1e-9))
            if not rotations:
                continue
            implied = (posed[b].cam_from_world().rotation.matrix()
                       @ posed[a].cam_from_world().rotation.matrix().T)
            angle = min(_angle_deg(implied.T @ r) for r in rotations)
            for i in (a, b):
                angles.setdefault(posed[i].name, []).append(angle)
    return {name: float(np.median(v)) for name, v in angles.items()}


def untrusted(database: Path, model) -> str | None:
    """Why ``model``'s cameras cannot be trusted (more than :data:`MAX_DISAGREEING_SHARE` of
    its checked images disagree with their own pairs), or ``None`` when they agree."""
    medians = rotation_disagreement(database, model)
    off = sorted((n for n, v in medians.items() if v > MAX_DISAGREEMENT_DEG),
                 key=lambda n: -medians[n])
    if medians and len(off) <= MAX_DISAGREEING_SHARE * len(medians):
        return None
    if not medians:
        return "no registered pair holds enough verified inliers to check its rotations"
    worst = ", ".join(f"{n} {medians[n]:.0f} deg" for n in off[:3])
    return (f"{len(off)} of {len(medians)} images' rotations disagree with their own pairs by "
            f"more than {MAX_DISAGREEMENT_DEG:g} deg (median; {worst})")


def _pair_rotations(a: np.ndarray, b: np.ndarray, threshold: float) -> list[np.ndarray]:
    """The two rotations (camera a's frame to b's) of the essential matrix fitted to
    normalised points ``a``, ``b`` (N, 2); none when no essential matrix is found.

    Both are kept: they differ by a half turn about the baseline (the twisted pair), and on a
    weak pair the cheirality test that picks one is unreliable, and an image whose pairs
    disagree on it would average to a quarter turn off."""
    essential, _ = cv2.findEssentialMat(a, b, np.eye(3), cv2.RANSAC, 0.999, threshold)
    if essential is None or essential.shape[0] < 3:
        return []
    first, second, _ = cv2.decomposeEssentialMat(essential[:3])
    return [first, second]


def _angle_deg(rotation: np.ndarray) -> float:
    cos = (float(np.trace(rotation)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
