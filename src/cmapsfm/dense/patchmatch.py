"""PatchMatch stereo over slanted planes on the CPU (compiled with numba), seeded by a sweep.

Each pixel holds a plane hypothesis: a depth and a camera-frame unit normal. A hypothesis is
scored by the zero-mean NCC between the reference window and its image in each source view
under the plane's homography (``H = K_s (R - t n^T / d) K_r^-1`` for the plane
``n . X + d = 0``), averaged over the best ``best_k`` sources. Scanline propagation passes
(down-right, then up-left) offer each pixel its neighbours' planes; random refinement perturbs
depth and normal in a shrinking range. Conventions are those of :mod:`cmapsfm.dense.stereo`.

Slanted planes matter where a fronto-parallel sweep is weakest: surfaces seen at a grazing
angle (a wreck's hull, a sloping reef), whose window is warped differently in every view.
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit

from .stereo import (
    MAX_TEXTURE_FLOOR,
    SourceView,
    filter_depth,
    inverse_depth_planes,
    normals_from_depth,
    plane_sweep,
)

_BAD = np.float32(2.0)  # cost of a window that leaves a source image (1 - NCC is in [0, 2])


@njit(cache=True, nogil=True)
def _bilinear(img, h, w, x, y):
    if x < 0.0 or y < 0.0 or x > w - 1.001 or y > h - 1.001:
        return -1.0
    x0 = int(x)
    y0 = int(y)
    fx = x - x0
    fy = y - y0
    a = img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx
    b = img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx
    return a * (1 - fy) + b * fy


@njit(cache=True, nogil=True)
def _cost(ref, srcs, sizes, Kinv, A, b, x, y, depth, nx, ny, nz, radius, step, best_k, min_var,
          scratch):
    """Mean of the ``best_k`` lowest ``1 - NCC`` over the sources for one plane at (x, y).

    ``A[s] = K_s R_s K_r^-1`` and ``b[s] = K_s t_s``, so the plane's homography into source
    ``s`` is ``A[s] - b[s] m^T / d`` with ``m = K_r^-T n``: no 3x3 products per call.
    """
    h, w = ref.shape
    rx = Kinv[0, 0] * x + Kinv[0, 1] * y + Kinv[0, 2]
    ry = Kinv[1, 1] * y + Kinv[1, 2]
    d = -(nx * rx + ny * ry + nz) * depth  # the plane n . X + d = 0 through the pixel's point
    if d <= 0:  # the plane must face the camera (n . ray < 0)
        return _BAD
    m0 = (Kinv[0, 0] * nx) / d
    m1 = (Kinv[0, 1] * nx + Kinv[1, 1] * ny) / d
    m2 = (Kinv[0, 2] * nx + Kinv[1, 2] * ny + nz) / d
    n_src = srcs.shape[0]
    for s in range(n_src):
        h00 = A[s, 0, 0] - b[s, 0] * m0
        h01 = A[s, 0, 1] - b[s, 0] * m1
        h02 = A[s, 0, 2] - b[s, 0] * m2
        h10 = A[s, 1, 0] - b[s, 1] * m0
        h11 = A[s, 1, 1] - b[s, 1] * m1
        h12 = A[s, 1, 2] - b[s, 1] * m2
        h20 = A[s, 2, 0] - b[s, 2] * m0
        h21 = A[s, 2, 1] - b[s, 2] * m1
        h22 = A[s, 2, 2] - b[s, 2] * m2
        hs, ws = sizes[s, 0], sizes[s, 1]
        sr = 0.0
        sr2 = 0.0
        ss = 0.0
        ss2 = 0.0
        srs = 0.0
        count = 0
        outside = False
        for dy in range(-radius, radius + 1, step):
            yy = y + dy
            if yy < 0 or yy >= h:
                continue
            for dx in range(-radius, radius + 1, step):
                xx = x + dx
                if xx < 0 or xx >= w:
                    continue
                zz = h20 * xx + h21 * yy + h22
                if zz <= 1e-9:
                    outside = True
                    break
                sv = _bilinear(srcs[s], hs, ws, (h00 * xx + h01 * yy + h02) / zz,
                               (h10 * xx + h11 * yy + h12) / zz)
                if sv < 0:
                    outside = True
                    break
                rv = ref[yy, xx]
                sr += rv
                sr2 += rv * rv
                ss += sv
                ss2 += sv * sv
                srs += rv * sv
                count += 1
            if outside:
                break
        if outside or count < 4:
            scratch[s] = _BAD
            continue
        var_r = sr2 / count - (sr / count) ** 2
        var_s = ss2 / count - (ss / count) ** 2
        if var_r < min_var or var_s < min_var:
            scratch[s] = _BAD
            continue
        cov = srs / count - sr * ss / (count * count)
        scratch[s] = 1.0 - cov / np.sqrt(var_r * var_s)
    return _mean_of_smallest(scratch, n_src, min(best_k, n_src))


@njit(cache=True, nogil=True, inline="always")
def _mean_of_smallest(values, n, k):
    """Mean of the ``k`` smallest of ``values[:n]`` (reordered in place): ``n`` is a handful
    of sources, so a partial selection sort. Inlined: as fast as written inside the caller."""
    total = 0.0
    for i in range(k):
        j_min = i
        for j in range(i + 1, n):
            if values[j] < values[j_min]:
                j_min = j
        values[i], values[j_min] = values[j_min], values[i]
        total += values[i]
    return total / k


@njit(cache=True, nogil=True, inline="always")
def _try(ref, srcs, sizes, Kinv, A, b, x, y, z, n0, n1, n2, radius, step, best_k, min_var,
         scratch, cost, depth, normal):
    """Score the plane (z, n) at (x, y); keep it if it beats the pixel's current one."""
    c = _cost(ref, srcs, sizes, Kinv, A, b, x, y, z, n0, n1, n2, radius, step, best_k, min_var,
              scratch)
    if c < cost[y, x]:
        cost[y, x] = c
        depth[y, x] = z
        normal[y, x, 0] = n0
        normal[y, x, 1] = n1
        normal[y, x, 2] = n2


