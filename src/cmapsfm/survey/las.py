"""The dense cloud (else the sparse points) as LAS or LAZ, in the site plan's frame.

The points are given in the plan's axes (x east, y north, z up: :func:`cmapsfm.survey.scale.
plan_axes`), the frame of ``ortho``'s GeoTIFFs, so CloudCompare, QGIS, PDAL and Metashape lay
the cloud over the rasters. LAS 1.4, point format 7 (16-bit RGB), a local engineering CRS as a
WKT record; coordinates at a resolution of a millionth of the cloud's extent. LAZ is compressed
by lazrs.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..core import atomic
from ..core.geotiff import crs_wkt
from ..core.ply import read_cloud
from ..model.frame import Frame, points_of

#: Coordinates are stored as integers of this share of the extent (LAS's scale).
RESOLUTION = 1e-6


def write_las(rec, dense: Path | None, path: Path, frame: Frame, units: str, crs: str = "",
              offset: np.ndarray | None = None) -> tuple[int, str]:
    """Write ``dense`` (a PLY cloud; None: ``rec``'s sparse points) to ``path`` (``.las`` or
    ``.laz``) in the axes of ``frame`` moved by ``offset`` (the plan's origin in ``crs``, added
    in 64 bits), in ``crs`` (empty: the plan's local CRS); ``(points written, "dense" or
    "sparse")``."""
    import laspy

    xyz, rgb = read_cloud(dense) if dense is not None else points_of(rec)
    plan = xyz.astype(np.float64) @ np.column_stack([frame.right, frame.forward, frame.up])
    plan += np.zeros(3) if offset is None else offset
    header = laspy.LasHeader(point_format=7, version="1.4")
    lo = plan.min(axis=0) if len(plan) else np.zeros(3)
    extent = float(np.ptp(plan, axis=0).max()) if len(plan) else 1.0
    step = 10.0 ** math.floor(math.log10(max(extent, 1e-9) * RESOLUTION))
    header.offsets, header.scales = np.floor(lo / step) * step, np.full(3, step)
    header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(crs_wkt(units, crs)))
    header.global_encoding.wkt = True
    header.generating_software = "cmapsfm"
    cloud = laspy.LasData(header)
    cloud.x, cloud.y, cloud.z = plan[:, 0], plan[:, 1], plan[:, 2]
    colour = rgb.astype(np.uint16) * 257  # 8-bit to LAS's 16-bit colours
    cloud.red, cloud.green, cloud.blue = colour[:, 0], colour[:, 1], colour[:, 2]
    with atomic.atomic_path(path) as tmp:
        cloud.write(str(tmp), do_compress=path.suffix == ".laz",
                    laz_backend=laspy.LazBackend.Lazrs if path.suffix == ".laz" else None)
    return len(plan), "dense" if dense is not None else "sparse"
