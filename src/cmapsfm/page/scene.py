"""What the page draws of a model, as plain arrays: points, colours, cameras."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.frame import Frame, camera_axes, frame_of, points_of


@dataclass
class Scene:
    """Points (N, 3) float, colours (N, 3) uint8, and per registered image its centre,
    viewing direction, up direction and model index."""

    points: np.ndarray
    colours: np.ndarray
    cameras: list[tuple[np.ndarray, np.ndarray, int]]
    ups: np.ndarray

    def frame(self) -> Frame:
        return frame_of(self.points, np.array([c[0] for c in self.cameras]), self.ups)


def scene_of(rec, model: int = 0) -> Scene:
    """The points and cameras of a pycolmap ``Reconstruction``."""
    points, colours = points_of(rec)
    centres, forwards, ups = camera_axes(rec)
    cameras = [(c, f, model) for c, f in zip(centres, forwards)]
    return Scene(points, colours, cameras, ups)
