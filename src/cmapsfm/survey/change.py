"""``change``: a second survey of a site in the first's frame, and what grew and went between.

The second survey's model is moved into the first's (:mod:`cmapsfm.survey.register`); both
clouds (dense when there is one, else the sparse points) are cut into one grid of the first
survey's plan (:mod:`cmapsfm.survey.ortho`: its axes, the highest point of each cell, holes
filled within ``fill`` cells), and the second's heights less the first's are the difference.

Where the surveys show the same ground most of the plan does not move, so the difference's
spread there (1.4826 times its median absolute deviation) says how well two surveys agree; a
change is a connected area of at least ``min_cells`` cells whose smoothed difference passes
the level of detection (``threshold``, or three times that spread, and never less than a
cell), and its volume is the difference summed over the area (grown by two cells, so its
margin below the level is counted) times a cell's area. What the surveys do not both cover is
named, not compared; a change that reaches the edge of where changes are looked for is
marked ``at_edge``: only its compared part is counted, and an edge is where a survey's ground
is thinnest and its holes filled, so its volume is the least sure. Surveys that do not
register, whose registered surfaces do not meet, or that share less than
:data:`MIN_OVERLAP` of the first's plan are a clear no.

Writes ``WS/change/``: ``difference.tif`` (float32, NaN where not both surveys have ground,
a Cloud-Optimized GeoTIFF in the first survey's plan frame), ``difference.png`` (the page's
picture: blue lost, red gained, over the first survey's hillshade) and ``change.json``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..core import atomic, ply, progress
from ..core.errors import TooFewMatchesError, WorkspaceError
from ..core.executor import Executor
from ..core.geotiff import write_geotiff
from ..core.options import ChangeOptions, OrthoOptions
from ..core.workspace import Workspace
from ..image.imageio import write_image
from ..model.frame import points_of
from ..model.sparse import read_models
from . import register
from .ortho import Grid, fill_holes, hillshade, implied_gsd, plan_grid, rasterize
from .scale import crs, plan_axes, plan_offset, units

log = logging.getLogger(__name__)

#: Fewest of the first survey's plan cells the second must cover to be compared.
MIN_OVERLAP = 0.05
#: The level of detection, in spreads of the difference.
LOD_SPREADS = 3.0
#: Cells a change's area is grown by before its volume is summed.
MARGIN_CELLS = 2
#: Changes are looked for this many cells inside the plan both surveys cover.
EDGE_CELLS = 10


@dataclass
class ChangeResult:
    difference: Path
    picture: Path
    report: Path
    registration: dict
    units: str
    gsd: float
    threshold: float
    spread: float
    median_unchanged: float
    first_compared: float
    second_compared: float
    regions: list[dict] = field(default_factory=list)
    plan: dict = field(default_factory=dict)  # the grid: size, upper_left, axes
    seconds: float = 0.0

    @property
    def gained(self) -> float:
        return sum(r["volume"] for r in self.regions if r["volume"] > 0)

    @property
    def lost(self) -> float:
        return -sum(r["volume"] for r in self.regions if r["volume"] < 0)

    def summary(self) -> dict:
        return {"difference": str(self.difference), "picture": str(self.picture),
                "report": str(self.report), "registration": self.registration,
                "units": self.units, "gsd": self.gsd, "threshold": self.threshold,
                "spread": self.spread, "median_unchanged": self.median_unchanged,
                "first_compared": round(self.first_compared, 4),
                "second_compared": round(self.second_compared, 4),
                "gained": self.gained, "lost": self.lost, "regions": self.regions,
                **self.plan, "seconds": round(self.seconds, 3)}


@progress.logged("change")
def change(ws: Workspace, first: Workspace, opts: ChangeOptions | None = None, *,
           executor: Executor | None = None) -> ChangeResult:
    """The ``change`` stage: survey ``ws`` against the ``first`` survey of its site (see the
    module docstring).

    Raises
    ------
    WorkspaceError
        Either survey has no sparse model, or ``first`` is ``ws``.
    TooFewMatchesError
        The surveys cannot be registered, overlap too little, or do not show one site.
    """
    opts = opts or ChangeOptions()
    start = time.perf_counter()
    paths = ws.change_paths(first)
    rec_a, rec_b = _model(first), _model(ws)
    gsd_a = implied_gsd(rec_a)
    reg = _register(ws, rec_b, first, rec_a, opts, gsd_a, executor)
    (xyz_a, rgb_a, kind_a), (xyz_b, rgb_b, kind_b) = _cloud(first, rec_a), _cloud(ws, rec_b)
    if kind_a != kind_b:
        log.warning("change: the first survey's %s cloud against this one's %s cloud: their "
                    "cells' highest points differ in kind ('cmapsfm dense' on the other)",
                    kind_a, kind_b)
    reg = register.refine(reg, xyz_b, xyz_a, gsd_a)
    xyz_b = reg.move.points(xyz_b)
    frame = plan_axes(first, rec_a)
    grid = plan_grid(xyz_a, frame, opts.gsd or 2 * gsd_a, OrthoOptions().max_size)
    _, height_a, filled_a = fill_holes(*rasterize(xyz_a, rgb_a, frame, grid), opts.fill)
    _, height_b, filled_b = fill_holes(*rasterize(xyz_b, rgb_b, frame, grid), opts.fill)
    both = filled_a & filled_b
    first_compared = float(both.sum() / max(filled_a.sum(), 1))
    second_compared = float(both.sum() / max(filled_b.sum(), 1))
    if first_compared < MIN_OVERLAP:
        raise TooFewMatchesError(
            f"the second survey covers {100 * first_compared:.1f}% of the first's plan once "
            f"registered ({reg.method}), need {100 * MIN_OVERLAP:g}%: nothing to compare")
    difference = np.where(both, height_b - height_a, np.nan).astype(np.float32)
    measured = _measure(difference, both, grid.cell, opts)
    unit, offset = units(first), plan_offset(first)
    corner = (grid.corner[0] + offset[0], grid.corner[1] + offset[1])  # in the CRS, 64 bits
    regions = _locate(measured.pop("areas"), measured.pop("at_edge"), difference,
                      replace(grid, corner=corner))
    write_geotiff(paths.difference, difference, cell=grid.cell, corner=corner, units=unit,
                  nodata=float("nan"), tags={"what": "second survey's height less the first's"},
                  crs=crs(first))
    write_image(paths.picture, picture(difference, height_a, filled_a, grid.cell,
                                       measured["threshold"]))
    result = ChangeResult(paths.difference, paths.picture, paths.report,
                          reg.summary(gsd_a) | {"first": str(first.root)}, unit, grid.cell,
                          measured["threshold"], measured["spread"], measured["median"],
                          first_compared, second_compared, regions,
                          {"clouds": {"first": kind_a, "second": kind_b},
                           "size": [grid.width, grid.height], "upper_left": list(corner),
                           "axes": {"x": frame.right.tolist(), "y": frame.forward.tolist(),
                                    "up": frame.up.tolist()}})
    result.seconds = time.perf_counter() - start
    atomic.write_json(paths.report, result.summary())
    return result


def _model(ws: Workspace):
    models = read_models(ws.models())
    if not models:
        raise WorkspaceError("no sparse model to compare: run 'cmapsfm reconstruct' first",
                             ws.sparse_model_dir(0))
    return models[0]


def _register(ws: Workspace, rec_b, first: Workspace, rec_a, opts: ChangeOptions,
              gsd: float, executor: Executor | None) -> register.Registration:
    """By markers when asked, else by the control points both were fitted to, else by the
    surveys' features."""
    if opts.markers:
        return register.by_markers(rec_b, ws.source, rec_a, first.source, opts.markers, gsd,
                                   executor)
    fitted = [atomic.read_json(w.scale_report) for w in (first, ws)]
    if all(f.get("georeferenced") and not f.get("pending") for f in fitted) and \
            fitted[0].get("crs", "") == fitted[1].get("crs", ""):
        return register.identity(len(fitted[1].get("control", {}).get("points", {})),
                                 plan_offset(ws) - plan_offset(first))
    return register.by_features(rec_b, ws.database_path, rec_a, first.database_path, gsd)


