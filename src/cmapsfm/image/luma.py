"""COLMAP's gray conversion (luma) of an RGB image, and of a colour table looked up per pixel,
compiled (numba) where NumPy would make several full-size temporaries.

Compiled on first use and cached on disk beside the module, so only the first run pays.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, inline="always")
def _luma(img, y, x, wr, wg, wb):
    v = (wr * np.float32(img[y, x, 0]) + wg * np.float32(img[y, x, 1])
         + wb * np.float32(img[y, x, 2]))
    return np.uint8(np.floor(v + np.float32(0.5)))


@njit(cache=True, nogil=True)
def luma_rgb(img: np.ndarray, weights: np.ndarray, scale: np.float32) -> np.ndarray:
    """``floor(scale * (w0 R + w1 G + w2 B) + 0.5)`` per pixel in float32, as ``uint8``.

    The float32 operations and their order are exactly those of COLMAP's gray conversion (with
    ``scale`` folded into the weights first for 16-bit input), so the result is bit-identical.

    Parameters
    ----------
    img : ndarray, shape (H, W, C >= 3), dtype uint8 or uint16; channel order R, G, B
    weights : ndarray, shape (3,), dtype float32
    scale : float32, 1 for 8-bit input, 255/65535 for 16-bit

    Returns
    -------
    ndarray, shape (H, W), dtype uint8
    """
    h, w = img.shape[0], img.shape[1]
    out = np.empty((h, w), np.uint8)
    wr = weights[0] * scale
    wg = weights[1] * scale
    wb = weights[2] * scale
    for y in range(h):
        for x in range(w):
            out[y, x] = _luma(img, y, x, wr, wg, wb)
    return out


@njit(cache=True, nogil=True)
def luma_lookup_rgb(img: np.ndarray, weights: np.ndarray, scale: np.float32,
                    table: np.ndarray) -> np.ndarray:
    """``table[luma_rgb(img)]`` in one pass: a colour lookup of COLMAP's gray of ``img``.

    Parameters
    ----------
    img : as for :func:`luma_rgb`
    table : ndarray, shape (256, 3), dtype uint8

    Returns
    -------
    ndarray, shape (H, W, 3), dtype uint8
    """
    h, w = img.shape[0], img.shape[1]
    out = np.empty((h, w, 3), np.uint8)
    wr = weights[0] * scale
    wg = weights[1] * scale
    wb = weights[2] * scale
    for y in range(h):
        for x in range(w):
            v = _luma(img, y, x, wr, wg, wb)
            out[y, x, 0] = table[v, 0]
            out[y, x, 1] = table[v, 1]
            out[y, x, 2] = table[v, 2]
    return out
