"""The page's photographs, drawn with OpenCV: variants side by side with keypoint counts,
matches across a link, thumbnails, depth maps. Arrays are RGB ``uint8``; JPEG bytes out."""

from __future__ import annotations

import cv2
import numpy as np

from ..core.options import EnhanceOptions
from ..image.colormaps import COLORMAPS, colmap_gray, colormap_image
from ..image.enhance import enhance_image
from ..image.imageio import encode_image
from ..image.sift import extractor, resize_long_side
from ..image.tiles import as_rgb8, label

#: Keypoints on the page's tiles are counted at this long side (the tournament's size).
COUNT_SIZE = 1024


def jpeg(rgb: np.ndarray, quality: int = 85) -> bytes:
    return encode_image(rgb, ".jpg", jpeg_quality=quality)


def fit_width(img: np.ndarray, width: int) -> np.ndarray:
    """``img`` scaled to ``width`` pixels wide (aspect kept)."""
    h, w = img.shape[:2]
    return cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)


def variant_tiles(img: np.ndarray, variant: str,
                  enhance_opts: EnhanceOptions | None = None) -> list[tuple[str, np.ndarray]]:
    """``[(name, tile)]``: the original, enhanced and (for a colormap) ``variant`` of ``img``
    at :data:`COUNT_SIZE` px, the tiles the page labels with their keypoint counts.

    ``img``: (H, W), (H, W, 3) or (H, W, 4), uint8 or uint16. Tiles: (h, w, 3) uint8 RGB.
    """
    small = resize_long_side(img, COUNT_SIZE)
    enhanced = as_rgb8(enhance_image(small, enhance_opts))
    tiles = [("original", as_rgb8(small)), ("enhanced", enhanced)]
    if variant in COLORMAPS:
        tiles.append((variant, colormap_image(enhanced, variant)))
    return tiles


def keypoint_count(rgb: np.ndarray) -> int:
    """pycolmap SIFT keypoints (first octave 0) of one (H, W, 3) uint8 RGB tile."""
    return len(extractor(first_octave=0).extract(colmap_gray(rgb)))


def labelled_strip(tiles: list[tuple[str, np.ndarray]], counts: list[int], variant: str, *,
                   width: int = 380, note: str = "used") -> np.ndarray:
    """``tiles`` side by side, each ``width`` wide and labelled with its keypoint count
    (``note`` on ``variant``'s): (h, k * width, 3) uint8 RGB."""
    drawn = []
    for (name, rgb), count in zip(tiles, counts, strict=True):
        tile = fit_width(rgb, width)
        label(tile, f"{name}{f' ({note})' if name == variant else ''}: {count:,} keypoints")
        drawn.append(tile)
    return np.hstack(drawn)


def matches_picture(a: np.ndarray, b: np.ndarray, xy_a: np.ndarray, xy_b: np.ndarray, *,
                    height: int = 380, max_lines: int = 400, title: str = "") -> np.ndarray:
    """Two images side by side with lines between matched points.

    Parameters
    ----------
    a, b : ndarray, shape (H, W, 3), dtype uint8, RGB (any sizes)
    xy_a, xy_b : ndarray, shape (N, 2), float; matched points in ``a``'s and ``b``'s pixels
    max_lines : at most this many lines are drawn (spread evenly), all N are counted
    """
    xy_a, xy_b = np.asarray(xy_a, float).reshape(-1, 2), np.asarray(xy_b, float).reshape(-1, 2)
    if len(xy_a) != len(xy_b):
        raise ValueError(f"{len(xy_a)} points in a but {len(xy_b)} in b")
    sa, sb = height / a.shape[0], height / b.shape[0]
    ra = cv2.resize(as_rgb8(a), (max(1, round(a.shape[1] * sa)), height),
                    interpolation=cv2.INTER_AREA)
    rb = cv2.resize(as_rgb8(b), (max(1, round(b.shape[1] * sb)), height),
                    interpolation=cv2.INTER_AREA)
    canvas = np.hstack([ra, rb])
    step = max(1, len(xy_a) // max_lines)
    hues = np.linspace(0, 179, max(1, len(xy_a[::step])), endpoint=False).astype(np.uint8)
    colours = cv2.cvtColor(np.dstack([hues, np.full_like(hues, 220), np.full_like(hues, 255)])
                           .reshape(-1, 1, 3), cv2.COLOR_HSV2RGB).reshape(-1, 3)
    for (pa, pb), colour in zip(zip(xy_a[::step], xy_b[::step]), colours):
        p = (int(pa[0] * sa), int(pa[1] * sa))
        q = (int(pb[0] * sb) + ra.shape[1], int(pb[1] * sb))
        cv2.line(canvas, p, q, tuple(int(c) for c in colour), 1, cv2.LINE_AA)
        cv2.circle(canvas, p, 2, tuple(int(c) for c in colour), -1, cv2.LINE_AA)
        cv2.circle(canvas, q, 2, tuple(int(c) for c in colour), -1, cv2.LINE_AA)
    label(canvas, title or f"{len(xy_a):,} verified matches", scale=0.55)
    return canvas


def depth_picture(depth: np.ndarray, width: int = 300) -> np.ndarray:
    """A depth map in false colour (near: warm, far: cool, no depth: black).

    Parameters
    ----------
    depth : ndarray, shape (H, W), float; 0 or less where there is no depth
    """
    depth = np.asarray(depth, np.float32)
    if depth.ndim != 2:
        raise ValueError(f"expected a (H, W) depth map, got {depth.shape}")
    valid = depth > 0
    out = np.zeros((*depth.shape, 3), np.uint8)
    if valid.any():
        lo, hi = np.percentile(depth[valid], [2, 98])
        scaled = np.clip((depth - lo) / max(hi - lo, 1e-9), 0, 1)
        gray = (255 * (1 - scaled)).astype(np.uint8)
        out = cv2.cvtColor(cv2.applyColorMap(gray, cv2.COLORMAP_TURBO), cv2.COLOR_BGR2RGB)
        out[~valid] = 0
    return fit_width(out, width)