def _cloud(ws: Workspace, rec) -> tuple[np.ndarray, np.ndarray, str]:
    """The dense cloud when there is one, else the sparse model's points; and which."""
    fused = ws.dense_paths.fused
    return (*ply.read_cloud(fused), "dense") if fused.exists() else (*points_of(rec), "sparse")


def _measure(difference: np.ndarray, both: np.ndarray, cell: float, opts: ChangeOptions
             ) -> dict:
    """The difference's spread and median on the compared plan, the level of detection and the
    areas of change (a label image: > 0 gained, < 0 lost)."""
    import cv2
    from scipy.ndimage import median_filter

    values = difference[both]
    median = float(np.median(values))
    spread = float(1.4826 * np.median(np.abs(values - median)))
    threshold = opts.threshold or max(LOD_SPREADS * spread, cell)
    smooth = median_filter(np.nan_to_num(difference, nan=0.0), size=5)
    areas = np.zeros(difference.shape, np.int32)
    grow = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * MARGIN_CELLS + 1,) * 2)
    # a survey's ground thins out and its holes are filled towards its edge: changes are
    # found inside it
    edge = np.ones((2 * EDGE_CELLS + 1,) * 2, np.uint8)
    covered = cv2.morphologyEx(both.astype(np.uint8), cv2.MORPH_CLOSE, edge)  # holes shut
    inside = both & cv2.erode(covered, edge, borderValue=0).astype(bool)
    # where the search stops: a change that reaches it goes on into ground not compared
    rim = inside & ~cv2.erode(inside.astype(np.uint8), np.ones((3, 3), np.uint8),
                              borderValue=0).astype(bool)
    count, at_edge = 0, set()
    for sign in (1, -1):
        passing = (inside & (sign * smooth > threshold)).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(passing, connectivity=8)
        for k in range(1, n):
            if stats[k, cv2.CC_STAT_AREA] < opts.min_cells:
                continue
            count += 1
            core = labels == k
            area = cv2.dilate(core.astype(np.uint8), grow).astype(bool) & both
            areas[area & (areas == 0)] = sign * count
            if (core & rim).any():
                at_edge.add(sign * count)
    unchanged = both & (areas == 0)
    return {"median": float(np.median(difference[unchanged])) if unchanged.any() else median,
            "spread": spread, "threshold": float(threshold), "areas": areas,
            "at_edge": at_edge}


