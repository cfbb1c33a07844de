"""True scale: a monocular model's units made metres by markers of known size or a known length.

``--markers DICT --marker-size S``: ArUco or AprilTag markers (OpenCV's ``cv2.aruco``) are found
in the ORIGINAL image of every registered view; each corner seen in two or more views is
triangulated through the model's cameras (linear least squares on the undistorted rays), and
kept if it reprojects within :data:`cmapsfm.survey.markers.MAX_REPROJECTION_PX` in every view. Each
marker with its four corners gives four side lengths; the factor is ``S`` over their median, and
the residual is their spread after scaling (standard deviation over ``S``), which says how far
the scale can be trusted. ``--distance 'IMG:X,Y IMG:X,Y METRES'``: each end is the model's point
whose observation in ``IMG`` lies nearest the pixel ``(X, Y)`` of the original image (within
:data:`cmapsfm.survey.markers.NEAREST_PX`), and the factor makes the two points ``METRES`` apart.

The factor scales every model in ``sparse/`` about the origin (a similarity: cameras, points
and their colours kept), the dense workspace's undistorted model, fused cloud, mesh and
textured mesh (OBJ and GLB), so
every later output (exports, the page, ``ortho``) is in metres; ``reports/scale.json`` records
how. The depth maps are not rescaled: a later ``dense`` computes them again from the scaled
model. A second call measures the scaled model again: with the same markers its factor is 1.

``--gcp FILE``: ground control points (:mod:`cmapsfm.survey.control`): the model is moved onto
them by a similarity (scale, rotation and translation), applied to the same parts; its check
points' errors are the survey's accuracy, and the site plan then takes the control points' axes.
The models, clouds and meshes hold the control points' coordinates less an offset
(``control.offset`` in ``reports/scale.json``: whole kilometres, zero near the origin), which
the GeoTIFFs, LAS/LAZ and the change map add back.
"""

from __future__ import annotations

import logging
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..core import atomic, meshes, ply, progress
from ..core.colmap import pycolmap
from ..core.errors import InputError, OptionsError, WorkspaceError
from ..core.executor import Executor
from ..core.geotiff import crs_wkt
from ..core.options import ScaleOptions
from ..core.similarity import Similarity
from ..core.workspace import Workspace
from ..model.frame import Frame, plan_frame
from ..model.sparse import read_models, write_models
from .control import fit, locate, read_gcp
from .markers import PIXEL, marker_corners, marker_dictionary, marker_sides, nearest_point

log = logging.getLogger(__name__)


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
    #: ``--gcp``: the whole similarity onto the control points, and each point's errors.
    move: Similarity | None = None
    control: dict = field(default_factory=dict)

    def similarity(self) -> Similarity:
        return self.move or Similarity(self.factor)

    def summary(self) -> dict:
        out = asdict(self) | {"similarity": self.similarity().record()}
        out.pop("move")
        out["markers"] = {str(k): v for k, v in self.markers.items()}
        out["seconds"] = round(self.seconds, 3)
        return out


# -- a known distance ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Distance:
    """``--distance``: two ends, each an image and a pixel, and the metres between them."""

    ends: tuple[tuple[str, float, float], tuple[str, float, float]]
    metres: float


def parse_distance(text: str) -> Distance:
    """``'IMG:X,Y IMG:X,Y METRES'`` (pixels of the original images)."""
    parts = text.split()
    matches = [PIXEL.match(p) for p in parts[:2]]
    try:
        metres = float(parts[2]) if len(parts) == 3 else None
    except ValueError:
        metres = None
    if len(parts) != 3 or not all(matches) or metres is None or not metres > 0:
        raise OptionsError(f"--distance takes IMG:X,Y IMG:X,Y METRES (metres > 0), not {text!r}")
    (a, b) = ((m.group(1), float(m.group(2)), float(m.group(3))) for m in matches)
    return Distance((a, b), metres)


