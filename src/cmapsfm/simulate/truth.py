"""The truth of a simulated survey, in the files the field's tools and COLMAP read: the
cameras (a COLMAP text model), the surface (a binary PLY mesh, a GeoTIFF height map), the
albedo seen from above (a PNG with a world file) and the markers (CSV)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..core import atomic
from ..core.geotiff import world_file, write_geotiff
from ..core.workspace import TruthPaths
from ..image.imageio import read_image, write_image
from .camera import Camera
from .paths import Pose
from .seafloor import Board, Seafloor


def write_cameras(paths: TruthPaths, camera: Camera, names: list[str],
                  poses: list[Pose]) -> None:
    """``truth/sparse/``: one OPENCV camera, every frame's pose, no points."""
    params = " ".join(_num(v) for v in camera.params)
    atomic.write_text(paths.sparse_file("cameras.txt"),
                      "# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
                      f"1 OPENCV {camera.width} {camera.height} {params}\n")
    lines = ["# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME", "# POINTS2D[]"]
    for k, (name, pose) in enumerate(zip(names, poses), 1):
        x, y, z, w = Rotation.from_matrix(pose.R).as_quat()
        numbers = " ".join(_num(v) for v in (w, x, y, z, *pose.t))
        lines += [f"{k} {numbers} 1 {name}", ""]
    atomic.write_text(paths.sparse_file("images.txt"), "\n".join(lines) + "\n")
    atomic.write_text(paths.sparse_file("points3D.txt"),
                      "# POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[]\n")


def _num(value: float) -> str:
    return f"{float(value):.17g}"


def write_surface(path: Path, floor: Seafloor) -> None:
    """The height field as a binary little-endian PLY triangle mesh."""
    vertices, faces = floor.mesh()
    face_rows = np.empty(len(faces), np.dtype([("n", "u1"), ("v", "<i4", (3,))]))
    face_rows["n"], face_rows["v"] = 3, faces
    header = ("ply\nformat binary_little_endian 1.0\ncomment cmapsfm simulate: true surface\n"
              f"element vertex {len(vertices)}\nproperty float x\nproperty float y\n"
              f"property float z\nelement face {len(faces)}\n"
              "property list uchar int vertex_indices\nend_header\n")
    with atomic.atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(vertices.astype("<f4").tobytes())
        f.write(face_rows.tobytes())


def write_height(path: Path, floor: Seafloor) -> None:
    """The height field as a Cloud-Optimized float32 GeoTIFF, north up, in the plot's own
    metric frame (a local engineering CRS: no EPSG code applies)."""
    x_min, _, _, y_max = floor.extent
    write_geotiff(path, np.ascontiguousarray(floor.heights[::-1]), cell=floor.cell,  # row 0 north
                  corner=(x_min - floor.cell / 2, y_max + floor.cell / 2), units="m",
                  nodata=float("nan"), tags={"what": "height above the plot's mean floor"})


def read_height(path: Path) -> Seafloor:
    """A height map :func:`write_height` wrote, as the seafloor it came from."""
    import rasterio

    with rasterio.open(path) as src:
        heights = src.read(1)[::-1].copy()
        t = src.transform
    cell = float(t.a)
    return Seafloor(heights.astype(np.float32), float(t.c) + cell / 2,
                    float(t.f) - (heights.shape[0] - 0.5) * cell, cell)


def write_albedo(paths: TruthPaths, albedo: np.ndarray, floor: Seafloor,
                 texel: float) -> None:
    """``albedo.png`` north up, and its world file (pixel size, rotation, upper-left pixel's
    centre)."""
    write_image(paths.albedo, np.ascontiguousarray(albedo[::-1]))
    x_min, y_min = floor.x0, floor.y0
    top = y_min + (albedo.shape[0] - 1) * texel
    atomic.write_text(paths.albedo_world,
                      world_file(texel, (x_min - texel / 2, top + texel / 2)))


def read_albedo(paths: TruthPaths) -> tuple[np.ndarray, float, float, float]:
    """The albedo :func:`write_albedo` wrote: ``(rows, cols, 3)`` uint8 with row 0 south (as
    the floor's heights), its texel in metres, and the south-west texel's centre ``x0, y0``."""
    albedo = np.ascontiguousarray(read_image(paths.albedo)[::-1])
    texel, _, _, _, x0, top = (float(v) for v in paths.albedo_world.read_text().split())
    return albedo, texel, x0, top - (albedo.shape[0] - 1) * texel


def write_markers(path: Path, boards: list[Board], dictionary: str) -> None:
    """One row per marker: its id, centre (metres) and black square's side, and its
    dictionary; the corners follow from them (axis-aligned, top towards +y)."""
    out = io.StringIO()
    out.write("marker_id,x,y,z,size,dictionary\n")
    for b in boards:
        out.write(f"{b.marker_id},{b.x:.6f},{b.y:.6f},{b.z:.6f},{b.size:.6f},{dictionary}\n")
    atomic.write_text(path, out.getvalue())


def read_markers(path: Path) -> list[Board]:
    """The boards of a ``markers.csv`` :func:`write_markers` wrote."""
    rows = path.read_text(encoding="utf-8").splitlines()[1:]
    boards = []
    for row in rows:
        marker_id, x, y, z, size, _ = row.split(",")
        boards.append(Board(int(marker_id), float(x), float(y), float(z), float(size)))
    return boards
