"""``export``: the main sparse model in layouts other tools read.

- ``colmap``: the ORIGINAL images undistorted (``pycolmap.undistort_images``) into
  ``export/images/`` and the PINHOLE model into ``export/sparse/0/``, the layout COLMAP's GUI,
  3D Gaussian Splatting and nerfstudio's COLMAP data parser read.
- ``nerfstudio``: the same, plus ``export/transforms.json``: per frame the file path, the
  intrinsics of its (undistorted, pinhole) camera and its camera-to-world matrix in nerfstudio's
  convention (OpenGL camera axes: x right, y up, z back; the world frame is COLMAP's, which the
  file states with ``"applied_transform"``).
- ``ply``: ``export/sparse.ply``, the sparse points in their colours (from the originals) and
  the camera centres (red, ``camera`` = 1), binary little-endian.
- ``obj``, ``glb``: the textured mesh of ``dense --texture`` (Blender, MeshLab, Sketchfab).
- ``las``, ``laz``: ``export/cloud.las`` or ``.laz``, the dense cloud (else the sparse points)
  in the site plan's frame, over ``ortho``'s GeoTIFFs (:mod:`cmapsfm.survey.las`).

After ``scale --gcp`` the LAS/LAZ cloud is in the control points' coordinates; the other
formats hold the model's, which are those less ``control.offset`` of ``reports/scale.json``
(whole kilometres: :mod:`cmapsfm.survey.scale`).
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core import atomic, progress
from ..core.colmap import pycolmap
from ..core.errors import WorkspaceError
from ..core.options import ExportOptions
from ..core.workspace import Workspace
from ..model.sparse import read_models
from .las import write_las
from .scale import crs, plan_axes, plan_offset, units

#: OpenCV camera axes (x right, y down, z forward) to OpenGL's (x right, y up, z back).
_OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass
class ExportResult:
    format: str
    paths: list[Path]
    images: int
    points: int
    seconds: float
    #: The cloud written: the sparse model's (most formats) or the dense one (LAS/LAZ).
    cloud: str = "sparse"

    def summary(self) -> dict:
        return {"format": self.format, "paths": [str(p) for p in self.paths],
                "images": self.images, "points": self.points, "cloud": self.cloud,
                "seconds": round(self.seconds, 3)}


@progress.logged("export")
def export(ws: Workspace, opts: ExportOptions | None = None) -> ExportResult:
    """The ``export`` stage: ``ws``'s main sparse model for other tools (see the module
    docstring).

    Parameters
    ----------
    ws : Workspace
    opts : ExportOptions, optional
        ``colmap`` (undistorted images and model), ``nerfstudio`` (plus ``transforms.json``)
        or ``ply`` (the coloured points).

    Returns
    -------
    ExportResult
        The paths written, and the model's counts.

    Raises
    ------
    WorkspaceError
        No sparse model yet.
    """
    opts = opts or ExportOptions()
    start = time.perf_counter()
    models = read_models(ws.models())
    if not models:
        raise WorkspaceError("no sparse model to export: run 'cmapsfm reconstruct' first",
                             ws.sparse_model_dir(0))
    model = models[0]
    ws.clear_partial(ws.export_dir)
    if opts.format in ("obj", "glb"):
        paths = copy_textured(ws, opts.format)
        return ExportResult(opts.format, paths, model.num_reg_images(), model.num_points3D(),
                            time.perf_counter() - start)
    if opts.format == "ply":
        path = write_ply(model, ws.export_file("sparse.ply"))
        return ExportResult("ply", [path], model.num_reg_images(), model.num_points3D(),
                            time.perf_counter() - start)
    if opts.format in ("las", "laz"):
        fused = ws.dense_paths.fused
        path = ws.export_file(f"cloud.{opts.format}")
        written, source = write_las(model, fused if fused.exists() else None, path,
                                    plan_axes(ws, model), units(ws), crs(ws), plan_offset(ws))
        return ExportResult(opts.format, [path], model.num_reg_images(), written,
                            time.perf_counter() - start, source)
    images, sparse = undistort(ws, opts)
    paths = [images, sparse]
    if opts.format == "nerfstudio":
        paths.append(write_transforms(pycolmap.Reconstruction(str(sparse)),
                                      ws.export_file("transforms.json")))
    return ExportResult(opts.format, paths, model.num_reg_images(), model.num_points3D(),
                        time.perf_counter() - start)


def undistort(ws: Workspace, opts: ExportOptions) -> tuple[Path, Path]:
    """The originals undistorted into ``export/images`` and the model into
    ``export/sparse/0``; built in a staging folder and put in place whole."""
    staging = ws.export_file(".tmp-undistort")
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    options = pycolmap.UndistortCameraOptions()
    if opts.max_image_size:
        options.max_image_size = opts.max_image_size
    pycolmap.undistort_images(staging, ws.sparse_model_dir(0), ws.source,
                              output_type="COLMAP", undistort_options=options)
    (staging / "sparse0").mkdir()
    for item in (staging / "sparse").iterdir():  # COLMAP writes sparse/; readers want sparse/0
        item.rename(staging / "sparse0" / item.name)
    (staging / "sparse").rmdir()
    (staging / "sparse").mkdir()
    (staging / "sparse0").rename(staging / "sparse" / "0")
    for name in ("images", "sparse"):
        final = ws.export_file(name)
        final.parent.mkdir(parents=True, exist_ok=True)
        atomic.replace_dir(staging / name, final)
    shutil.rmtree(staging, ignore_errors=True)
    return ws.export_file("images"), ws.export_file("sparse", "0")


def copy_textured(ws: Workspace, fmt: str) -> list[Path]:
    """The textured mesh ``dense --texture`` made, as ``export/mesh.glb``, or
    ``export/mesh.obj`` with its MTL and texture beside it."""
    d = ws.dense_paths
    if not d.textured_glb.exists():
        raise WorkspaceError("no textured mesh yet: run 'cmapsfm dense -w WS --texture' first",
                             d.textured_dir)
    names = ["mesh.glb"] if fmt == "glb" else ["mesh.obj", "mesh.mtl", *sorted(
        p.name for p in d.textured_dir.glob("*.png"))]
    paths = []
    for name in names:
        paths.append(ws.export_file(name))
        atomic.write_bytes(paths[-1], (d.textured_dir / name).read_bytes())
    return paths


def camera_to_world(image) -> np.ndarray:
    """The 4x4 camera-to-world matrix of a pycolmap image, in nerfstudio's (OpenGL) axes."""
    w2c = np.eye(4)
    w2c[:3, :4] = np.asarray(image.cam_from_world().matrix())
    return np.linalg.inv(w2c) @ _OPENCV_TO_OPENGL


