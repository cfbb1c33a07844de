"""The plane sweep's windowed normalised cross-correlation and best-plane update, compiled
(numba) per pixel where NumPy would make several full-size temporaries. Compiled on first use
and cached on disk beside the module.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def sweep_update(ncc: np.ndarray, k: int, plane: int, prev: np.ndarray, best: np.ndarray,
                 best_plane: np.ndarray, before: np.ndarray, after: np.ndarray) -> None:
    """Fold one depth plane into a plane sweep's running winner, in place.

    The plane's score per pixel is the mean of the ``k`` best source NCCs (NaN counts as -1).
    ``best``/``best_plane`` hold the winner so far; ``before``/``after`` the scores of the planes
    either side of it (for sub-plane interpolation); ``prev`` the previous plane's scores.

    Parameters
    ----------
    ncc : ndarray, shape (S, H, W), float32, NCC of each source view on this plane
    k : int, 1 <= k <= S
    plane : index of this plane (planes arrive in order 0, 1, ...)
    prev, best, before, after : ndarray, shape (H, W), float32
    best_plane : ndarray, shape (H, W), int32
    """
    s, h, w = ncc.shape
    top = np.empty(k, np.float32)
    for y in range(h):
        for x in range(w):
            for j in range(k):
                top[j] = -1.0
            for i in range(s):  # keep the k largest in `top` (k is small)
                v = ncc[i, y, x]
                if not (v >= -1.0):  # NaN: the source does not see this pixel on this plane
                    v = np.float32(-1.0)
                m = 0
                for j in range(1, k):
                    if top[j] < top[m]:
                        m = j
                if v > top[m]:
                    top[m] = v
            score = np.float32(0.0)
            for j in range(k):
                score += top[j]
            score /= k
            if best_plane[y, x] == plane - 1:
                after[y, x] = score
            if score > best[y, x]:
                best[y, x] = score
                best_plane[y, x] = plane
                before[y, x] = prev[y, x] if plane > 0 else np.float32(-1.0)
                after[y, x] = np.float32(-1.0)
            prev[y, x] = score


@njit(cache=True, nogil=True)
def windowed_ncc(mean_r: np.ndarray, var_r: np.ndarray, mean_s: np.ndarray,
                 mean_rs: np.ndarray, mean_ss: np.ndarray, min_var: float,
                 out: np.ndarray) -> None:
    """Zero-mean NCC from box-filtered moments, into ``out``; NaN where unseen or flat.

    All arrays are (H, W) float32: window means of the reference ``r``, its variance, and the
    window means of the warped source ``s``, of ``r s`` and of ``s s``. A negative ``mean_s``
    marks a window that touches the outside of the source image.
    """
    h, w = out.shape
    for y in range(h):
        for x in range(w):
            ms = mean_s[y, x]
            var_s = mean_ss[y, x] - ms * ms
            if ms < 0 or var_s < min_var:
                out[y, x] = np.nan
                continue
            denom = var_r[y, x] * var_s
            cov = mean_rs[y, x] - mean_r[y, x] * ms
            out[y, x] = cov / np.sqrt(denom) if denom > 1e-12 else np.nan
