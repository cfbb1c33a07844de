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
from .revisit import Change, change_corals, read_site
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
    changes: list[Change] | None = None  # a repeat survey's, since its site's survey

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
    if opts.site:
        return _revisit(opts, camera, step, strip, rng)
    side = opts.plot or flight.plot_for(opts.path, opts.frames, step, strip)
    plot = _plot(opts, side, step, strip, (0.0, 0.0))
    reach = _reach(camera, opts.altitude)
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


def _plot(opts: SimulateOptions, side: float, step: float, strip: float,
          centre: tuple[float, float]) -> tuple[float, float, float, float]:
    """The plot the path covers, centred on ``centre`` (a transect: along its line)."""
    if flight.count(opts.path, side, step, strip) < 2:
        raise OptionsError(f"a {opts.path} over a {side:g} m plot takes fewer than 2 frames "
                           f"{step:.3g} m apart: a larger --plot, or more overlap")
    half, across = side / 2, (side / 2 if opts.path != "transect" else 0.0)
    return centre[0] - half, centre[1] - across, centre[0] + half, centre[1] + across


def _reach(camera: Camera, altitude: float) -> float:
    """How far beyond its plot a survey sees, in metres."""
    return float(np.hypot(*camera.footprint(altitude))) * 0.75 + 0.5


def _revisit(opts: SimulateOptions, camera: Camera, step: float, strip: float,
             rng: np.random.Generator) -> Plan:
    """A repeat survey of ``opts.site``: its floor (changed by ``opts.changes``), albedo and
    boards, flown over its plot (moved ``opts.shift`` east)."""
    site = read_site(opts.site)
    side = opts.plot or site.side
    centre = (site.centre[0] + opts.shift, site.centre[1])
    plot = _plot(opts, side, step, strip, centre)
    reach = _reach(camera, opts.altitude)
    x_min, y_min, x_max, y_max = site.floor.extent
    if plot[0] - reach < x_min or plot[2] + reach > x_max or plot[1] - reach < y_min or \
            plot[3] + reach > y_max:
        raise OptionsError(f"the repeat survey's plot ({side:g} m, moved {opts.shift:g} m) "
                           f"sees beyond the site's floor: a smaller --plot or --shift, or a "
                           f"lower --altitude")
    half = site.side / 2
    first = (site.centre[0] - half, site.centre[1] - half, site.centre[0] + half,
             site.centre[1] + half)
    both = (max(plot[0], first[0]), max(plot[1], first[1]), min(plot[2], first[2]),
            min(plot[3], first[3]))
    floor, changes = change_corals(site.floor, opts.changes, both, site.boards, rng)
    poses = flight.fly(opts.path, side, step, strip, opts.altitude, opts.speed, floor, rng,
                       opts.frames, centre)
    return Plan(camera, poses, plot, side, step, strip, floor, site.albedo, site.texel,
                site.boards, changes)
