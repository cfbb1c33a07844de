"""Pairs of views that hold no baseline: a camera that only turned, or the same view again.

For a camera that only turns (or does not move) between two frames, a pair's homography is
``H = K_b R K_a⁻¹``: with the right focal lengths, ``K_b⁻¹ H K_a`` scaled to determinant 1 is
a rotation (Hartley's self-calibration of a rotating camera). Moving the camera adds
``t nᵀ / d`` to it, as much as the move is against the depth: a survey's pairs stay far from
rotations for every focal length, and so do a video's pairs a second apart. Pure geometry,
shared by the build's check on its database (:mod:`cmapsfm.sfm.panorama`) and the race's
early one on its own pairs (:mod:`cmapsfm.select.depth`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .graph import component_sizes

#: ``|M Mᵀ - I|`` (Frobenius) below which ``M = K_b⁻¹ H K_a / det^(1/3)`` is a rotation: the
#: homographies of a turning camera fitted to real matches come within 0.005 (median), a
#: survey's pairs 0.9 and more.
ROTATION_RESIDUAL = 0.05
#: The factors of the cameras' own focal lengths tried (one factor for every camera).
FOCAL_FACTORS = np.geomspace(0.25, 4.0, 81)
#: Least share of the verified pairs that are rotations for a set to be called a panorama:
#: an image that only turned from one of a survey's is registered through the survey's points.
TURNING_SHARE = 0.9


@dataclass(frozen=True)
class Turning:
    """The pairs a turning camera explains: ``rotations`` of ``pairs``, at a focal length of
    ``focal`` pixels (the median camera's); ``largest``: images the other pairs join."""

    pairs: int
    rotations: int
    focal: float
    largest: int
    still: bool  # the rotations hold at every focal length tried: the views do not move


def turning_of(names: Sequence[str], pairs: Sequence[tuple[str, str]], H: np.ndarray,
               ka: np.ndarray, kb: np.ndarray) -> Turning | None:
    """How far the verified ``pairs`` of ``names`` are explained by the camera turning alone.

    Parameters
    ----------
    names : the images.
    pairs : the verified pairs, by name.
    H : (N, 3, 3) float, each pair's homography from its first image to its second (NaN:
        none was fitted).
    ka, kb : (N, 3) float, each side's ``(focal, cx, cy)`` in pixels.

    Returns
    -------
    Turning, or ``None`` without a pair. One focal factor (of :data:`FOCAL_FACTORS`) is
    searched for every camera: the one whose median pair is nearest a rotation.
    """
    if len(pairs) == 0:
        return None
    H, ka, kb = (np.asarray(a, float) for a in (H, ka, kb))
    if H.shape != (len(pairs), 3, 3) or ka.shape != (len(pairs), 3) or kb.shape != ka.shape:
        raise ValueError("need one (3, 3) homography and two (focal, cx, cy) per pair")
    residuals = [rotation_residuals(H, ka, kb, f) for f in FOCAL_FACTORS]
    best = int(np.argmin([np.median(r) for r in residuals]))
    moved = [p for p, r in zip(pairs, residuals[best]) if not r < ROTATION_RESIDUAL]
    still = bool(np.median(residuals[0]) < ROTATION_RESIDUAL and
                 np.median(residuals[-1]) < ROTATION_RESIDUAL)
    return Turning(len(pairs), len(pairs) - len(moved),
                   float(np.median(ka[:, 0]) * FOCAL_FACTORS[best]),
                   max(component_sizes(list(names), moved), default=1), still)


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


def usable_homography(H) -> np.ndarray:
    """``H`` as a (3, 3) float array, or NaNs where it is missing, not finite or singular."""
    H = np.asarray(H, float)
    if H.shape == (3, 3) and np.isfinite(H).all() and abs(np.linalg.det(H)) > 1e-12:
        return H
    return np.full((3, 3), np.nan)
