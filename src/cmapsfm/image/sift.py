"""SIFT features and matches as COLMAP computes them, in memory.

Extraction is pycolmap's own SIFT (the extractor the reconstruction uses); matching follows
COLMAP's CPU matcher (angle between unit descriptors, ratio test, distance gate, cross check) in
NumPy, and geometric verification is pycolmap's ``estimate_two_view_geometry``.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from ..core.colmap import pycolmap


@dataclass(frozen=True)
class Features:
    """SIFT features of one image, in COLMAP's own layout.

    ``keypoints``: ``(N, 6)`` float32 rows ``x, y, a11, a12, a21, a22`` (affine shape), pixel
    coordinates with the centre of the top-left pixel at (0.5, 0.5). ``descriptors``: ``(N, 128)``
    uint8, as COLMAP stores them (4x smaller than floats, which matters for the caches).
    """

    keypoints: np.ndarray
    descriptors: np.ndarray

    def __len__(self) -> int:
        return len(self.keypoints)

    @property
    def xy(self) -> np.ndarray:
        """``(N, 2)`` float64 keypoint positions."""
        return self.keypoints[:, :2].astype(np.float64)

    def unit_descriptors(self) -> np.ndarray:
        """``(N, 128)`` float32 descriptors scaled to unit length (for angles by dot product)."""
        d = self.descriptors.astype(np.float32)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), np.float32(1e-12))
        return d


class SiftExtractor:
    """pycolmap SIFT on ``uint8`` gray arrays, one thread (parallelism comes from processes).

    ``first_octave=-1`` (COLMAP's default) doubles the image first and finds ~4x the keypoints
    at ~4x the cost; ``0`` starts at the image's own resolution.
    """

    def __init__(self, max_num_features: int = 8192, first_octave: int = -1,
                 peak_threshold: float = 0.02 / 3, dsp: bool = False,
                 affine_shape: bool = False) -> None:
        opts = pycolmap.FeatureExtractionOptions()
        opts.num_threads = 1
        opts.max_image_size = 1 << 20  # callers resize, so keypoints are rescaled as COLMAP does
        opts.sift.max_num_features = int(max_num_features)
        opts.sift.first_octave = int(first_octave)
        opts.sift.peak_threshold = float(peak_threshold)
        opts.sift.domain_size_pooling = bool(dsp)
        opts.sift.estimate_affine_shape = bool(affine_shape)
        self._extractor = pycolmap.FeatureExtractor.create(opts)

    def extract(self, gray: np.ndarray, scale: tuple[float, float] | None = None) -> Features:
        """Detect and describe.

        Parameters
        ----------
        gray : ndarray, shape (H, W), dtype uint8
        scale : ``(sx, sy)`` to map the keypoints (positions and affine shapes) back to a
            larger original, as COLMAP does when it extracts from a downscaled image.

        Returns
        -------
        Features in the pixel coordinates of ``gray`` (times ``scale``).
        """
        if gray.dtype != np.uint8 or gray.ndim != 2:
            raise ValueError(f"expected a (H, W) uint8 gray image, got {gray.dtype} {gray.shape}")
        keypoints, descriptors = self._extractor.extract_from_uint8_array(
            np.ascontiguousarray(gray))
        if scale is not None:
            for k in keypoints:
                k.rescale(*scale)
        kp = np.array([(k.x, k.y, k.a11, k.a12, k.a21, k.a22) for k in keypoints],
                      dtype=np.float32).reshape(-1, 6)
        desc = np.ascontiguousarray(np.asarray(descriptors.data), dtype=np.uint8)
        return Features(keypoints=kp, descriptors=desc.reshape(len(kp), 128))


_EXTRACTORS = threading.local()


def extractor(max_num_features: int = 8192, first_octave: int = -1,
              peak_threshold: float = 0.02 / 3, dsp: bool = False,
              affine_shape: bool = False) -> SiftExtractor:
    """This thread's extractor with these settings, made once (pycolmap's are not shared
    between threads, and making one costs more than extracting a small image)."""
    cache = _EXTRACTORS.__dict__
    key = (int(max_num_features), int(first_octave), float(peak_threshold), bool(dsp),
           bool(affine_shape))
    if key not in cache:
        cache[key] = SiftExtractor(*key)
    return cache[key]


def extract_dense_enough(gray: np.ndarray, *, max_num_features: int, first_octave: int,
                         min_features: int, peak_threshold: float, min_peak_threshold: float,
                         dsp: bool = False, affine_shape: bool = False,
                         scale: tuple[float, float] | None = None) -> tuple[Features, float]:
    """SIFT of ``gray``, detected again with half the peak threshold while it finds fewer than
    ``min_features`` keypoints, down to ``min_peak_threshold``; returns the features and the
    threshold they were found with. An image that has enough at the first try costs nothing
    extra.

    Parameters
    ----------
    gray : ndarray, shape (H, W), dtype uint8
    """
    threshold = peak_threshold
    while True:
        features = extractor(max_num_features, first_octave, threshold, dsp,
                             affine_shape).extract(gray, scale)
        if len(features) >= min_features or threshold <= min_peak_threshold:
            return features, threshold
        threshold = max(threshold / 2, min_peak_threshold)


def match(a: Features, b: Features, max_ratio: float = 0.8, max_distance: float = 0.7,
          cross_check: bool = True) -> np.ndarray:
    """Ratio-test matches between two feature sets, as COLMAP's matcher selects them.

    A match is the nearest descriptor by angle, kept when that angle is at most ``max_distance``
    radians and less than ``max_ratio`` times the second-nearest; with ``cross_check`` only
    mutual nearest neighbours (each passing the tests in its direction) are kept.

    Returns
    -------
    ndarray, shape (M, 2), dtype uint32: index pairs into ``a`` and ``b``.
    """
    if len(a) < 2 or len(b) < 2:
        return np.zeros((0, 2), np.uint32)
    sim = a.unit_descriptors() @ b.unit_descriptors().T  # cosines of descriptor angles
    row_best, row_first, row_second, col_best, col_first, col_second = best_two(sim)
    ab = _passing(row_best, row_first, row_second, max_ratio, max_distance)
    if cross_check:
        ba = _passing(col_best, col_first, col_second, max_ratio, max_distance)
        keep = (ab >= 0) & (ba[np.maximum(ab, 0)] == np.arange(len(ab)))
    else:
        keep = ab >= 0
    idx = np.flatnonzero(keep)
    return np.stack([idx, ab[idx]], axis=1).astype(np.uint32)


def _passing(best: np.ndarray, first: np.ndarray, second: np.ndarray, max_ratio: float,
             max_distance: float) -> np.ndarray:
    """``best`` where the distance and ratio tests pass, else -1."""
    d1 = np.arccos(np.clip(first, -1.0, 1.0))
    d2 = np.arccos(np.clip(second, -1.0, 1.0))
    return np.where((d1 <= max_distance) & (d1 < max_ratio * d2), best, -1)


def verified_inliers(a: Features, b: Features, matches: np.ndarray,
                     size_a: tuple[int, int], size_b: tuple[int, int]) -> int:
    """How many of ``matches`` survive COLMAP's two-view geometric verification
    (:func:`verified_matches`)."""
    return len(verified_matches(a, b, matches, size_a, size_b))


def verified_matches(a: Features, b: Features, matches: np.ndarray,
                     size_a: tuple[int, int], size_b: tuple[int, int]) -> np.ndarray:
    """The ``matches`` (M, 2) that survive COLMAP's two-view geometric verification.

    ``size_*`` are ``(width, height)``; cameras are SIMPLE_RADIAL with COLMAP's default focal
    guess (1.2 x the longer side), as the reconstruction would start from without EXIF.
    """
    return verified_geometry(a, b, matches, size_a, size_b)[0]


def verified_geometry(a: Features, b: Features, matches: np.ndarray,
                      size_a: tuple[int, int], size_b: tuple[int, int]
                      ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`verified_matches` and the homography (3, 3) COLMAP fitted from ``a``'s pixels to
    ``b``'s (NaNs when fewer than 15 matches verify)."""
    none = np.zeros((0, 2), np.uint32), np.full((3, 3), np.nan)
    if len(matches) < 15:  # COLMAP's default min_num_inliers
        return none
    cams = [pycolmap.Camera.create_from_model_id(0, pycolmap.CameraModelId.SIMPLE_RADIAL,
                                   guessed_focal(w, h), w, h) for w, h in (size_a, size_b)]
    options = pycolmap.TwoViewGeometryOptions()
    options.ransac.random_seed = 0  # COLMAP's default (-1) seeds from the clock: not repeatable
    geometry = pycolmap.estimate_two_view_geometry(
        cams[0], a.xy, cams[1], b.xy,
        matches.astype(np.uint32), options)
    inliers = np.asarray(geometry.inlier_matches, np.uint32).reshape(-1, 2)
    if len(inliers) == 0:
        return none
    return inliers, np.asarray(geometry.H, float)


