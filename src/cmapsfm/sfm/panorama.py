"""Frames that link but hold no baseline: a camera that only turned, or the same view again.

COLMAP stores a homography ``H`` for every verified pair. For a camera that only turns (or
does not move) between two frames, ``H = K_b R K_a⁻¹``: with the right focal lengths,
``K_b⁻¹ H K_a`` scaled to determinant 1 is a rotation (Hartley's self-calibration of a
rotating camera). Moving the camera adds ``t nᵀ / d`` to it, as much as the move is against
the depth: a survey's pairs stay far from rotations for every focal length, and so do a
video's pairs a second apart. A set whose pairs with a baseline join too few images for a
model has nothing to triangulate from, however many matches verify; the mapper would fit
points at any depth to a panorama and call it a model.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.colmap import pycolmap
from ..core.graph import component_sizes

#: ``|M Mᵀ - I|`` (Frobenius) below which ``M = K_b⁻¹ H K_a / det^(1/3)`` is a rotation: the
#: homographies of a turning camera fitted to real matches come within 0.005 (median), a
#: survey's pairs 0.9 and more.
ROTATION_RESIDUAL = 0.05
#: The factors of the cameras' own focal lengths tried (one factor for every camera).
FOCAL_FACTORS = np.geomspace(0.25, 4.0, 81)


@dataclass(frozen=True)
class Turning:
    """The pairs a turning camera explains: ``rotations`` of ``pairs``, at a focal length of
    ``focal`` pixels (the median camera's); ``largest``: images the other pairs join."""

    pairs: int
    rotations: int
    focal: float
    largest: int
    still: bool  # the rotations hold at every focal length tried: the views do not move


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
        H = np.asarray(g.H, float)
        if len(g.inlier_matches) == 0 or a not in images or b not in images:
            continue
        pairs.append((images[a].name, images[b].name))
        stack.append(H if np.isfinite(H).all() and abs(np.linalg.det(H)) > 1e-12 else
                     np.full((3, 3), np.nan))
        ka.append(_intrinsics(cameras[images[a].camera_id]))
        kb.append(_intrinsics(cameras[images[b].camera_id]))
    if not pairs:
        return None
    H, ka, kb = np.array(stack), np.array(ka), np.array(kb)
    residuals = [rotation_residuals(H, ka, kb, f) for f in FOCAL_FACTORS]
    best = int(np.argmin([np.median(r) for r in residuals]))
    moved = [p for p, r in zip(pairs, residuals[best]) if not r < ROTATION_RESIDUAL]
    still = bool(np.median(residuals[0]) < ROTATION_RESIDUAL and
                 np.median(residuals[-1]) < ROTATION_RESIDUAL)
    return Turning(len(pairs), len(pairs) - len(moved),
                   float(np.median(ka[:, 0]) * FOCAL_FACTORS[best]),
                   max(component_sizes(names, moved), default=1), still)


def rotation_residuals(H: np.ndarray, ka: np.ndarray, kb: np.ndarray, factor: float
                       ) -> np.ndarray:
    """``|M Mᵀ - I|`` of each pair's ``M = K_b⁻¹ H K_a`` at determinant 1, ``H`` ``(N, 3, 3)``
    and each side's ``(f, cx, cy)`` ``(N, 3)``, the focal lengths times ``factor``; NaN
    homographies give infinity."""
    def k(p: np.ndarray) -> np.ndarray:
        out = np.zeros((len(p), 3, 3))
        out[:, 0, 0] = out[:, 1, 1] = p[:, 0] * factor
        out[:, 0, 2], out[:, 1, 2], out[:, 2, 2] = p[:, 1], p[:, 2], 1.0
        return out

    M = np.linalg.inv(k(kb)) @ H @ k(ka)
    with np.errstate(invalid="ignore"):
        M = M / np.cbrt(np.linalg.det(M))[:, None, None]
        residual = np.linalg.norm(M @ np.transpose(M, (0, 2, 1)) - np.eye(3), axis=(1, 2))
    return np.where(np.isfinite(residual), residual, np.inf)


def _intrinsics(camera) -> tuple[float, float, float]:
    """``(focal, cx, cy)``: the camera's (prior or guessed) focal length and principal point."""
    return (float(camera.mean_focal_length()), float(camera.principal_point_x),
            float(camera.principal_point_y))