# -- the stage ------------------------------------------------------------------------------------
def measure(rec, images: Path, opts: ScaleOptions, executor: Executor | None = None
            ) -> ScaleResult:
    """The factor that makes ``rec``'s lengths metres, from ``opts``' markers or distance, or
    the similarity onto its control points."""
    if opts.gcp:
        points = read_gcp(opts.gcp)
        if opts.markers:
            marker_dictionary(opts.markers)
        fitted = fit(points, locate(rec, images, points, opts.markers, executor),
                     Path(opts.gcp))
        for pid, point in fitted.points.items():
            if point["use"] == "rejected":
                log.warning("control point %s left out: it fits %.3f m off, far worse than the "
                            "rest", pid, float(np.linalg.norm(point["error_m"])))
            elif point["use"] == "not seen":
                log.warning("control point %s is not seen in the model", pid)
        used = sum(p["use"] == "control" for p in fitted.points.values())
        return ScaleResult(fitted.move.scale, f"control points {Path(opts.gcp).name}", used,
                           fitted.control_rmse_m, move=fitted.move, control=fitted.summary())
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
        Not exactly one of ``marker_size`` (with ``markers``), ``distance``, ``gcp``.
    WorkspaceError
        No sparse model yet.
    InputError
        No marker triangulated; a ``--distance`` end not on the model; fewer than three
        control points seen, or a control point file that cannot be read.
    """
    opts = opts or ScaleOptions()
    start = time.perf_counter()
    if sum(map(bool, (opts.marker_size, opts.distance, opts.gcp))) != 1:
        raise OptionsError("scale needs one of --markers with --marker-size, --distance, or "
                           "--gcp")
    paths = ws.models()
    models = read_models(paths)
    if not models:
        raise WorkspaceError("no sparse model to scale: run 'cmapsfm reconstruct' first",
                             ws.sparse_model_dir(0))
    record = atomic.read_json(ws.scale_report)
    if record.get("pending"):  # a call killed while applying: its factor goes on first
        _apply(ws, record, models)
    if opts.crs:
        try:
            crs_wkt("m", opts.crs)
        except ValueError as err:
            raise OptionsError(f"scale.crs: {err}") from None
    result = measure(models[0], ws.source, opts, executor)
    record = result.summary() | {
        "total_factor": result.factor * record.get("total_factor", 1.0),
        "georeferenced": bool(opts.gcp), "crs": opts.crs,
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


def _georeferenced(ws: Workspace) -> dict:
    """``reports/scale.json`` once ``--gcp`` has put the model in the control points' frame
    (applied in full); ``{}`` otherwise."""
    record = atomic.read_json(ws.scale_report)
    return record if record.get("georeferenced") and not record.get("pending") else {}


def crs(ws: Workspace) -> str:
    """The CRS ``--gcp --crs`` named for the control points' coordinates, once the model is
    in them; empty: the plan's local CRS."""
    return _georeferenced(ws).get("crs", "")


def plan_offset(ws: Workspace) -> np.ndarray:
    """Where the model's origin lies in the control points' frame once ``--gcp`` has fitted it
    (:func:`cmapsfm.survey.control.origin`), which the site plan, LAS and change add back;
    zero otherwise."""
    offset = _georeferenced(ws).get("control", {}).get("offset", (0.0, 0.0, 0.0))
    return np.asarray(offset, float)


def plan_axes(ws: Workspace, rec) -> Frame:
    """The site plan's axes: the control points' own (x, y across, z up) once ``--gcp`` has
    fitted the model onto them, else the model's levelled frame (:func:`plan_frame`)."""
    if atomic.read_json(ws.scale_report).get("georeferenced"):
        return Frame(np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]))
    return plan_frame(rec)


def _parts(ws: Workspace) -> list[tuple[str, Path]]:
    """What a scale applies to, each with the file that says it exists."""
    d = ws.dense_paths
    return [("sparse", ws.models().sparse_dir), ("dense_model", d.sparse / "images.bin"),
            ("fused", d.fused), ("mesh", d.mesh), ("textured_obj", d.textured_obj),
            ("textured_glb", d.textured_glb)]


def _sim3d(move: Similarity):
    return pycolmap.Sim3d(move.scale, pycolmap.Rotation3d(move.rotation), move.translation)


def _apply(ws: Workspace, record: dict, models: list) -> None:
    """Move each part ``record["pending"]`` names by ``record["similarity"]``, each replaced
    whole and struck from the record once done, so a killed call resumes without moving a
    part twice. ``models``: the sparse models as read, moved in place with their files."""
    move, d, paths = Similarity.from_record(record["similarity"]), ws.dense_paths, ws.models()
    for part in list(record["pending"]):
        if part == "sparse":
            for rec in models:
                rec.transform(_sim3d(move))
            write_models(paths, models)
        elif part == "dense_model":
            rec = pycolmap.Reconstruction(str(d.sparse))
            rec.transform(_sim3d(move))
            staging = d.staging(d.sparse)
            shutil.rmtree(staging, ignore_errors=True)
            staging.mkdir()
            rec.write(str(staging))
            atomic.replace_dir(staging, d.sparse)
        else:
            path, transform = {"fused": (d.fused, ply.transform_vertices),
                               "mesh": (d.mesh, ply.transform_vertices),
                               "textured_obj": (d.textured_obj, meshes.transform_obj),
                               "textured_glb": (d.textured_glb, meshes.transform_glb)}[part]
            with atomic.atomic_path(path) as staging:
                transform(path, move, staging)
        record["pending"].remove(part)
        atomic.write_json(ws.scale_report, record)
