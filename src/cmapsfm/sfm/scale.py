"""True scale: a monocular model's units made metres by markers of known size or a known length.

``--markers DICT --marker-size S``: ArUco or AprilTag markers (OpenCV's ``cv2.aruco``) are
found in the ORIGINAL image of every registered view; each corner seen in two or more views is
triangulated through the model's cameras (linear least squares on the undistorted rays), and
kept if it reprojects within :data:`MAX_REPROJECTION_PX` in every view. Each marker with its
four corners gives four side lengths; the factor is ``S`` over their median, and the residual
is their spread after scaling (standard deviation over ``S``), which says how far the scale can
be trusted. ``--distance 'IMG:X,Y IMG:X,Y METRES'``: each end is the model's point whose
observation in ``IMG`` lies nearest the pixel ``(X, Y)`` of the original image (within
:data:`NEAREST_PX`), and the factor makes the two points ``METRES`` apart.

The factor scales every model in ``sparse/`` about the origin (a similarity: cameras, points
and their colours kept), the dense workspace's undistorted model, fused cloud, mesh and
textured mesh (OBJ and GLB), so
every later output (exports, the page, ``ortho``) is in metres; ``reports/scale.json`` records
how. The depth maps are not rescaled: a later ``dense`` computes them again from the scaled
model. A second call measures the scaled model again: with the same markers its factor is 1.
"""

from __future__ import annotations

import logging
import re
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..core import atomic, meshes, ply, progress
from ..core.colmap import pycolmap
from ..core.errors import InputError, OptionsError, WorkspaceError
from ..core.executor import Executor, using
from ..core.options import ScaleOptions
from ..core.workspace import Workspace
from ..image.imageio import read_image
from .mapping import read_models, write_models

log = logging.getLogger(__name__)

#: A triangulated corner is kept only if it reprojects this close in every view that saw it.
MAX_REPROJECTION_PX = 2.0
#: How far from the given pixel the observation of a ``--distance`` end may lie.
NEAREST_PX = 8.0


@dataclass
class ScaleResult:
    """The factor applied (metres per old model unit), how it was measured, and the files
    rescaled."""

    factor: float
    method: str
    lengths: int
    residual: float
    markers: dict[int, dict] = field(default_factory=dict)
    rescaled: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def summary(self) -> dict:
        out = asdict(self)
        out["markers"] = {str(k): v for k, v in self.markers.items()}
        out["seconds"] = round(self.seconds, 3)
        return out


# -- finding markers and triangulating them -------------------------------------------------------
def marker_dictionary(name: str):
    """OpenCV's predefined dictionary ``name`` (``DICT_4X4_50``, ``4x4_50``, ``APRILTAG_36h11``)."""
    import cv2

    key = "DICT_" + re.sub(r"^DICT_", "", name.strip(), flags=re.IGNORECASE).upper()
    if not hasattr(cv2.aruco, key):
        known = sorted({n[5:] for n in dir(cv2.aruco) if n.startswith("DICT_") and
                        n.upper() == n})
        raise OptionsError(f"unknown marker dictionary {name!r} (known: {', '.join(known)})")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, key))


def detect_markers(image: np.ndarray, dictionary) -> dict[int, np.ndarray]:
    """``{marker id: (4, 2) corners}`` found in ``image`` (H x W x 3 or H x W, uint8), in
    COLMAP's pixel convention (the first pixel's centre at (0.5, 0.5)), corner order as
    OpenCV gives it (top-left, top-right, bottom-right, bottom-left of the marker). A marker
    seen twice in one image (two printed copies) is left out: its corners are ambiguous."""
    import cv2

    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(f"need an H x W (x 3) uint8 image, got {image.dtype} {image.shape}")
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    # OpenCV 5's default (0.125 of the perimeter) drops a large marker whose border's inner
    # contour lies near its outer one, keeping the one that does not decode
    params.minMarkerDistanceRate = 0.05
    corners, ids, _ = cv2.aruco.ArucoDetector(dictionary, params).detectMarkers(gray)
    if ids is None:
        return {}
    ids = np.asarray(ids).ravel().tolist()
    luma = gray.astype(np.float32)
    return {i: refine_corners(luma, np.asarray(c, np.float64).reshape(4, 2)) + 0.5
            for i, c in zip(ids, corners) if ids.count(i) == 1}


