"""What a simulation is made of, before any frame: the camera, the path over the plot, the
floor under it, its albedo and the boards on it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import OptionsError
from ..core.options import SimulateOptions
from . import paths as flight
from .albedo import load_photos, make_albedo, paint_boards
from .camera import Camera, gopro
from .seafloor import Board, Seafloor, lay_boards, make_seafloor

#: The marker dictionary boards are drawn from (OpenCV's name).
DICTIONARY = "DICT_4X4_50"
#: The floor's grid: 1 cm, coarser when the floor would pass this many points on a side.
FLOOR_CELL, FLOOR_POINTS = 0.01, 2500
#: The albedo's texel: this share of a frame's ground resolution, with at most this many on a
#: side.
TEXEL_SHARE, ALBEDO_TEXELS = 0.7, 8000


@dataclass(frozen=True)
class Plan:
    camera: Camera
    poses: list[flight.Pose]
    plot: tuple[float, float, float, float]  # x_min, y_min, x_max, y_max the path covers
    side: float  # the plot's side (a transect: its length)
    step: float  # metres between frames
    strip: float  # metres between strips
    floor: Seafloor
    albedo: np.ndarray  # (rows, cols, 3) uint8, row 0 south
    texel: float
    boards: list[Board]

    @property
    def gsd(self) -> float:
        """Metres a pixel spans at the nominal altitude, straight down."""
        return float(np.median([p.C[2] for p in self.poses])) / self.camera.fx


def make_plan(opts: SimulateOptions, textures: Path | None) -> Plan:
    """Everything but the frames, from the options (deterministic in ``opts.seed``)."""
    rng = np.random.default_rng(opts.seed)
    camera = gopro(opts.width, opts.height, opts.fov)
    step, strip = flight.spacings(camera, opts.altitude, opts.forward_overlap,
                                  opts.side_overlap, opts.speed, opts.fps)
    if opts.video and opts.fps == 0:
        # a video runs at a whole frame rate: its container keeps no other exactly, and a
        # frame's time (its name in truth/) is its index over the rate the decoder reads
        step = opts.speed / max(1, round(opts.speed / step))
    side = opts.plot or flight.plot_for(opts.path, opts.frames, step, strip)
    if flight.count(opts.path, side, step, strip) < 2:
        raise OptionsError(f"a {opts.path} over a {side:g} m plot takes fewer than 2 frames "
                           f"{step:.3g} m apart: a larger --plot, or more overlap")
    half = side / 2
    plot = (-half, -half if opts.path != "transect" else 0.0, half,
            half if opts.path != "transect" else 0.0)
    reach = float(np.hypot(*camera.footprint(opts.altitude))) * 0.75 + 0.5
    extent = (plot[0] - reach, plot[1] - reach, plot[2] + reach, plot[3] + reach)
    cell = max(FLOOR_CELL, max(extent[2] - extent[0], extent[3] - extent[1]) / FLOOR_POINTS)
    floor = make_seafloor(extent, cell, opts.seed, wreck=opts.wreck)
    boards = lay_boards(floor, plot, opts.marker_size, rng, opts.marker_spacing) \
        if opts.markers else []
    poses = flight.fly(opts.path, side, step, strip, opts.altitude, opts.speed, floor, rng,
                       opts.frames)
    gsd = opts.altitude / camera.fx
    texel = max(TEXEL_SHARE * gsd, max(extent[2] - extent[0], extent[3] - extent[1])
                / ALBEDO_TEXELS)
    albedo = make_albedo(floor, texel, load_photos(textures, rng), rng)
    boards = paint_boards(albedo, floor, texel, boards, DICTIONARY)
    return Plan(camera, poses, plot, side, step, strip, floor, albedo, texel, boards)
