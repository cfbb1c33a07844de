"""SIFT features and matches as COLMAP computes them, in memory.

Extraction is pycolmap's own SIFT (the extractor the reconstruction uses); matching follows
COLMAP's CPU matcher (angle between unit descriptors, ratio test, distance gate, cross check) in
NumPy, and geometric verification is pycolmap's ``estimate_two_view_geometry``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .colmap import pycolmap


@dataclass(frozen=True)
class Features:
    """Keypoints ``(N, 2)`` float32 pixel coordinates and unit descriptors ``(N, 128)`` float32."""

    xy: np.ndarray
    descriptors: np.ndarray

    def __len__(self) -> int:
        return len(self.xy)


class SiftExtractor:
    """pycolmap SIFT on ``uint8`` gray arrays, one thread (parallelism comes from processes)."""

    def __init__(self, max_num_features: int = 8192, first_octave: int = -1) -> None:
        opts = pycolmap.FeatureExtractionOptions()
        opts.num_threads = 1
        opts.max_image_size = 100_000  # images are resized by the caller
        opts.sift.max_num_features = int(max_num_features)
        opts.sift.first_octave = int(first_octave)
        self._extractor = pycolmap.FeatureExtractor.create(opts)

    def extract(self, gray: np.ndarray) -> Features:
        """Detect and describe.

        Parameters
        ----------
        gray : ndarray, shape (H, W), dtype uint8

        Returns
        -------
        Features in the pixel coordinates of ``gray`` (COLMAP's convention: centre of the
        top-left pixel at (0.5, 0.5)).
        """
        if gray.dtype != np.uint8 or gray.ndim != 2:
            raise ValueError(f"expected a (H, W) uint8 gray image, got {gray.dtype} {gray.shape}")
        keypoints, descriptors = self._extractor.extract_from_uint8_array(
            np.ascontiguousarray(gray))
        kp = np.asarray(keypoints.data if hasattr(keypoints, "data") else keypoints)
        desc = np.asarray(descriptors.data if hasattr(descriptors, "data") else descriptors)
        xy = _keypoint_xy(keypoints, kp)
        d = desc.reshape(len(xy), -1).astype(np.float32)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        return Features(xy=xy, descriptors=d)


def _keypoint_xy(keypoints, array: np.ndarray) -> np.ndarray:
    if array.ndim == 2 and array.shape[1] >= 2:
        return np.ascontiguousarray(array[:, :2], dtype=np.float32)
    return np.array([[k.x, k.y] for k in keypoints], dtype=np.float32).reshape(-1, 2)


def match(a: Features, b: Features, max_ratio: float = 0.8, max_distance: float = 0.7,
          cross_check: bool = True) -> np.ndarray:
    """Ratio-test matches between two feature sets, as COLMAP's matcher selects them.

    Returns
    -------
    ndarray, shape (M, 2), dtype uint32: index pairs into ``a`` and ``b``.
    """
    if len(a) < 2 or len(b) < 2:
        return np.zeros((0, 2), np.uint32)
    sim = a.descriptors @ b.descriptors.T  # cosine of the angle between unit descriptors
    ab = _one_way(sim, max_ratio, max_distance)
    if cross_check:
        ba = _one_way(sim.T, max_ratio, max_distance)
        keep = (ab >= 0) & (ba[np.maximum(ab, 0)] == np.arange(len(ab)))
    else:
        keep = ab >= 0
    idx = np.flatnonzero(keep)
    return np.stack([idx, ab[idx]], axis=1).astype(np.uint32)


def _one_way(sim: np.ndarray, max_ratio: float, max_distance: float) -> np.ndarray:
    """Best column per row of ``sim``, or -1 where the distance or ratio test fails."""
    rows = np.arange(sim.shape[0])
    best = np.argmax(sim, axis=1)
    first = sim[rows, best]
    sim = sim.copy()
    sim[rows, best] = -np.inf
    second = sim.max(axis=1)
    d1 = np.arccos(np.clip(first, -1.0, 1.0))
    d2 = np.arccos(np.clip(second, -1.0, 1.0))
    ok = (d1 <= max_distance) & (d1 < max_ratio * d2)
    return np.where(ok, best, -1)


def verified_inliers(a: Features, b: Features, matches: np.ndarray,
                     size_a: tuple[int, int], size_b: tuple[int, int]) -> int:
    """How many of ``matches`` survive COLMAP's two-view geometric verification.

    ``size_*`` are ``(width, height)``; cameras are SIMPLE_RADIAL with COLMAP's default focal
    guess (1.2 x the longer side), as the reconstruction would start from without EXIF.
    """
    if len(matches) < 15:  # COLMAP's default min_num_inliers
        return 0
    cams = [pycolmap.Camera.create(0, pycolmap.CameraModelId.SIMPLE_RADIAL,
                                   1.2 * max(w, h), w, h) for w, h in (size_a, size_b)]
    options = pycolmap.TwoViewGeometryOptions()
    geometry = pycolmap.estimate_two_view_geometry(
        cams[0], a.xy.astype(np.float64), cams[1], b.xy.astype(np.float64),
        matches.astype(np.uint32), options)
    return int(len(geometry.inlier_matches))


def resize_long_side(img: np.ndarray, max_size: int) -> np.ndarray:
    """Downscale so the longer side is at most ``max_size`` (area interpolation); never upscale."""
    h, w = img.shape[:2]
    scale = max_size / max(h, w)
    if scale >= 1:
        return img
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA)