#: Points sampled along each side of a marker, and how far across it (pixels) each looks.
EDGE_SAMPLES, EDGE_REACH = 24, 3.0


def refine_corners(gray: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """``corners`` (4 x 2, OpenCV's pixel centres) of a dark quadrilateral on a light ground,
    moved to where its sides cross half-way between dark and light: each side is a line
    fitted to those crossings, each corner the meeting of two sides. The detector's corners
    lie inside the square (its contour runs through the dark pixels, and corner refinement
    is biased inwards at a convex corner): on the test scene's 40-pixel markers its sides
    came out 0.7% short with OpenCV's subpixel refinement, 0.01% long with this."""
    import cv2

    lines = []
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        along = (b - a) / np.linalg.norm(b - a)
        out = np.array([along[1], -along[0]])  # OpenCV's corners run clockwise on screen
        if np.dot(out, a - corners.mean(0)) < 0:
            out = -out
        offsets = np.linspace(-EDGE_REACH, EDGE_REACH, 61)
        found = []
        for t in np.linspace(0.15, 0.85, EDGE_SAMPLES):
            p = a + t * (b - a)
            xy = (p[None] + offsets[:, None] * out[None]).astype(np.float32)
            profile = cv2.remap(gray, xy[:, 0][None], xy[:, 1][None], cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE)[0]
            level = (profile.min() + profile.max()) / 2
            above = np.nonzero(profile >= level)[0]
            if profile.max() - profile.min() < 10 or not len(above) or above[0] == 0:
                continue
            j = above[0]  # first light sample going out: the crossing is before it
            s = offsets[j - 1] + (level - profile[j - 1]) / (profile[j] - profile[j - 1]) * \
                (offsets[j] - offsets[j - 1])
            found.append(p + s * out)
        if len(found) < EDGE_SAMPLES // 2:
            return corners
        pts = np.asarray(found)
        centre = pts.mean(0)
        direction = np.linalg.svd(pts - centre)[2][0]
        lines.append((centre, direction))
    refined = []
    for k in range(4):  # corner k is where side k-1 meets side k
        (p1, d1), (p2, d2) = lines[k - 1], lines[k]
        t = np.linalg.solve(np.column_stack([d1, -d2]), p2 - p1)
        refined.append(p1 + t[0] * d1)
    refined = np.asarray(refined)
    return refined if np.abs(refined - corners).max() < EDGE_REACH else corners


def triangulate(rays: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """The point nearest, in the least-squares sense, to each view's ray: ``rays`` holds
    ``(P, xy)`` with ``P`` a 3 x 4 world-to-camera matrix and ``xy`` the point's undistorted
    normalised image coordinates in that view (the DLT)."""
    if len(rays) < 2:
        raise ValueError(f"need at least 2 views to triangulate, got {len(rays)}")
    rows = []
    for P, (x, y) in rays:
        rows += [x * P[2] - P[0], y * P[2] - P[1]]
    X = np.linalg.svd(np.asarray(rows))[2][-1]
    return X[:3] / X[3]


def _reprojection_px(camera, P: np.ndarray, X: np.ndarray, xy_px: np.ndarray) -> float:
    local = P[:, :3] @ X + P[:, 3]
    if local[2] <= 0:
        return np.inf
    return float(np.linalg.norm(camera.img_from_cam(local[None], False)[0] - xy_px))


@dataclass(frozen=True)
class FindMarkers:
    """The executor's task: the markers of ``dictionary`` in one original image."""

    images: Path
    dictionary: str

    def __call__(self, name: str) -> dict[int, np.ndarray]:
        return detect_markers(read_image(self.images / name), marker_dictionary(self.dictionary))


def marker_corners(rec, images: Path, dictionary: str, executor: Executor | None = None
                   ) -> dict[int, dict]:
    """Each marker seen in two or more registered views: ``{id: {"views": n, "corners":
    (4, 3) world points, NaN for a corner that did not triangulate}}``. The images are
    searched on ``executor`` (default: a local pool)."""
    seen: dict[int, list[tuple[int, np.ndarray]]] = {}
    registered = [rec.image(i) for i in sorted(rec.reg_image_ids())]
    with progress.bar("markers", len(registered)) as advance, using(executor) as pool:
        for outcome in pool.map(FindMarkers(images, dictionary), [im.name for im in registered]):
            for marker, corners in outcome.get().items():
                seen.setdefault(marker, []).append((registered[outcome.index].image_id, corners))
            advance(1)
    out = {}
    for marker, sightings in sorted(seen.items()):
        if len(sightings) < 2:
            continue
        world = np.full((4, 3), np.nan)
        for k in range(4):
            views = []
            for image_id, corners in sightings:
                image = rec.image(image_id)
                views.append((rec.camera(image.camera_id), image.cam_from_world().matrix(),
                              corners[k]))
            X = triangulate([(P, camera.cam_from_img(xy[None])[0]) for camera, P, xy in views])
            if all(_reprojection_px(c, P, X, xy) <= MAX_REPROJECTION_PX for c, P, xy in views):
                world[k] = X
        out[marker] = {"views": len(sightings), "corners": world}
    return out


def marker_sides(corners: dict[int, dict]) -> dict[int, list[float]]:
    """The four side lengths (model units) of each marker whose four corners triangulated."""
    return {m: [float(np.linalg.norm(c["corners"][k] - c["corners"][(k + 1) % 4]))
                for k in range(4)]
            for m, c in corners.items() if np.isfinite(c["corners"]).all()}


# -- a known distance ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Distance:
    """``--distance``: two ends, each an image and a pixel, and the metres between them."""

    ends: tuple[tuple[str, float, float], tuple[str, float, float]]
    metres: float


def parse_distance(text: str) -> Distance:
    """``'IMG:X,Y IMG:X,Y METRES'`` (pixels of the original images)."""
    parts = text.split()
    end = re.compile(r"^(.+):(-?[\d.]+),(-?[\d.]+)$")
    matches = [end.match(p) for p in parts[:2]]
    try:
        metres = float(parts[2]) if len(parts) == 3 else None
    except ValueError:
        metres = None
    if len(parts) != 3 or not all(matches) or metres is None or not metres > 0:
        raise OptionsError(f"--distance takes IMG:X,Y IMG:X,Y METRES (metres > 0), not {text!r}")
    (a, b) = ((m.group(1), float(m.group(2)), float(m.group(3))) for m in matches)
    return Distance((a, b), metres)


def nearest_point(rec, name: str, x: float, y: float) -> tuple[int, float]:
    """The id of the 3D point whose observation in image ``name`` lies nearest ``(x, y)``, and
    its distance in pixels; an :class:`InputError` naming the image when there is none within
    :data:`NEAREST_PX`."""
    image = rec.find_image_with_name(name)
    if image is None or not image.has_pose:
        raise InputError("not a registered image of the model (--distance)", name)
    best, best_px = -1, np.inf
    for point in image.points2D:
        if point.has_point3D():
            px = float(np.hypot(point.xy[0] - x, point.xy[1] - y))
            if px < best_px:
                best, best_px = point.point3D_id, px
    if best_px > NEAREST_PX:
        raise InputError(f"no model point within {NEAREST_PX:g} px of ({x:g}, {y:g}) "
                         f"(nearest: {best_px:.1f} px); pick a pixel on a feature the model "
                         "triangulated (the page's model view shows them)", name)
    return best, best_px


# -- the stage ------------------------------------------------------------------------------------
def measure(rec, images: Path, opts: ScaleOptions, executor: Executor | None = None
            ) -> ScaleResult:
    """The factor that makes ``rec``'s lengths metres, from ``opts``' markers or distance."""
    if opts.distance:
        distance = parse_distance(opts.distance)
        a, b = (nearest_point(rec, *end)[0] for end in distance.ends)
        if a == b:
            raise OptionsError("--distance: both ends are the same model point")
        length = float(np.linalg.norm(rec.point3D(a).xyz - rec.point3D(b).xyz))
        return ScaleResult(distance.metres / length, "distance", 1, 0.0)
    marker_dictionary(opts.markers)  # a name OpenCV lacks fails here, not in every task
    corners = marker_corners(rec, images, opts.markers, executor)
    sides = marker_sides(corners)
    if not sides:
        seen = ", ".join(f"{m} in {c['views']} views" for m, c in corners.items()) or "none"
        raise InputError(f"no {opts.markers} marker triangulated (markers seen in two or more "
                         f"registered views: {seen})", images)
    lengths = np.concatenate([np.asarray(s) for s in sides.values()])
    factor = opts.marker_size / float(np.median(lengths))
    residual = float(np.std(lengths * factor) / opts.marker_size)
    markers = {m: {"views": corners[m]["views"],
                   "sides_m": [round(s * factor, 5) for s in sides[m]]} for m in sides}
    return ScaleResult(factor, f"markers {opts.markers}, {opts.marker_size:g} m",
                       len(lengths), residual, markers)


@progress.logged("scale")
def scale(ws: Workspace, opts: ScaleOptions | None = None, *,
          executor: Executor | None = None) -> ScaleResult:
    """The ``scale`` stage: measure the true scale on model 0 and apply it to every output
    made from the models (see the module docstring).

    Raises
    ------
    OptionsError
        Neither or both of ``markers`` and ``distance`` given.
    WorkspaceError
        No sparse model yet.
    InputError
        No marker triangulated; a ``--distance`` end not on the model.
    """
    opts = opts or ScaleOptions()
    start = time.perf_counter()
    if bool(opts.markers) == bool(opts.distance):
        raise OptionsError("scale needs --markers (with --marker-size) or --distance")
    paths = ws.models()
    models = read_models(paths)
    if not models:
        raise WorkspaceError("no sparse model to scale: run 'cmapsfm reconstruct' first",
                             ws.sparse_model_dir(0))
    record = atomic.read_json(ws.scale_report)
    if record.get("pending"):  # a call killed while applying: its factor goes on first
        _apply(ws, record, models)
    result = measure(models[0], ws.source, opts, executor)
    record = result.summary() | {
        "total_factor": result.factor * record.get("total_factor", 1.0),
        "pending": [part for part, path in _parts(ws) if path.exists()]}
    result.rescaled = [str(path.parent if part == "dense_model" else path)
                       for part, path in _parts(ws) if part in record["pending"]]
    atomic.write_json(ws.scale_report, record)
    _apply(ws, record, models)
    result.seconds = time.perf_counter() - start
    return result


def units(ws: Workspace) -> str:
    """``"m"`` once ``scale`` has put the model in metres, else ``"model units"``."""
    record = atomic.read_json(ws.scale_report)
    return "m" if record and not record.get("pending") else "model units"


def _parts(ws: Workspace) -> list[tuple[str, Path]]:
    """What a scale applies to, each with the file that says it exists."""
    d = ws.dense_paths
    return [("sparse", ws.models().sparse_dir), ("dense_model", d.sparse / "images.bin"),
            ("fused", d.fused), ("mesh", d.mesh), ("textured_obj", d.textured_obj),
            ("textured_glb", d.textured_glb)]


def _similarity(factor: float):
    return pycolmap.Sim3d(factor, pycolmap.Rotation3d(), np.zeros(3))


def _apply(ws: Workspace, record: dict, models: list) -> None:
    """Scale each part ``record["pending"]`` names by ``record["factor"]``, each replaced
    whole and struck from the record once done, so a killed call resumes without scaling a
    part twice. ``models``: the sparse models as read, scaled in place with their files."""
    factor, d, paths = record["factor"], ws.dense_paths, ws.models()
    for part in list(record["pending"]):
        if part == "sparse":
            for rec in models:
                rec.transform(_similarity(factor))
            write_models(paths, models)
        elif part == "dense_model":
            rec = pycolmap.Reconstruction(str(d.sparse))
            rec.transform(_similarity(factor))
            staging = d.staging(d.sparse)
            shutil.rmtree(staging, ignore_errors=True)
            staging.mkdir()
            rec.write(str(staging))
            atomic.replace_dir(staging, d.sparse)
        else:
            path, scale = {"fused": (d.fused, ply.scale_vertices),
                           "mesh": (d.mesh, ply.scale_vertices),
                           "textured_obj": (d.textured_obj, meshes.scale_obj),
                           "textured_glb": (d.textured_glb, meshes.scale_glb)}[part]
            with atomic.atomic_path(path) as staging:
                scale(path, factor, staging)
        record["pending"].remove(part)
        atomic.write_json(ws.scale_report, record)
