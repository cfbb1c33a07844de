"""What a survey delivers, against a simulation's truth (``cmapsfm simulate``'s ``truth/``).

Each measure follows the similarity that takes the model's camera centres onto the true ones
(Umeyama, as for the cameras' own errors), so it is in metres and in ground sampling
distances (GSD, the survey's nominal pixel on the floor):

- the dense cloud's **accuracy** (the share of its points within tau of the true surface) and
  **completeness** (the share of the true surface over the plot within tau of a point), as
  ETH3D and DTU report them, at tau = 2 and 5 GSD;
- the **height map**'s error: each filled cell of ``ortho/height.tif`` as a point, its height
  against the true surface's under it (RMSE, median), over the plot;
- the **orthomosaic**'s geolocation error: the true albedo sampled where the orthomosaic says
  each cell lies, against the orthomosaic, tile by tile (phase correlation on local contrast,
  which the water's colour does not change): the median shift.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..core import atomic, ply
from ..core.workspace import TruthPaths, Workspace
from ..model.groundtruth import load_ground_truth, model_poses, similarity
from ..model.sparse import read_models
from ..simulate.seafloor import Seafloor
from ..simulate.truth import read_albedo, read_height
from .scale import plan_offset

#: Distances (in GSD) the cloud is scored at.
TAUS = (2, 5)
#: Orthomosaic tiles (cells a side) the shift is measured on, and the share of a tile that must
#: be filled.
TILE, TILE_FILLED = 64, 0.9
#: A tile pair whose correlation leaves more than this share of the signal unexplained is not
#: measured (scikit-image's translation-invariant error, 0: identical, 1: unrelated).
MAX_ERROR = 0.95


def survey_accuracy(ws: Workspace, truth: Path) -> dict:
    """The cloud, height map and orthomosaic of ``ws``'s model 0 against ``truth`` (a
    simulation's ``truth/``); ``{}`` when it is not one or the model has under 3 of its
    cameras. Sections whose output is missing are left out."""
    truth = TruthPaths(truth)
    if not truth.is_truth:
        return {}
    models = read_models(ws.models())
    if not models:
        return {}
    est, true = model_poses(models[0]), load_ground_truth(truth.root)
    names = sorted(set(est) & set(true))
    if len(names) < 3:
        return {}
    s, rot, t = similarity(np.array([est[n].C for n in names]),
                           np.array([true[n].C for n in names]))

    def to_truth(points: np.ndarray) -> np.ndarray:
        return s * points @ rot.T + t

    survey = atomic.read_json(truth.manifest)
    floor = read_height(truth.height)
    gsd = float(survey["gsd_m"])
    out: dict = {"gsd_m": gsd, "scale": s}
    if ws.dense_paths.fused.exists():
        cloud = to_truth(ply.read_cloud(ws.dense_paths.fused)[0])
        out["cloud"] = cloud_scores(cloud, floor, survey["plot"], gsd)
    plan = _plan_points(ws)
    if plan is not None:
        cells, level, colour, cell_m = plan[0], plan[1], plan[2], plan[3] * s
        points = to_truth(cells.reshape(-1, 3)).reshape(cells.shape)
        where = to_truth(level.reshape(-1, 3)).reshape(cells.shape)  # empty cells too
        out["height"] = height_error(points, where, floor, survey["plot"], gsd)
        out["ortho"] = geolocation_error(points, colour, truth, floor, survey["plot"], gsd,
                                         cell_m)
    return out


def _inside(xy: np.ndarray, plot: list[float]) -> np.ndarray:
    x_min, y_min, x_max, y_max = plot
    if y_max - y_min < 1e-9:  # a transect: a strip a metre wide along it
        y_min, y_max = y_min - 0.5, y_max + 0.5
    return (xy[..., 0] >= x_min) & (xy[..., 0] <= x_max) & (xy[..., 1] >= y_min) \
        & (xy[..., 1] <= y_max)


def cloud_scores(cloud: np.ndarray, floor: Seafloor, plot: list[float], gsd: float,
                 samples: int = 400_000) -> dict:
    """Accuracy and completeness of ``cloud`` ``(N, 3)`` (truth frame, metres) at each tau
    of :data:`TAUS` GSD: distances to the true mesh, and from up to ``samples`` of its grid
    points over the plot to the cloud."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    scene = floor.raycasting_scene()
    vertices, _ = floor.mesh()
    near = cloud[_inside(cloud, plot)] if len(cloud) else cloud
    to_surface = scene.compute_distance(o3d.core.Tensor(near.astype(np.float32))).numpy() \
        if len(near) else np.zeros(0)
    grid = vertices[_inside(vertices, plot)]
    grid = grid[np.linspace(0, len(grid) - 1, min(samples, len(grid))).astype(int)]
    to_cloud = cKDTree(near).query(grid)[0] if len(near) else np.full(len(grid), np.inf)
    scores = {"points": int(len(cloud)), "points_over_plot": int(len(near))}
    for tau in TAUS:
        accuracy = float((to_surface <= tau * gsd).mean()) if len(near) else 0.0
        completeness = float((to_cloud <= tau * gsd).mean())
        scores[f"accuracy_{tau}gsd"] = round(accuracy, 4)
        scores[f"completeness_{tau}gsd"] = round(completeness, 4)
    scores["median_distance_gsd"] = round(float(np.median(to_surface)) / gsd, 3) \
        if len(near) else None
    return scores


