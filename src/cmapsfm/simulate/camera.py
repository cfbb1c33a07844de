"""A GoPro-like camera: a wide lens with real (OpenCV, as COLMAP models it) distortion."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Camera:
    """COLMAP's ``OPENCV`` model: pixel centres at +0.5, radial ``k1, k2``, tangential ``p1,
    p2``."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float
    k2: float
    p1: float
    p2: float

    @property
    def params(self) -> list[float]:
        """COLMAP's parameter order: ``fx fy cx cy k1 k2 p1 p2``."""
        return [self.fx, self.fy, self.cx, self.cy, self.k1, self.k2, self.p1, self.p2]

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def distortion(self) -> np.ndarray:
        return np.array([self.k1, self.k2, self.p1, self.p2])

    def footprint(self, distance: float) -> tuple[float, float]:
        """``(across, along)``: metres the undistorted frame spans at ``distance`` straight
        ahead, across its width and along its height."""
        return distance * self.width / self.fx, distance * self.height / self.fy

    def pixel_rays(self) -> np.ndarray:
        """Unit ray of every pixel centre in the camera frame (x right, y down, z ahead),
        ``(height * width, 3)`` float32, rows in raster order."""
        v, u = np.mgrid[0:self.height, 0:self.width].astype(np.float64)
        pixels = np.stack([u.ravel() + 0.5, v.ravel() + 0.5], -1)[:, None, :]
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
        xy = cv2.undistortPoints(pixels, self.K, self.distortion, criteria=criteria)[:, 0, :]
        rays = np.concatenate([xy, np.ones((len(xy), 1))], 1)
        return (rays / np.linalg.norm(rays, axis=1, keepdims=True)).astype(np.float32)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixels ``(N, 2)`` (COLMAP's convention) of points ``(N, 3)`` in the camera frame."""
        xy = points[:, :2] / points[:, 2:3]
        uv, _ = cv2.projectPoints(np.concatenate([xy, np.ones((len(xy), 1))], 1),
                                  np.zeros(3), np.zeros(3), self.K, self.distortion)
        return uv[:, 0, :]


def gopro(width: int, height: int, fov_deg: float) -> Camera:
    """A wide action camera behind a flat port: square pixels, centred, ``fov_deg`` across
    the width as a pinhole would see it, and the barrel distortion of such lenses."""
    fx = width / 2 / np.tan(np.radians(fov_deg) / 2)
    return Camera(width, height, fx, fx, width / 2, height / 2, k1=-0.21, k2=0.045,
                  p1=0.0006, p2=-0.0004)
