"""``ortho``: a site plan, looking straight down the model's up: an orthomosaic and a height map.

Up is the model's frame (:func:`cmapsfm.model.frame.frame_of`: the normal of the plane the
cameras move over, else the scene's floor), as the page's views have it; the plan's x is the
frame's ``right``, its y ``forward`` (north, up in the picture), its height ``up``. Each cell
takes the colour and height of its highest point (what a camera straight above would see), from
the dense cloud when there is one, else the sparse model's points; empty cells within ``fill``
cells of a filled one take the nearest filled cell's colour and height, the rest
stay empty (transparent, height 0 = no data).

Writes ``WS/ortho/``: for GIS tools, ``orthomosaic.tif`` (RGB with an alpha band) and
``height.tif`` (float32 heights, NaN = no data), Cloud-Optimized GeoTIFFs in the plan's local
engineering CRS (:mod:`cmapsfm.core.geotiff`); for the page, ``orthomosaic.png`` (RGBA) and
``height.png`` (16-bit, 1..65535 spanning the heights ``ortho.json`` gives, 0 = no data) with a
world file beside each (``.pgw``), and ``preview.png`` (hillshade tinted by height, with a scale
bar); and ``ortho.json`` (the frame's axes in model coordinates, the ground sampling distance,
the units: metres once ``cmapsfm scale`` has run).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core import atomic, ply, progress
from ..core.errors import WorkspaceError
from ..core.geotiff import world_file, write_geotiff
from ..core.options import OrthoOptions
from ..core.workspace import Workspace
from ..image.imageio import write_image
from ..model.frame import Frame, points_of
from ..model.sparse import read_models
from .scale import crs as plan_crs
from .scale import plan_axes, plan_offset
from .scale import units as model_units

#: Percentiles of the plan's extent: stray points far out do not make an empty plan.
EXTENT_PERCENTILES = (0.5, 99.5)
#: The sun of the hillshade: azimuth (degrees clockwise from the plan's north) and altitude.
SUN_AZIMUTH, SUN_ALTITUDE = 315.0, 45.0


@dataclass
class OrthoResult:
    orthomosaic: Path
    height_map: Path
    geotiffs: tuple[Path, Path]
    preview: Path
    gsd: float
    units: str
    width: int
    height: int
    points: int
    source: str
    coverage: float
    seconds: float

    def summary(self) -> dict:
        return {"orthomosaic": str(self.orthomosaic), "height_map": str(self.height_map),
                "geotiffs": [str(p) for p in self.geotiffs],
                "preview": str(self.preview), "gsd": self.gsd, "units": self.units,
                "size": [self.width, self.height], "points": self.points,
                "source": self.source, "coverage": round(self.coverage, 4),
                "seconds": round(self.seconds, 3)}


def implied_gsd(rec) -> float:
    """What the images resolve at the scene: the median over the registered views of their
    points' median depth over the focal length (model units per pixel)."""
    per_view = []
    for image_id in rec.reg_image_ids():
        image = rec.image(image_id)
        ids = [p.point3D_id for p in image.points2D if p.has_point3D()]
        if not ids:
            continue
        pose = image.cam_from_world().matrix()
        xyz = np.array([rec.point3D(i).xyz for i in ids])
        depth = xyz @ pose[:, :3].T[:, 2] + pose[2, 3]
        per_view.append(np.median(depth[depth > 0]) / rec.camera(image.camera_id)
                        .mean_focal_length() if (depth > 0).any() else np.nan)
    per_view = [g for g in per_view if np.isfinite(g)]
    if not per_view:
        raise WorkspaceError("the model has no points in front of its cameras to size a plan")
    return float(np.median(per_view))


@dataclass(frozen=True)
class Grid:
    """A plan's cells: ``cell`` wide, the upper-left corner at plan ``(x, y)`` =
    ``corner``, ``width`` x ``height`` cells."""

    corner: tuple[float, float]
    cell: float
    width: int
    height: int


def plan_grid(xyz: np.ndarray, frame: Frame, gsd: float, max_size: int) -> Grid:
    """The grid over ``xyz``'s plan extent (its :data:`EXTENT_PERCENTILES`, two cells
    around), ``gsd`` wide cells coarsened so that no side exceeds ``max_size``.

    Parameters
    ----------
    xyz : ndarray, (N, 3) float, model coordinates, N >= 1
    frame : the plan's axes
    gsd : float > 0, cell size in model units
    max_size : int >= 16
    """
    if xyz.ndim != 2 or xyz.shape[1] != 3 or not len(xyz):
        raise ValueError(f"need (N, 3) points with N >= 1, got {xyz.shape}")
    if not gsd > 0 or max_size < 16:
        raise ValueError(f"need gsd > 0 and max_size >= 16, got {gsd}, {max_size}")
    plan = np.column_stack([xyz @ frame.right, xyz @ frame.forward])
    lo = np.percentile(plan, EXTENT_PERCENTILES[0], axis=0)
    hi = np.percentile(plan, EXTENT_PERCENTILES[1], axis=0)
    gsd = max(gsd, float((hi - lo).max()) / (max_size - 4))
    lo, hi = lo - 2 * gsd, hi + 2 * gsd
    width, height = (np.ceil((hi - lo) / gsd).astype(int) + 1)
    return Grid((float(lo[0]), float(hi[1])), gsd, int(width), int(height))