def guessed_focal(width: int, height: int) -> float:
    """COLMAP's focal length guess without EXIF: 1.2 x the longer side, in pixels."""
    return 1.2 * max(width, height)


def resize_long_side(img: np.ndarray, max_size: int) -> np.ndarray:
    """Downscale so the longer side is at most ``max_size`` (area interpolation); never upscale."""
    h, w = img.shape[:2]
    scale = max_size / max(h, w)
    if scale >= 1:
        return img
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA)


# The mutual-best search of the matcher, compiled: one pass over the similarity matrix.
@njit(cache=True, nogil=True)
def best_two(sim: np.ndarray):
    """Best and second-best entry of every row and every column of ``sim``, in one pass.

    Parameters
    ----------
    sim : ndarray, shape (N, M), dtype float32, N, M >= 2 (cosines of descriptor angles)

    Returns
    -------
    row_best : int64 (N,)  column of each row's largest entry (the first on ties)
    row_first, row_second : float32 (N,)  the largest and second-largest entries of each row
    col_best : int64 (M,)  row of each column's largest entry (the first on ties)
    col_first, col_second : float32 (M,)
    """
    n, m = sim.shape
    row_best = np.empty(n, np.int64)
    row_first = np.empty(n, np.float32)
    row_second = np.empty(n, np.float32)
    col_best = np.zeros(m, np.int64)
    col_first = np.full(m, -np.inf, np.float32)
    col_second = np.full(m, -np.inf, np.float32)
    for i in range(n):
        best = -1
        first = np.float32(-np.inf)
        second = np.float32(-np.inf)
        for j in range(m):
            v = sim[i, j]
            if v > first:
                second = first
                first = v
                best = j
            elif v > second:
                second = v
            if v > col_first[j]:
                col_second[j] = col_first[j]
                col_first[j] = v
                col_best[j] = i
            elif v > col_second[j]:
                col_second[j] = v
        row_best[i] = best
        row_first[i] = first
        row_second[i] = second
    return row_best, row_first, row_second, col_best, col_first, col_second