@njit(cache=True, nogil=True)
def _random_normal_near(nx, ny, nz, spread, rx, ry):
    """A unit normal near (nx, ny, nz), still facing the camera ray (rx, ry, 1)."""
    for _ in range(8):
        ax = nx + spread * (np.random.random() * 2 - 1)
        ay = ny + spread * (np.random.random() * 2 - 1)
        az = nz + spread * (np.random.random() * 2 - 1)
        norm = np.sqrt(ax * ax + ay * ay + az * az)
        if norm < 1e-9:
            continue
        ax /= norm
        ay /= norm
        az /= norm
        if ax * rx + ay * ry + az < -0.05:
            return ax, ay, az
    return nx, ny, nz


@njit(cache=True, nogil=True)
def patchmatch(ref, srcs, sizes, Kinv, A, b, depth, normal, near, far, iterations,
               radius, step, best_k, min_var, seed):
    """Refine ``depth`` (H, W) and ``normal`` (H, W, 3) in place; returns the cost (H, W).

    Pixels with depth 0 start from a random depth in [near, far] facing the camera.
    """
    np.random.seed(seed)
    h, w = ref.shape
    cost = np.full((h, w), _BAD, np.float32)
    scratch = np.empty(srcs.shape[0])
    for y in range(h):
        for x in range(w):
            rx = Kinv[0, 0] * x + Kinv[0, 1] * y + Kinv[0, 2]
            ry = Kinv[1, 1] * y + Kinv[1, 2]
            if depth[y, x] <= 0 or not (normal[y, x, 0] * rx + normal[y, x, 1] * ry
                                        + normal[y, x, 2] < -0.05):
                if depth[y, x] <= 0:
                    depth[y, x] = 1.0 / (1.0 / far + np.random.random() * (1.0 / near - 1.0 / far))
                norm = np.sqrt(rx * rx + ry * ry + 1.0)
                normal[y, x, 0] = -rx / norm
                normal[y, x, 1] = -ry / norm
                normal[y, x, 2] = -1.0 / norm
            cost[y, x] = _cost(ref, srcs, sizes, Kinv, A, b, x, y, depth[y, x],
                               normal[y, x, 0], normal[y, x, 1], normal[y, x, 2], radius, step,
                               best_k, min_var, scratch)
    log_range = np.log(far / near)
    for it in range(iterations):
        for direction in (1, -1):
            spread = 0.5 ** (2 * it + (0 if direction == 1 else 1))
            ys = range(h) if direction == 1 else range(h - 1, -1, -1)
            for y in ys:
                xs = range(w) if direction == 1 else range(w - 1, -1, -1)
                for x in xs:
                    rx = Kinv[0, 0] * x + Kinv[0, 1] * y + Kinv[0, 2]
                    ry = Kinv[1, 1] * y + Kinv[1, 2]
                    # Propagation: the plane of the neighbour already visited in each axis.
                    for k in range(2):
                        qx = x - direction if k == 0 else x
                        qy = y if k == 0 else y - direction
                        if qx < 0 or qx >= w or qy < 0 or qy >= h:
                            continue
                        qn0, qn1, qn2 = normal[qy, qx, 0], normal[qy, qx, 1], normal[qy, qx, 2]
                        if (qn0 == normal[y, x, 0] and qn1 == normal[y, x, 1]
                                and qn2 == normal[y, x, 2]):
                            continue  # same plane, already propagated: nothing new to score
                        # Depth at (x, y) on the neighbour's plane.
                        qrx = Kinv[0, 0] * qx + Kinv[0, 1] * qy + Kinv[0, 2]
                        qry = Kinv[1, 1] * qy + Kinv[1, 2]
                        num = (qn0 * qrx + qn1 * qry + qn2) * depth[qy, qx]
                        den = qn0 * rx + qn1 * ry + qn2
                        if den >= -1e-6:
                            continue
                        z = num / den
                        if z < near * 0.5 or z > far * 2.0:
                            continue
                        _try(ref, srcs, sizes, Kinv, A, b, x, y, z, qn0, qn1, qn2, radius,
                             step, best_k, min_var, scratch, cost, depth, normal)
                    # Random refinement: depth and normal together, then the depth alone.
                    for trial in range(2):
                        z = depth[y, x] * np.exp((np.random.random() * 2 - 1) * 0.1 * spread
                                                 * log_range)
                        n0, n1, n2 = normal[y, x, 0], normal[y, x, 1], normal[y, x, 2]
                        if trial == 0:
                            n0, n1, n2 = _random_normal_near(n0, n1, n2, spread, rx, ry)
                        _try(ref, srcs, sizes, Kinv, A, b, x, y, z, n0, n1, n2, radius,
                             step, best_k, min_var, scratch, cost, depth, normal)
    return cost