def rasterize(xyz: np.ndarray, rgb: np.ndarray, frame: Frame, grid: Grid
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The highest point's colour and height in each cell of ``grid``.

    Parameters
    ----------
    xyz : ndarray, (N, 3) float, model coordinates
    rgb : ndarray, (N, 3) uint8
    frame : the plan's axes

    Returns
    -------
    colour (H, W, 3) uint8, height (H, W) float32 (NaN where empty), filled (H, W) bool.
    """
    if xyz.ndim != 2 or xyz.shape[1] != 3 or len(xyz) != len(rgb):
        raise ValueError(f"need (N, 3) points and their colours, got {xyz.shape}, {rgb.shape}")
    x, y, h = xyz @ frame.right, xyz @ frame.forward, xyz @ frame.up
    col = np.floor((x - grid.corner[0]) / grid.cell).astype(np.int64)
    row = np.floor((grid.corner[1] - y) / grid.cell).astype(np.int64)
    inside = (col >= 0) & (col < grid.width) & (row >= 0) & (row < grid.height)
    order = np.argsort(h[inside], kind="stable")  # the highest written last: it wins
    col, row = col[inside][order], row[inside][order]
    colour = np.zeros((grid.height, grid.width, 3), np.uint8)
    heights = np.full((grid.height, grid.width), np.nan, np.float32)
    colour[row, col] = rgb[inside][order]
    heights[row, col] = h[inside][order]
    return colour, heights, np.isfinite(heights)


def fill_holes(colour: np.ndarray, heights: np.ndarray, filled: np.ndarray, cells: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Empty cells within ``cells`` of a filled one take the colour and height of the nearest
    filled cell (no value is made up between them)."""
    if cells <= 0:
        return colour, heights, filled
    (colour, heights), filled = nearest_fill((colour, heights), filled, cells)
    return colour, heights, filled


def nearest_fill(values: tuple[np.ndarray, ...], filled: np.ndarray, within: float = np.inf
                 ) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """Each of ``values`` (arrays of ``filled``'s shape, then any channels) with the cells not
    ``filled`` but within ``within`` cells of one set to the nearest filled cell's value;
    copies, and the mask of the cells that now hold a value."""
    import cv2

    if filled.all() or not filled.any():
        return values, filled
    distance, label = cv2.distanceTransformWithLabels(
        (~filled).astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    holes = ~filled & (distance <= within)
    rows, cols = np.nonzero(filled)  # the labels number the filled cells in this order
    nearest = label[holes] - 1
    out = []
    for value in values:
        value = value.copy()
        value[holes] = value[rows[nearest], cols[nearest]]
        out.append(value)
    return tuple(out), filled | holes


def hillshade(heights: np.ndarray, gsd: float) -> np.ndarray:
    """Shading in [0, 1] of a height map (NaN: empty, shaded flat) lit from the north-west."""
    z = np.where(np.isfinite(heights), heights, np.nanmedian(heights)).astype(np.float64)
    dz_dy, dz_dx = np.gradient(z, gsd)
    dz_dy = -dz_dy  # rows run south
    slope = np.arctan(np.hypot(dz_dx, dz_dy))
    aspect = np.arctan2(dz_dy, -dz_dx)
    azimuth, altitude = np.radians(360.0 - SUN_AZIMUTH + 90.0), np.radians(SUN_ALTITUDE)
    shade = (np.sin(altitude) * np.cos(slope)
             + np.cos(altitude) * np.sin(slope) * np.cos(azimuth - aspect))
    return np.clip(shade, 0, 1)


def scale_bar_length(width_units: float) -> float:
    """A round length (1, 2 or 5 x 10^k) near a fifth of the plan's width."""
    target = width_units / 5
    power = 10 ** np.floor(np.log10(target))
    return float(max((m * power for m in (1, 2, 5) if m * power <= target), default=power))


def preview(heights: np.ndarray, filled: np.ndarray, gsd: float, units: str) -> np.ndarray:
    """The hillshade tinted by height (turbo: low blue, high red), empty cells white, with a
    scale bar in the lower left: (H, W, 3) uint8."""
    import cv2

    shade = hillshade(heights, gsd)
    lo, hi = (np.nanpercentile(heights, [1, 99]) if filled.any() else (0.0, 1.0))
    level = np.clip((np.nan_to_num(heights, nan=lo) - lo) / max(hi - lo, 1e-12), 0, 1)
    tint = cv2.applyColorMap((level * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
    image = (tint * (0.35 + 0.65 * shade[..., None])).astype(np.uint8)
    image[~filled] = 255
    h, w = image.shape[:2]
    length = scale_bar_length(w * gsd)
    pixels = max(1, int(round(length / gsd)))
    thick = max(2, h // 150)
    x0, y0 = max(4, w // 40), h - max(6, h // 30)
    cv2.rectangle(image, (x0, y0 - thick), (x0 + pixels, y0), (0, 0, 0), -1)
    cv2.putText(image, f"{length:g} {units}", (x0, y0 - 3 * thick), cv2.FONT_HERSHEY_SIMPLEX,
                max(0.4, h / 900), (0, 0, 0), max(1, thick // 2), cv2.LINE_AA)
    return image


@progress.logged("ortho")
def ortho(ws: Workspace, opts: OrthoOptions | None = None) -> OrthoResult:
    """The ``ortho`` stage: the site plan of model 0 (see the module docstring).

    Raises
    ------
    WorkspaceError
        No sparse model; ``--source dense`` without a dense cloud.
    """
    opts = opts or OrthoOptions()
    start = time.perf_counter()
    models = read_models(ws.models())
    if not models:
        raise WorkspaceError("no sparse model to make a plan of: run 'cmapsfm reconstruct' "
                             "first", ws.sparse_model_dir(0))
    rec = models[0]
    sparse, sparse_rgb = points_of(rec)
    fused = ws.dense_paths.fused
    source = "dense" if opts.source == "dense" or (opts.source == "auto" and fused.exists()) \
        else "sparse"
    if source == "dense":
        if not fused.exists():
            raise WorkspaceError("no dense cloud: run 'cmapsfm dense' first, or --source "
                                 "sparse", fused)
        xyz, rgb = ply.read_cloud(fused)
    else:
        xyz, rgb = sparse, sparse_rgb
    if not len(xyz):
        raise WorkspaceError(f"the {source} cloud has no points to make a plan of")
    frame = plan_axes(ws, rec)
    gsd = opts.gsd or implied_gsd(rec)
    grid = plan_grid(xyz, frame, gsd, opts.max_size)
    offset = plan_offset(ws)  # the control points' frame's origin, in 64 bits
    corner, gsd = (grid.corner[0] + offset[0], grid.corner[1] + offset[1]), grid.cell
    colour, heights, filled = fill_holes(*rasterize(xyz, rgb, frame, grid), opts.fill)
    heights = heights + np.float32(offset[2])
    units = model_units(ws)
    lo, hi = (float(np.nanmin(heights)), float(np.nanmax(heights))) if filled.any() \
        else (0.0, 0.0)
    levels = np.where(filled, 1 + np.round((np.nan_to_num(heights, nan=lo) - lo)
                                           / max(hi - lo, 1e-12) * 65534), 0).astype(np.uint16)
    rgba = np.dstack([colour, np.where(filled, 255, 0).astype(np.uint8)])
    tag, crs = {"source": f"cmapsfm ortho, {source} cloud"}, plan_crs(ws)
    write_geotiff(ws.ortho_file("orthomosaic.tif"), rgba, cell=gsd, corner=corner, units=units,
                  alpha=True, tags=tag, crs=crs)
    write_geotiff(ws.ortho_file("height.tif"), heights, cell=gsd, corner=corner, units=units,
                  nodata=float("nan"), tags=tag, crs=crs)
    write_image(ws.ortho_file("orthomosaic.png"), rgba)
    write_image(ws.ortho_file("height.png"), levels)
    for name in ("orthomosaic.pgw", "height.pgw"):
        atomic.write_text(ws.ortho_file(name), world_file(gsd, corner))
    write_image(ws.ortho_file("preview.png"), preview(heights, filled, gsd,
                                                      "m" if units == "m" else "units"))
    h, w = filled.shape
    atomic.write_json(ws.ortho_file("ortho.json"), {
        "gsd": gsd, "units": units, "size": [w, h], "source": source, "points": len(xyz),
        "upper_left": list(corner), "height_range": [lo, hi],
        "axes": {"x": frame.right.tolist(), "y": frame.forward.tolist(),
                 "up": frame.up.tolist()},
        "coverage": float(filled.mean())})
    return OrthoResult(ws.ortho_file("orthomosaic.png"), ws.ortho_file("height.png"),
                       (ws.ortho_file("orthomosaic.tif"), ws.ortho_file("height.tif")),
                       ws.ortho_file("preview.png"), gsd, units, w, h, len(xyz), source,
                       float(filled.mean()), time.perf_counter() - start)