def _locate(areas: np.ndarray, at_edge: set[int], difference: np.ndarray, grid: Grid
            ) -> list[dict]:
    """Each area of change: its volume (signed), area, largest height difference, centre in
    the plan's coordinates (the GeoTIFF's), and whether it reaches the edge of the ground
    searched (``at_edge``: only its compared part counted); largest change first."""
    out = []
    for label in sorted(set(np.unique(areas)) - {0}):
        rows, cols = np.nonzero(areas == label)
        volume = float(np.nansum(difference[rows, cols])) * grid.cell ** 2
        x = grid.corner[0] + (cols.mean() + 0.5) * grid.cell
        y = grid.corner[1] - (rows.mean() + 0.5) * grid.cell
        out.append({"kind": "gained" if label > 0 else "lost", "volume": volume,
                    "area": len(rows) * grid.cell ** 2, "plan_xy": [x, y],
                    "peak": float(np.nanmax(np.abs(difference[rows, cols]))),
                    "at_edge": label in at_edge})
    return sorted(out, key=lambda r: -abs(r["volume"]))


def picture(difference: np.ndarray, height: np.ndarray, filled: np.ndarray, cell: float,
            threshold: float) -> np.ndarray:
    """The first survey's hillshade in grey, the difference over it where it passes
    ``threshold`` (blue lost, red gained, full colour at four times the threshold), empty
    cells white: ``(H, W, 3)`` uint8."""
    shade = 0.25 + 0.6 * hillshade(np.where(filled, height, np.nan), cell)
    image = np.repeat((shade * 255)[..., None], 3, axis=2)
    level = np.clip(np.nan_to_num(difference) / (4 * threshold), -1, 1)
    strength = np.where(np.abs(np.nan_to_num(difference)) > threshold, np.abs(level), 0)[..., None]
    colour = np.where((level > 0)[..., None], [215.0, 48, 39], [49.0, 54, 149])
    image = image * (1 - strength) + colour * strength
    image[~filled] = 255
    return image.astype(np.uint8)
