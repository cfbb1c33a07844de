"""The 22 OpenCV colormaps of method.md §2, and their effect on the feature extractor.

SIFT sees gray pixels, so "gray -> colormap -> gray" is a 256-entry tone curve: :func:`tone_curve`
computes it with COLMAP's own RGB-to-gray conversion (:func:`colmap_gray`), and the tournament and
the reconstruction apply maps as these curves.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..core.errors import OptionsError
from .luma import luma_lookup_rgb, luma_rgb

#: The candidate maps, in the paper's order, with their OpenCV codes.
COLORMAPS: dict[str, int] = {
    "autumn": cv2.COLORMAP_AUTUMN, "bone": cv2.COLORMAP_BONE, "jet": cv2.COLORMAP_JET,
    "winter": cv2.COLORMAP_WINTER, "rainbow": cv2.COLORMAP_RAINBOW, "ocean": cv2.COLORMAP_OCEAN,
    "summer": cv2.COLORMAP_SUMMER, "spring": cv2.COLORMAP_SPRING, "cool": cv2.COLORMAP_COOL,
    "hsv": cv2.COLORMAP_HSV, "pink": cv2.COLORMAP_PINK, "hot": cv2.COLORMAP_HOT,
    "parula": cv2.COLORMAP_PARULA, "magma": cv2.COLORMAP_MAGMA, "inferno": cv2.COLORMAP_INFERNO,
    "plasma": cv2.COLORMAP_PLASMA, "viridis": cv2.COLORMAP_VIRIDIS,
    "cividis": cv2.COLORMAP_CIVIDIS, "twilight": cv2.COLORMAP_TWILIGHT,
    "twilight_shifted": cv2.COLORMAP_TWILIGHT_SHIFTED, "turbo": cv2.COLORMAP_TURBO,
    "deepgreen": cv2.COLORMAP_DEEPGREEN,
}

# COLMAP's gray conversion (Rec. 709 luma, float32, rounded half up), measured against
# pycolmap.Bitmap.clone_as_grey on every RGB level; see tests/test_colormaps.py.
_LUMA = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)


def check_name(name: str) -> str:
    """Return ``name`` if it is one of :data:`COLORMAPS`, else raise :class:`OptionsError`."""
    if name not in COLORMAPS:
        raise OptionsError(f"unknown colormap {name!r} (see 'cmapsfm colormap list')")
    return name


def colmap_gray(img: np.ndarray) -> np.ndarray:
    """Gray image as COLMAP's feature extractor computes it from ``img``.

    Parameters
    ----------
    img : ndarray, shape (H, W), (H, W, 3) RGB or (H, W, 4) RGBA, dtype uint8 or uint16
        Alpha is ignored; 16-bit values are scaled to 8 bits.

    Returns
    -------
    ndarray, shape (H, W), dtype uint8
    """
    if img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"expected uint8 or uint16 pixels, got {img.dtype}")
    scale = np.float32(1.0 if img.dtype == np.uint8 else 255.0 / 65535.0)
    if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
        plane = img.reshape(img.shape[:2])
        if img.dtype == np.uint8:
            return plane.copy()
        return np.floor(plane.astype(np.float32) * scale + np.float32(0.5)).astype(np.uint8)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"expected (H, W), (H, W, 3) or (H, W, 4), got shape {img.shape}")
    return luma_rgb(img, _LUMA, scale)


def apply_colormap(gray: np.ndarray, name: str) -> np.ndarray:
    """``C(gray)``: the colormap ``name`` applied to a gray image.

    Parameters
    ----------
    gray : ndarray, shape (H, W), dtype uint8
    name : one of :data:`COLORMAPS`

    Returns
    -------
    ndarray, shape (H, W, 3), dtype uint8, RGB
    """
    check_name(name)
    if gray.dtype != np.uint8 or gray.ndim != 2:
        raise ValueError(f"expected a (H, W) uint8 gray image, got {gray.dtype} {gray.shape}")
    return cv2.cvtColor(cv2.applyColorMap(gray, COLORMAPS[name]), cv2.COLOR_BGR2RGB)


def colour_table(name: str) -> np.ndarray:
    """The map's 256 colours: ``table[v]`` is the RGB colour of gray level ``v``.

    Parameters
    ----------
    name : str
        One of :data:`COLORMAPS` (else :class:`OptionsError`).

    Returns
    -------
    ndarray, shape (256, 3), dtype uint8
    """
    levels = np.arange(256, dtype=np.uint8).reshape(1, 256)
    return apply_colormap(levels, name).reshape(256, 3)


def tone_curve(name: str) -> np.ndarray:
    """The map's effective gray tone curve: ``curve[v] = colmap_gray(C(v))``.

    Parameters
    ----------
    name : str
        One of :data:`COLORMAPS` (else :class:`OptionsError`).

    Returns
    -------
    ndarray, shape (256,), dtype uint8
        ``cv2.LUT(gray, curve)`` equals ``colmap_gray(apply_colormap(gray, name))`` exactly.
    """
    levels = np.arange(256, dtype=np.uint8).reshape(1, 256)
    return colmap_gray(apply_colormap(levels, name)).reshape(256)


def apply_tone_curve(gray: np.ndarray, curve: np.ndarray) -> np.ndarray:
    """A gray image through a tone curve.

    Parameters
    ----------
    gray : ndarray, shape (H, W), dtype uint8
    curve : ndarray, shape (256,), dtype uint8
        ``curve[v]`` replaces gray level ``v`` (:func:`tone_curve`).

    Returns
    -------
    ndarray, shape (H, W), dtype uint8

    Raises
    ------
    ValueError
        Another shape or dtype.
    """
    if gray.dtype != np.uint8 or gray.ndim != 2:
        raise ValueError(f"expected a (H, W) uint8 gray image, got {gray.dtype} {gray.shape}")
    if curve.shape != (256,) or curve.dtype != np.uint8:
        raise ValueError(f"expected a (256,) uint8 curve, got {curve.dtype} {curve.shape}")
    return cv2.LUT(gray, curve)


def colormap_image(img: np.ndarray, name: str) -> np.ndarray:
    """Colour image ``C(colmap_gray(img))``; an alpha channel of ``img`` is kept.

    Parameters
    ----------
    img : ndarray, shape (H, W), (H, W, 3) RGB or (H, W, 4) RGBA, dtype uint8 or uint16

    Returns
    -------
    ndarray, shape (H, W, 3) or (H, W, 4), dtype uint8
    """
    check_name(name)
    if img.ndim == 3 and img.shape[2] in (3, 4) and img.dtype in (np.uint8, np.uint16):
        scale = np.float32(1.0 if img.dtype == np.uint8 else 255.0 / 65535.0)
        out = luma_lookup_rgb(img, _LUMA, scale, colour_table(name))
    else:
        out = apply_colormap(colmap_gray(img), name)
    if img.ndim == 3 and img.shape[2] == 4:
        alpha = img[..., 3] if img.dtype == np.uint8 else (img[..., 3] // 257).astype(np.uint8)
        out = np.dstack([out, alpha])
    return out


def fold_depth(name: str) -> int:
    """How far the map's tone curve turns back, in gray levels (0 for a monotonic curve).

    The smaller of its deepest fall below the running maximum and its highest rise above the
    running minimum: a curve that only rises, or only falls (``cool``), has depth 0.

    Parameters
    ----------
    name : str
        One of :data:`COLORMAPS`.

    Returns
    -------
    int
        0 to 255.
    """
    curve = tone_curve(name).astype(np.int16)
    drop = int((np.maximum.accumulate(curve) - curve).max())
    rise = int((curve - np.minimum.accumulate(curve)).max())
    return min(drop, rise)


#: Fold depths up to this are rounding wiggles of perceptual maps (magma, viridis: 1 level).
FOLD_TOLERANCE = 4


def describe() -> list[dict]:
    """One row per map for ``colormap list``: name, whether it folds, fold depth, gray range."""
    rows = []
    for name in COLORMAPS:
        curve = tone_curve(name)
        depth = fold_depth(name)
        rows.append({"name": name, "folds": depth > FOLD_TOLERANCE, "fold_depth": depth,
                     "gray_min": int(curve.min()), "gray_max": int(curve.max())})
    return rows


