"""North-up rasters for GIS tools: Cloud-Optimized GeoTIFFs (rasterio) and ESRI world files.

A plan's coordinates are the model's own, levelled (x east, y north, in metres once the model
is scaled): no EPSG code applies, so the rasters carry a local engineering CRS that says so and
names the unit. QGIS, ArcGIS and GDAL place them in that frame. Control points whose CRS the
user names (``scale --gcp FILE --crs EPSG:N``) put the plan in that CRS's coordinates, and the
rasters carry it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import atomic

#: Tile side of the GeoTIFFs (GDAL's COG default; QGIS reads whole tiles at a time).
BLOCK = 256


def local_crs(units: str) -> str:
    """WKT of the local engineering CRS of a plan in ``units`` ("m", or an unscaled model's).

    GeoTIFF stores a linear unit by EPSG code, so a unit of factor 1 reads back as metres; the
    CRS's name is what says that an unscaled model's units are not."""
    name = "cmapsfm site plan" if units == "m" else "cmapsfm site plan, unscaled model units"
    return (f'LOCAL_CS["{name}",LOCAL_DATUM["site",0],UNIT["metre",1],'
            'AXIS["Easting",EAST],AXIS["Northing",NORTH]]')


def crs_wkt(units: str, crs: str = "") -> str:
    """WKT of ``crs`` (an EPSG code such as ``EPSG:32633``, or WKT) when given, else of the
    plan's local CRS in ``units``.

    Raises
    ------
    ValueError
        ``crs`` is not a CRS PROJ knows.
    """
    if not crs:
        return local_crs(units)
    from rasterio.crs import CRS
    from rasterio.errors import CRSError

    try:
        return CRS.from_user_input(crs).to_wkt()
    except CRSError as err:
        raise ValueError(f"{crs!r} is not a coordinate reference system: {err}") from None


def write_geotiff(path: Path, bands: np.ndarray, *, cell: float, corner: tuple[float, float],
                  units: str, nodata: float | None = None, alpha: bool = False,
                  tags: dict[str, str] | None = None, crs: str = "") -> None:
    """Write ``bands`` as a Cloud-Optimized GeoTIFF (tiled, deflate, with overviews), atomically.

    Parameters
    ----------
    bands : ndarray, (H, W) or (H, W, C); row 0 is north, column 0 west
    cell : float > 0, the pixel's side in ``units``
    corner : the north-west corner of the north-west pixel (its edge, not its centre)
    units : "m", or anything else for an unscaled model's units
    nodata : the value of empty pixels (NaN for float heights); None when ``alpha`` says it
    alpha : the last of C bands is an alpha band (0 = no data), as for an RGBA orthomosaic
    crs : the CRS the plan's coordinates are in (see :func:`crs_wkt`); empty: the local one
    """
    import rasterio
    from rasterio.crs import CRS
    from rasterio.enums import ColorInterp
    from rasterio.transform import Affine

    data = bands[..., None] if bands.ndim == 2 else bands
    if data.ndim != 3 or not cell > 0:
        raise ValueError(f"need (H, W[, C]) bands and cell > 0, got {bands.shape}, {cell}")
    height, width, count = data.shape
    profile = {"driver": "COG", "width": width, "height": height, "count": count,
               "dtype": data.dtype.name, "crs": CRS.from_wkt(crs_wkt(units, crs)),
               "transform": Affine(cell, 0.0, corner[0], 0.0, -cell, corner[1]),
               "nodata": nodata, "compress": "deflate", "blocksize": BLOCK,
               "overview_resampling": "average"}
    with atomic.atomic_path(path) as tmp:
        with rasterio.open(tmp, "w", **profile) as out:
            out.write(np.moveaxis(data, -1, 0))
            if alpha and count == 4:
                out.colorinterp = [ColorInterp.red, ColorInterp.green, ColorInterp.blue,
                                   ColorInterp.alpha]
            out.update_tags(units="metre" if units == "m" else "model units", **(tags or {}))


def world_file(cell: float, corner: tuple[float, float]) -> str:
    """An ESRI world file: pixel size, no rotation, then the north-west pixel's centre, for the
    raster whose north-west pixel's north-west corner is ``corner``."""
    return "".join(f"{v:.10g}\n" for v in (cell, 0.0, 0.0, -cell, corner[0] + cell / 2,
                                           corner[1] - cell / 2))