def _plan_points(ws: Workspace) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """The site plan's filled cells as model points ``(H, W, 3)`` (NaN where empty), every
    cell at the plan's median height (the same shape), its colours ``(H, W, 3)`` uint8 and
    its cell size; ``None`` without a plan. Read from the GeoTIFFs, as a GIS reads them: their
    own transform places each cell."""
    import rasterio

    info_path = ws.ortho_file("ortho.json")
    if not info_path.exists():
        return None
    info = atomic.read_json(info_path)
    with rasterio.open(ws.ortho_file("height.tif")) as src:
        height = src.read(1).astype(np.float64)
        t = src.transform
    with rasterio.open(ws.ortho_file("orthomosaic.tif")) as src:
        mosaic = np.moveaxis(src.read([1, 2, 3]), 0, -1)
    rows, cols = height.shape
    gsd = float(t.a)
    offset = plan_offset(ws)  # the GeoTIFFs' frame less the model's: control points' origin
    x = t.c - offset[0] + (np.arange(cols) + 0.5) * gsd
    y = t.f - offset[1] - (np.arange(rows) + 0.5) * gsd
    height -= offset[2]
    axes = {k: np.asarray(v) for k, v in info["axes"].items()}
    plane = x[None, :, None] * axes["x"] + y[:, None, None] * axes["y"]
    level = np.nanmedian(height) if np.isfinite(height).any() else 0.0
    return plane + height[..., None] * axes["up"], plane + level * axes["up"], mosaic, gsd


def height_error(points: np.ndarray, where: np.ndarray, floor: Seafloor, plot: list[float],
                 gsd: float) -> dict:
    """The plan's heights against the true surface's at the same place, over the plot:
    ``points`` its filled cells (NaN where empty), ``where`` every cell at the plan's median
    height (which cells lie over the plot)."""
    filled = np.isfinite(points[..., 2]) & _inside(points, plot)
    p = points[filled]
    error = p[:, 2] - floor.height_at(p[:, 0], p[:, 1]) if len(p) else np.zeros(0)
    plot_cells = _inside(where, plot)
    rmse = float(np.sqrt(np.mean(error ** 2))) if len(p) else None
    return {"cells": int(filled.sum()),
            "coverage": round(float(filled.sum() / max(plot_cells.sum(), 1)), 4),
            "rmse_m": rmse, "rmse_gsd": round(rmse / gsd, 3) if len(p) else None,
            "median_gsd": round(float(np.median(error)) / gsd, 3) if len(p) else None,
            "median_abs_gsd": round(float(np.median(np.abs(error))) / gsd, 3)
            if len(p) else None}


def geolocation_error(points: np.ndarray, colour: np.ndarray, truth: TruthPaths,
                      floor: Seafloor, plot: list[float], gsd: float, cell_m: float) -> dict:
    """The orthomosaic against the true albedo sampled where its cells lie: the median
    shift (in GSD) over its tiles that are filled and textured enough to correlate."""
    albedo, texel, x0, y0 = read_albedo(truth)
    albedo = _gray(albedo)
    tx = ty = texel
    if texel < cell_m:  # the albedo averaged down to the plan's cells first, not aliased
        rows, cols = albedo.shape
        albedo = cv2.resize(albedo, (max(1, round(cols * texel / cell_m)),
                                     max(1, round(rows * texel / cell_m))),
                            interpolation=cv2.INTER_AREA)
        # the texels as resized: whole pixels over the same extent, a little off cell_m
        tx, ty = texel * cols / albedo.shape[1], texel * rows / albedo.shape[0]
        x0, y0 = x0 - texel / 2 + tx / 2, y0 - texel / 2 + ty / 2
    filled = np.isfinite(points[..., 2])
    map_x = np.where(filled, (points[..., 0] - x0) / tx, -1).astype(np.float32)
    map_y = np.where(filled, (points[..., 1] - y0) / ty, -1).astype(np.float32)
    expected = cv2.remap(albedo, map_x, map_y, cv2.INTER_LINEAR, borderValue=0)
    seen = _gray(colour)
    usable = filled & _inside(points, plot)
    shifts = []
    rows, cols = usable.shape
    for r in range(0, rows - TILE + 1, TILE // 2):
        for c in range(0, cols - TILE + 1, TILE // 2):
            if usable[r:r + TILE, c:c + TILE].mean() < TILE_FILLED:
                continue
            shift = _shift(*(_contrast(im[r:r + TILE, c:c + TILE]) for im in
                             (expected, seen)))
            if shift is not None:
                shifts.append(np.hypot(*shift))
    if not shifts:
        return {"tiles": 0, "median_shift_gsd": None}
    return {"tiles": len(shifts), "cell_m": cell_m,
            "median_shift_gsd": round(float(np.median(shifts)) * cell_m / gsd, 3),
            "max_shift_gsd": round(float(np.max(shifts)) * cell_m / gsd, 3)}


def _shift(a: np.ndarray, b: np.ndarray) -> tuple[float, float] | None:
    """How far ``b`` lies from ``a`` (cells), by phase correlation upsampled 20 times about
    its peak (Guizar-Sicairos et al. 2008; OpenCV's own estimate is pulled towards whole
    cells); ``None`` where the tiles hardly correlate."""
    from skimage.registration import phase_cross_correlation

    window = cv2.createHanningWindow(a.shape[::-1], cv2.CV_64F)
    shift, error, _ = phase_cross_correlation(a * window, b * window, upsample_factor=20,
                                              normalization=None)
    return None if error > MAX_ERROR else (float(shift[1]), float(shift[0]))


def _gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_RGB2GRAY) \
        .astype(np.float32)


def _contrast(tile: np.ndarray) -> np.ndarray:
    """Local contrast: the tile less its blur, over its spread (float64, as phase correlation
    takes it)."""
    tile = tile.astype(np.float64)
    detail = tile - cv2.GaussianBlur(tile, (0, 0), 8)
    return detail / max(float(detail.std()), 1e-9)
