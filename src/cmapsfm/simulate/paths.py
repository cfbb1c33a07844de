"""Where the camera goes: lawnmower strips, a transect or a spiral, as a diver swims them
(a little wobble in heading, attitude, altitude and line; higher over what stands tall)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter, gaussian_filter1d, maximum_filter

from .camera import Camera
from .seafloor import Seafloor


@dataclass(frozen=True)
class Pose:
    """A frame's world-to-camera rotation ``R`` (3x3), centre ``C`` (3,), velocity (3,,
    metres a second) and capture time (seconds)."""

    R: np.ndarray
    C: np.ndarray
    velocity: np.ndarray
    time: float

    @property
    def t(self) -> np.ndarray:
        return -self.R @ self.C


def spacings(camera: Camera, altitude: float, forward: float, side: float, speed: float,
             fps: float) -> tuple[float, float]:
    """``(between frames, between strips)`` in metres: frames ``speed / fps`` apart, or
    sharing ``forward`` of their footprint; strips sharing ``side`` of theirs."""
    across, along = camera.footprint(altitude)
    step = speed / fps if fps > 0 else along * (1 - forward)
    return step, across * (1 - side)


def _polyline(kind: str, plot: float, strip: float) -> np.ndarray:
    """The path's corners ``(K, 2)``, centred on the origin, for a plot ``plot`` metres on a
    side (a transect: ``plot`` long)."""
    half = plot / 2
    if kind == "transect":
        return np.array([[-half, 0.0], [half, 0.0]])
    if kind == "lawnmower":
        n = max(2, int(np.ceil(plot / strip)) + 1)
        corners = []
        for k, y in enumerate(np.linspace(-half, half, n)):
            ends = [[-half, y], [half, y]]
            corners += ends if k % 2 == 0 else ends[::-1]
        return np.array(corners)
    # spiral: r = strip * theta / 2 pi, out to the plot's half side, densely sampled
    turns = half / strip
    theta = np.linspace(0, 2 * np.pi * turns, max(int(turns * 256), 16))
    r = strip * theta / (2 * np.pi)
    return np.stack([r * np.cos(theta), r * np.sin(theta)], 1)


def _resample(corners: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``step`` metres along a polyline, and the unit heading at each."""
    legs = np.diff(corners, axis=0)
    lengths = np.linalg.norm(legs, axis=1)
    at = np.concatenate([[0.0], np.cumsum(lengths)])
    s = np.arange(0.0, at[-1] + 1e-9, step)
    leg = np.clip(np.searchsorted(at, s, side="right") - 1, 0, len(legs) - 1)
    frac = (s - at[leg]) / np.maximum(lengths[leg], 1e-12)
    points = corners[leg] + frac[:, None] * legs[leg]
    return points, legs[leg] / np.maximum(lengths[leg], 1e-12)[:, None]


def count(kind: str, plot: float, step: float, strip: float) -> int:
    """Frames the path over a plot of side ``plot`` takes."""
    return len(_resample(_polyline(kind, plot, strip), step)[0])


def plot_for(kind: str, frames: int, step: float, strip: float) -> float:
    """The smallest plot side whose path takes at least ``frames`` frames."""
    low, high = step, step * frames + strip
    for _ in range(60):
        mid = (low + high) / 2
        low, high = (mid, high) if count(kind, mid, step, strip) < frames else (low, mid)
    return high


def fly(kind: str, plot: float, step: float, strip: float, altitude: float, speed: float,
        floor: Seafloor, rng: np.random.Generator, frames: int = 0,
        centre: tuple[float, float] = (0.0, 0.0)) -> list[Pose]:
    """The poses along the path over a plot centred on ``centre`` (the first ``frames`` of
    them when given): nadir camera, image top towards the heading, capture times at
    ``speed``."""
    xy, heading = _resample(_polyline(kind, plot, strip), step)
    xy = xy + np.asarray(centre, float)
    if frames:
        xy, heading = xy[:frames], heading[:frames]
    n = len(xy)
    frame_s = max(step / speed, 1e-3)

    def wobble(sigma: float, seconds: float = 4.0) -> np.ndarray:
        smooth = max(seconds / frame_s, 1.0)
        w = gaussian_filter1d(rng.standard_normal(n), smooth, mode="nearest")
        return w * sigma / max(float(w.std()), 1e-9) if n > 1 else w * 0

    yaw = np.unwrap(np.arctan2(heading[:, 1], heading[:, 0]))
    yaw = gaussian_filter1d(yaw, 1.0, mode="nearest") + np.radians(wobble(3.0))
    normal = np.stack([-np.sin(yaw), np.cos(yaw)], 1)
    xy = xy + normal * wobble(0.03)[:, None]
    z = _swim_height(floor, xy, altitude * (1 + wobble(0.04)))
    roll, pitch = np.radians(wobble(2.0, 2.0)), np.radians(wobble(2.0, 2.0))
    centres = np.concatenate([xy, z[:, None]], 1)
    velocity = np.gradient(centres, axis=0) / frame_s if n > 1 else np.zeros((n, 3))
    return [Pose(_nadir(yaw[k], roll[k], pitch[k]), centres[k], velocity[k], k * frame_s)
            for k in range(n)]


def _swim_height(floor: Seafloor, xy: np.ndarray, altitude: np.ndarray) -> np.ndarray:
    """The camera's height: ``altitude`` over the floor's level around it (smoothed over a
    metre, as a diver follows the floor), and never less than 0.6 x ``altitude`` over what
    stands within 0.3 m below; smoothed along the path."""
    cells = max(int(0.1 / floor.cell), 1)
    coarse = floor.heights[::cells, ::cells]
    level = gaussian_filter(coarse, 1.0 / (cells * floor.cell), mode="nearest")
    tallest = maximum_filter(coarse, size=max(int(0.3 / (cells * floor.cell)), 1))
    cols = np.clip(((xy[:, 0] - floor.x0) / (cells * floor.cell)).astype(int), 0,
                   coarse.shape[1] - 1)
    rows = np.clip(((xy[:, 1] - floor.y0) / (cells * floor.cell)).astype(int), 0,
                   coarse.shape[0] - 1)
    z = np.maximum(level[rows, cols] + altitude, tallest[rows, cols] + 0.6 * altitude)
    return gaussian_filter1d(z, 2.0, mode="nearest") if len(z) > 1 else z


def _nadir(yaw: float, roll: float, pitch: float) -> np.ndarray:
    """World-to-camera rotation of a camera looking down, its image's top towards ``yaw``
    (radians from +x), tilted by ``roll`` and ``pitch``."""
    forward = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    y_axis, z_axis = -forward, np.array([0.0, 0.0, -1.0])
    R = np.stack([np.cross(y_axis, z_axis), y_axis, z_axis])
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    tilt = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]]) @ \
        np.array([[cr, 0, sr], [0, 1, 0], [-sr, 0, cr]])
    return tilt @ R