def refine(ref: np.ndarray, K_ref: np.ndarray, sources: list, depth: np.ndarray,
           normals: np.ndarray, near: float, far: float, *, iterations: int = 2,
           window: int = 11, step: int = 2, best_k: int = 2, seed: int = 0,
           min_texture: float = MAX_TEXTURE_FLOOR
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PatchMatch from a seed ``depth`` (H, W) and ``normals`` (H, W, 3); see the module doc.

    Parameters
    ----------
    ref : (H, W) float32 in [0, 1], the reference image
    sources : :class:`cmapsfm.dense.stereo.SourceView` list (relative poses, own intrinsics)
    depth, normals : the seed (zeros where unknown); not modified
    window, step : the NCC window side (odd) and its sampling stride, pixels

    Returns
    -------
    depth (H, W) float32, normals (H, W, 3) float32 facing the camera, score (H, W) float32:
    the mean NCC of the best ``best_k`` sources, in [-1, 1].
    """
    if ref.ndim != 2 or ref.dtype != np.float32:
        raise ValueError(f"expected a (H, W) float32 reference, got {ref.dtype} {ref.shape}")
    if depth.shape != ref.shape or normals.shape != ref.shape + (3,):
        raise ValueError("depth and normals must match the reference image's size")
    if window < 3 or window % 2 == 0 or step < 1:
        raise ValueError(f"window must be odd and >= 3 and step >= 1, got {window}, {step}")
    if not 1 <= best_k <= len(sources):
        raise ValueError(f"best_k must be in 1..{len(sources)}, got {best_k}")
    if not 0 < near < far:
        raise ValueError(f"need 0 < near < far, got {near}, {far}")
    hmax = max(s.image.shape[0] for s in sources)
    wmax = max(s.image.shape[1] for s in sources)
    srcs = np.zeros((len(sources), hmax, wmax), np.float32)
    sizes = np.zeros((len(sources), 2), np.int64)
    for i, s in enumerate(sources):
        srcs[i, :s.image.shape[0], :s.image.shape[1]] = s.image
        sizes[i] = s.image.shape
    Kinv = np.linalg.inv(np.asarray(K_ref, np.float64))
    A = np.stack([np.asarray(s.K, np.float64) @ np.asarray(s.R, np.float64) @ Kinv
                  for s in sources])
    b = np.stack([np.asarray(s.K, np.float64) @ np.asarray(s.t, np.float64).reshape(3)
                  for s in sources])
    d = depth.astype(np.float64)
    n = normals.astype(np.float64)
    cost = patchmatch(ref, srcs, sizes, Kinv, A, b, d, n, float(near), float(far),
                      iterations, window // 2, step, best_k, min_texture, seed)
    return d.astype(np.float32), n.astype(np.float32), (1.0 - cost).astype(np.float32)


def _half(image: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Half-size image and its intrinsics (pixel centres at integers: x_half = (x - 0.5) / 2)."""
    h, w = image.shape
    small = cv2.resize(image, ((w + 1) // 2, (h + 1) // 2), interpolation=cv2.INTER_AREA)
    S = np.array([[0.5, 0.0, -0.25], [0.0, 0.5, -0.25], [0.0, 0.0, 1.0]])
    return small, S @ K


def sweep_then_patchmatch(ref: np.ndarray, K_ref: np.ndarray, sources: list, near: float,
                          far: float, *, planes: int = 80, sweep_window: int = 7,
                          iterations: int = 2, window: int = 11, step: int = 2,
                          best_k: int = 2, min_seed_score: float = 0.3, seed: int = 0,
                          min_texture: float = MAX_TEXTURE_FLOOR
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A half-resolution plane sweep seeds full-resolution PatchMatch (:func:`refine`).

    The sweep gives PatchMatch a start near the answer almost everywhere, so two iterations
    suffice; PatchMatch then finds the slant of each surface and the depth to a fraction of a
    plane step. Returns depth, normals and score as :func:`refine` does.
    """
    ref_half, K_half = _half(ref, K_ref)
    half_sources = []
    for s in sources:
        img, K = _half(s.image, s.K)
        half_sources.append(SourceView(image=img, K=K, R=s.R, t=s.t))
    depth, score = plane_sweep(ref_half, K_half, half_sources,
                               inverse_depth_planes(near, far, planes), window=sweep_window,
                               best_k=best_k, min_texture=min_texture)
    depth = filter_depth(depth, score, min_score=min_seed_score)
    normals = normals_from_depth(depth, K_half)
    h, w = ref.shape
    depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
    normals = cv2.resize(normals, (w, h), interpolation=cv2.INTER_NEAREST)
    depth[np.all(normals == 0, axis=-1)] = 0  # no normal, no seed: PatchMatch starts at random
    return refine(ref, K_ref, sources, depth, normals, near, far, iterations=iterations,
                  window=window, step=step, best_k=best_k, seed=seed, min_texture=min_texture)