def write_transforms(model, path: Path) -> Path:
    """nerfstudio's ``transforms.json`` for an undistorted (PINHOLE) model."""
    frames = []
    for image in sorted((im for im in model.images.values() if im.has_pose),
                        key=lambda im: im.name):
        camera = model.cameras[image.camera_id]
        fx, fy, cx, cy = (float(v) for v in camera.params[:4])
        frames.append({"file_path": f"images/{image.name}", "fl_x": fx, "fl_y": fy,
                       "cx": cx, "cy": cy, "w": int(camera.width), "h": int(camera.height),
                       "transform_matrix": camera_to_world(image).tolist()})
    data = {"camera_model": "OPENCV", "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0,
            "applied_transform": np.eye(4)[:3].tolist(), "frames": frames}
    atomic.write_text(path, json.dumps(data, indent=1) + "\n")
    return path


def write_ply(model, path: Path) -> Path:
    """Sparse points (xyz, rgb) and camera centres (red, ``camera`` = 1) as a binary PLY."""
    points = list(model.points3D.values())
    centres = [np.asarray(im.projection_center()) for im in model.images.values()
               if im.has_pose]
    dtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"),
                      ("green", "u1"), ("blue", "u1"), ("camera", "u1")])
    table = np.zeros(len(points) + len(centres), dtype)
    xyz = np.array([p.xyz for p in points] + centres, np.float64).reshape(-1, 3)
    rgb = np.array([p.color for p in points] + [(255, 0, 0)] * len(centres),
                   np.uint8).reshape(-1, 3)
    for k, axis in enumerate("xyz"):
        table[axis] = xyz[:, k]
    for k, colour in enumerate(("red", "green", "blue")):
        table[colour] = rgb[:, k]
    table["camera"][len(points):] = 1
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"comment cmapsfm sparse points and camera centres\n"
              f"element vertex {len(table)}\n"
              + "".join(f"property {kind} {name}\n" for name, kind in (
                  ("x", "float"), ("y", "float"), ("z", "float"), ("red", "uchar"),
                  ("green", "uchar"), ("blue", "uchar"), ("camera", "uchar")))
              + "end_header\n")
    atomic.write_bytes(path, header.encode("ascii") + table.tobytes())
    return path
