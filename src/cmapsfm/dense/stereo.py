"""Multi-view stereo on the CPU: a plane sweep with windowed NCC, per reference image.

Pure functions on arrays. Camera conventions are COLMAP's dense ones: ``K`` maps a camera-frame
point to the pixel grid whose integer coordinates are pixel centres (COLMAP's MVS and fusion
cast rays through integer pixel coordinates), so a depth map's pixel ``(row r, col c)`` holds
the z-depth of the ray ``K^-1 (c, r, 1)``. Relative poses map reference-camera coordinates to
the source camera: ``X_s = R X_r + t``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..core import atomic
from .ncc import sweep_update, windowed_ncc


@dataclass(frozen=True)
class SourceView:
    """A source image (gray float32 in [0, 1]) with its intrinsics and pose relative to the
    reference."""

    image: np.ndarray
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray


_OUTSIDE = -1000.0


def inverse_depth_planes(near: float, far: float, count: int) -> np.ndarray:
    """``count`` depths from ``near`` to ``far``, uniform in inverse depth (finer up close)."""
    if not 0 < near < far:
        raise ValueError(f"need 0 < near < far, got {near}, {far}")
    if count < 3:
        raise ValueError(f"need at least 3 planes, got {count}")
    return 1.0 / np.linspace(1.0 / near, 1.0 / far, count)


#: Immerkaer's operator: the second difference along rows times that along columns, zero on
#: planes, ramps and any shading that varies along one axis, so what it keeps of a smooth
#: surface is its noise.
_NOISE_KERNEL = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)

#: The texture floor's upper bound: a 7 x 7 window's variance of 1e-4 is a standard deviation of
#: 2.55 gray levels of 255.
MAX_TEXTURE_FLOOR = 1e-4


def noise_sigma(gray: np.ndarray) -> float:
    """The standard deviation of an image's white noise, by Immerkaer's estimate ("Fast Noise
    Variance Estimation", CVIU 1996).

    Fine texture reads as noise, so the estimate is an upper bound on a textured image.

    Parameters
    ----------
    gray : ndarray, shape (H, W) with H, W >= 3, float32 in [0, 1]

    Returns
    -------
    sigma in the image's units (0 for a constant or linear ramp image)
    """
    if gray.ndim != 2 or gray.dtype != np.float32:
        raise ValueError(f"expected a (H, W) float32 image, got {gray.dtype} {gray.shape}")
    if min(gray.shape) < 3:
        raise ValueError(f"need an image of at least 3 x 3 pixels, got {gray.shape}")
    response = cv2.filter2D(gray, cv2.CV_32F, _NOISE_KERNEL)[1:-1, 1:-1]
    return float(np.sqrt(np.pi / 2) / 6 * np.abs(response, dtype=np.float64).mean())


def texture_floor(gray: np.ndarray, noise_factor: float) -> float:
    """The least local variance a pixel of ``gray`` needs for a depth: ``noise_factor`` times
    its noise's variance, at most :data:`MAX_TEXTURE_FLOOR`.

    Zero-mean NCC is blind to contrast, so in murky water, where every surface's contrast is
    faint, what limits a match is the noise, not a fixed contrast. With ``noise_factor`` 1 a
    window is dropped only when it varies no more than noise alone; the matching score
    (:func:`filter_depth`) and the speckle filter judge the rest, and on noise alone they keep
    nothing.

    Parameters
    ----------
    gray : ndarray, shape (H, W), float32 in [0, 1]
    noise_factor : >= 0; 0 gives the fixed :data:`MAX_TEXTURE_FLOOR` (no estimate)
    """
    if noise_factor < 0:
        raise ValueError(f"noise_factor must be >= 0, got {noise_factor}")
    if noise_factor == 0:
        return MAX_TEXTURE_FLOOR
    return min(MAX_TEXTURE_FLOOR, noise_factor * noise_sigma(gray) ** 2)


def plane_homography(K_ref: np.ndarray, src: SourceView, depth: float) -> np.ndarray:
    """Reference pixel -> source pixel through the fronto-parallel plane ``z = depth``."""
    n = np.array([[0.0, 0.0, 1.0]])
    return src.K @ (src.R + src.t.reshape(3, 1) @ n / depth) @ np.linalg.inv(K_ref)


def plane_sweep(ref: np.ndarray, K_ref: np.ndarray, sources: list[SourceView],
                depths: np.ndarray, *, window: int = 7, best_k: int = 2,
                min_texture: float = MAX_TEXTURE_FLOOR) -> tuple[np.ndarray, np.ndarray]:
    """Depth and matching score per pixel of ``ref``.

    For every plane the sources are warped onto the reference by the plane's homography and
    compared with zero-mean NCC over ``window`` x ``window``; a plane's score is the mean of the
    ``best_k`` best sources (robust to occlusion in the others). The winner's depth is refined
    by a parabola through its neighbours' scores, in inverse depth.

    Parameters
    ----------
    ref : ndarray, shape (H, W), float32 in [0, 1]
    K_ref : ndarray, shape (3, 3)
    sources : at least ``best_k`` source views
    depths : ndarray, shape (P,), increasing or decreasing, as from :func:`inverse_depth_planes`
    min_texture : pixels whose local variance is below this get depth 0 (no information)

    Returns
    -------
    depth : ndarray, shape (H, W), float32, 0 where unknown
    score : ndarray, shape (H, W), float32, the winning plane's score in [-1, 1]
    """
    if ref.ndim != 2 or ref.dtype != np.float32:
        raise ValueError(f"expected a (H, W) float32 reference, got {ref.dtype} {ref.shape}")
    if not 1 <= best_k <= len(sources):
        raise ValueError(f"best_k must be in 1..{len(sources)}, got {best_k}")
    if window < 3 or window % 2 == 0:
        raise ValueError(f"window must be odd and >= 3, got {window}")
    h, w = ref.shape
    box = (window, window)
    mean_r = cv2.blur(ref, box)
    var_r = cv2.blur(ref * ref, box) - mean_r * mean_r
    textured = var_r > min_texture
    best = np.full((h, w), -np.inf, np.float32)
    best_plane = np.full((h, w), -1, np.int32)
    before = np.full((h, w), -1.0, np.float32)
    after = np.full((h, w), -1.0, np.float32)
    prev = np.full((h, w), -1.0, np.float32)
    ncc = np.empty((len(sources), h, w), np.float32)
    for p, d in enumerate(depths):
        for i, src in enumerate(sources):
            # Outside the source image the warp writes _OUTSIDE: any window touching it gets a
            # negative mean (pixels are in [0, 1]) and is marked unseen. Box filters are running
            # sums, so NaN (which would spread along the row) cannot be used.
            warped = cv2.warpPerspective(
                src.image, plane_homography(K_ref, src, float(d)), (w, h),
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                borderValue=_OUTSIDE)
            windowed_ncc(mean_r, var_r, cv2.blur(warped, box),
                         cv2.blur(cv2.multiply(ref, warped), box),
                         cv2.blur(cv2.multiply(warped, warped), box), min_texture, ncc[i])
        sweep_update(ncc, best_k, p, prev, best, best_plane, before, after)
    inv = 1.0 / depths.astype(np.float64)
    idx = np.clip(best_plane, 0, len(depths) - 1)
    curvature = before - 2 * best + after
    offset = np.where(curvature < -1e-6, 0.5 * (before - after) / np.minimum(curvature, -1e-6), 0)
    interior = (best_plane > 0) & (best_plane < len(depths) - 1)
    offset = np.where(interior, np.clip(offset, -0.5, 0.5), 0.0)
    step = (inv[-1] - inv[0]) / (len(depths) - 1)
    depth = (1.0 / (inv[idx] + offset * step)).astype(np.float32)
    depth[~textured | (best_plane < 0)] = 0
    return depth, best


def filter_depth(depth: np.ndarray, score: np.ndarray, *, min_score: float = 0.5,
                 max_speckle: int = 100, speckle_step: float = 0.01) -> np.ndarray:
    """Zero out low-score pixels and small isolated blobs ("speckles") of depth.

    ``speckle_step`` is the largest relative depth step inside one blob.
    """
    out = np.where(score >= min_score, depth, 0).astype(np.float32)
    valid = out > 0
    if not valid.any():
        return out
    # filterSpeckles works on 16-bit integers: quantise log-depth so a unit is `speckle_step`.
    logd = np.zeros_like(out)
    logd[valid] = np.log(out[valid])
    lo = logd[valid].min()
    q = np.zeros(out.shape, np.int16)
    q[valid] = np.clip(np.round((logd[valid] - lo) / speckle_step), 1, 32000).astype(np.int16)
    cv2.filterSpeckles(q, 0, max_speckle, 1)
    out[q == 0] = 0
    return out


def normals_from_depth(depth: np.ndarray, K: np.ndarray, smooth: int = 5) -> np.ndarray:
    """Camera-frame unit normals from a depth map, facing the camera (``n . X < 0``).

    Returns
    -------
    ndarray, shape (H, W, 3), float32; zero where depth or a neighbour is unknown.
    """
    h, w = depth.shape
    valid = depth > 0
    d = cv2.medianBlur(depth, smooth) if smooth >= 3 else depth
    d = np.where(valid & (d > 0), d, depth)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    kinv = np.linalg.inv(K).astype(np.float32)
    rays = np.stack([kinv[0, 0] * xs + kinv[0, 1] * ys + kinv[0, 2],
                     kinv[1, 1] * ys + kinv[1, 2], np.ones_like(xs)], axis=-1)
    pts = rays * d[..., None]
    dx = np.zeros_like(pts)
    dy = np.zeros_like(pts)
    dx[:, 1:-1] = pts[:, 2:] - pts[:, :-2]
    dy[1:-1] = pts[2:] - pts[:-2]
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(norm > 0, n / np.maximum(norm, 1e-12), 0)
    flip = (n * pts).sum(-1) > 0
    n[flip] *= -1
    ok = valid.copy()
    ok[:, [0, -1]] = False
    ok[[0, -1], :] = False
    ok[1:-1, 1:-1] &= valid[2:, 1:-1] & valid[:-2, 1:-1] & valid[1:-1, 2:] & valid[1:-1, :-2]
    n[~ok] = 0
    return n.astype(np.float32)


def write_colmap_array(path, array: np.ndarray) -> None:
    """Write a depth (H, W) or normal (H, W, 3) map in COLMAP's ``W&H&C&`` + float32 format
    (channel by channel), atomically."""
    arr = np.asarray(array, dtype="<f4")
    if arr.ndim == 2:
        arr = arr[..., None]
    h, w, c = arr.shape
    header = f"{w}&{h}&{c}&".encode()
    atomic.write_bytes(path, header + np.ascontiguousarray(arr.transpose(2, 0, 1)).tobytes())


def read_colmap_array(path) -> np.ndarray:
    """Read a COLMAP dense map written by :func:`write_colmap_array` (or by COLMAP)."""
    data = open(path, "rb").read()
    fields, pos = [], 0
    for _ in range(3):
        end = data.index(b"&", pos)
        fields.append(int(data[pos:end]))
        pos = end + 1
    w, h, c = fields
    arr = np.frombuffer(data, "<f4", count=w * h * c, offset=pos).reshape(c, h, w)
    return arr.transpose(1, 2, 0)[..., 0] if c == 1 else arr.transpose(1, 2, 0)
