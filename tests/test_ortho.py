"""``cmapsfm ortho``: the ray-cast scene's true surface (metres) as the dense cloud; a marker laid
on its floor must appear in the orthomosaic at its place and size, and the height map must
hold the box's top and the floor at their heights."""

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from cmapsfm.cli import main
from cmapsfm.core.geotiff import world_file
from cmapsfm.core.ply import read_cloud
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import read_image
from cmapsfm.model.frame import Frame
from cmapsfm.survey.markers import detect_markers, marker_dictionary
from cmapsfm.survey.ortho import plan_grid, rasterize, scale_bar_length
from cmapsfm.testing import Marker, make_scene

FLOOR_MARKER = Marker(5, 1.2, 0.55, 0.5, on="floor")
#: A survey over the floor: two rows of three cameras 3 m up, each looking ahead and down.
SURVEY = [(np.array([x, y, 3.0]), np.array([x, y + 1.5, 0.0])) for y in (-0.2, 1.0)
          for x in (-1.0, 0.0, 1.0)]


def _write_cloud(path, xyz: np.ndarray, rgb: np.ndarray) -> None:
    """A binary PLY of coloured points, as COLMAP's fusion writes one."""
    table = np.zeros(len(xyz), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"),
                                ("green", "u1"), ("blue", "u1")])
    for k, c in enumerate("xyz"):
        table[c] = xyz[:, k]
    for k, c in enumerate(("red", "green", "blue")):
        table[c] = rgb[:, k]
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(xyz)}\n"
              "property float x\nproperty float y\nproperty float z\nproperty uchar red\n"
              "property uchar green\nproperty uchar blue\nend_header\n")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(header.encode() + table.tobytes())


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    """The scene with its exact model, every pixel of its views back-projected in its colour
    as the dense cloud, and ``ortho`` run on it."""
    root = tmp_path_factory.mktemp("ortho")
    images, model, views = make_scene(root / "scene", markers=(FLOOR_MARKER,), poses=SURVEY)
    ws = Workspace.create(root / "ws", images)
    import shutil

    shutil.copytree(model, ws.sparse_model_dir(0))
    xyz, rgb = [], []
    for v in views:
        ys, xs = np.nonzero(v.depth > 0)
        rays = np.linalg.inv(v.K) @ np.stack([xs + 0.5, ys + 0.5, np.ones(len(xs))])
        xyz.append((v.R.T @ (rays * v.depth[ys, xs] - v.t[:, None])).T)
        rgb.append(v.image[ys, xs])
    _write_cloud(ws.dense_paths.fused, np.concatenate(xyz), np.concatenate(rgb))
    done = CliRunner().invoke(main, ["ortho", "-w", str(ws.root), "--json"])
    assert done.exit_code == 0, done.stderr
    return ws, json.loads(done.stdout)


def _to_cell(record: dict, point: np.ndarray) -> tuple[float, float]:
    """``(column, row)`` of a model point in the plan, by the record's axes and world file."""
    x = point @ np.array(record["axes"]["x"])
    y = point @ np.array(record["axes"]["y"])
    (left, top), gsd = record["upper_left"], record["gsd"]
    return (x - left) / gsd, (top - y) / gsd


@pytest.mark.slow
def test_a_marker_on_the_floor_is_at_its_place_and_size_in_the_orthomosaic(plan):
    ws, summary = plan
    record = json.loads(ws.ortho_file("ortho.json").read_text())
    assert record["source"] == "dense" and summary["gsd"] == pytest.approx(record["gsd"])
    assert np.array(record["axes"]["up"]) @ [0, 0, 1] > 1 - 1e-6  # the survey's plane
    mosaic = read_image(ws.ortho_file("orthomosaic.png"))
    found = detect_markers(mosaic[..., :3], marker_dictionary("4X4_50"))
    assert list(found) == [FLOOR_MARKER.marker_id]
    corners = found[FLOOR_MARKER.marker_id] - 0.5  # cell centres at integers
    sides = np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)
    assert np.abs(sides * record["gsd"] / FLOOR_MARKER.size - 1).max() < 0.03
    expected = np.array(_to_cell(record, FLOOR_MARKER.centre())) - 0.5
    assert np.linalg.norm(corners.mean(0) - expected) < 2.0  # cells
    lines = ws.ortho_file("orthomosaic.pgw").read_text().split()
    assert float(lines[0]) == pytest.approx(record["gsd"]) and float(lines[3]) < 0


@pytest.mark.slow
def test_the_height_map_holds_the_box_top_and_the_floor(plan):
    ws, _ = plan
    record = json.loads(ws.ortho_file("ortho.json").read_text())
    levels = cv2.imread(str(ws.ortho_file("height.png")), cv2.IMREAD_UNCHANGED)
    assert levels.dtype == np.uint16
    from PIL import Image  # an independent reader

    with Image.open(ws.ortho_file("height.png")) as height, \
            Image.open(ws.ortho_file("orthomosaic.png")) as mosaic:
        assert height.mode.startswith("I") and mosaic.mode == "RGBA"
        assert height.size == mosaic.size == tuple(record["size"])
    lo, hi = record["height_range"]
    up = np.array(record["axes"]["up"])

    def height_at(point):
        col, row = _to_cell(record, np.asarray(point, float))
        value = levels[int(row), int(col)]
        assert value > 0, point
        return lo + (value - 1) / 65534 * (hi - lo)

    floor = height_at([1.5, 0.3, 0.0])
    assert height_at([-0.5, 1.6, 0.8]) - floor == pytest.approx(0.8 * (up @ [0, 0, 1]),
                                                                abs=0.02)
    assert 0.1 < record["coverage"] <= 1.0
    page = ws.report_html.read_text()
    assert 'id="site-plan"' in page and "orthomosaic" in page


@pytest.mark.slow
def test_the_geotiffs_hold_the_plan_where_a_gis_reads_it(plan):
    """Read back by tifffile (no GDAL: an independent reader of the tags) and by rasterio: a
    Cloud-Optimized layout, the transform of the world files, float heights, the alpha band."""
    import rasterio
    import tifffile

    ws, summary = plan
    record = json.loads(ws.ortho_file("ortho.json").read_text())
    heights_tif, mosaic_tif = ws.ortho_file("height.tif"), ws.ortho_file("orthomosaic.tif")
    assert summary["geotiffs"] == [str(mosaic_tif), str(heights_tif)]
    (left, top), gsd = record["upper_left"], record["gsd"]
    with tifffile.TiffFile(heights_tif) as tif:
        page = tif.pages[0]
        heights = page.asarray()
        scale = page.tags["ModelPixelScaleTag"].value
        tie = page.tags["ModelTiepointTag"].value
        assert page.is_tiled and len(tif.pages) > 1  # tiles, and overviews after the image
        assert page.tags["GDAL_NODATA"].value.strip("\x00 ") == "nan"
    assert heights.dtype == np.float32 and heights.shape == tuple(record["size"][::-1])
    assert scale[:2] == pytest.approx((gsd, gsd))
    assert tie[3:5] == pytest.approx((left, top))  # the north-west pixel's corner
    world = [float(v) for v in ws.ortho_file("height.pgw").read_text().split()]
    assert world[4:] == pytest.approx([left + gsd / 2, top - gsd / 2])  # its centre

    up = np.array(record["axes"]["up"])
    floor_col, floor_row = _to_cell(record, np.array([1.5, 0.3, 0.0]))
    top_col, top_row = _to_cell(record, np.array([-0.5, 1.6, 0.8]))
    rise = heights[int(top_row), int(top_col)] - heights[int(floor_row), int(floor_col)]
    assert rise == pytest.approx(0.8 * (up @ [0, 0, 1]), abs=0.01)

    with rasterio.open(mosaic_tif) as src:
        assert src.tags(ns="IMAGE_STRUCTURE")["LAYOUT"] == "COG" and src.overviews(1)
        assert src.count == 4 and src.colorinterp[3].name == "alpha"
        wkt = src.crs.to_wkt()  # a local CRS; the model was never scaled, and it says so
        assert not src.crs.is_epsg_code and "Easting" in wkt and "unscaled model units" in wkt
        assert src.tags()["units"] == "model units"
        assert src.transform.a == pytest.approx(gsd) and src.transform.f == pytest.approx(top)
        rgba = np.moveaxis(src.read(), 0, -1)
    png = read_image(ws.ortho_file("orthomosaic.png"))
    assert np.array_equal(rgba, png)
    assert np.array_equal(np.isnan(heights), png[..., 3] == 0)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["las", "laz"])
def test_the_las_cloud_lies_over_the_geotiffs(plan, fmt):
    """``export --format las|laz``: read back by laspy, every dense point in its colour, in the
    plan's frame, so that each cell's highest point is the height map's value there."""
    import laspy
    import rasterio

    ws, _ = plan
    done = CliRunner().invoke(main, ["export", "-w", str(ws.root), "--format", fmt, "--json"])
    assert done.exit_code == 0, done.stderr
    summary = json.loads(done.stdout)
    path = ws.export_file(f"cloud.{fmt}")
    assert summary["paths"] == [str(path)] and summary["cloud"] == "dense"
    cloud = laspy.read(str(path))
    assert cloud.header.version.minor == 4 and cloud.header.point_format.id == 7
    assert (fmt == "laz") == cloud.header.are_points_compressed
    wkt = [v.string for v in cloud.header.vlrs
           if isinstance(v, laspy.vlrs.known.WktCoordinateSystemVlr)]
    assert cloud.header.global_encoding.wkt and "unscaled model units" in wkt[0]
    xyz, rgb = read_cloud(ws.dense_paths.fused)
    assert len(cloud.points) == summary["points"] == len(xyz)
    assert np.array_equal(np.column_stack([cloud.red, cloud.green, cloud.blue]),
                          rgb.astype(np.uint16) * 257)
    record = json.loads(ws.ortho_file("ortho.json").read_text())
    axes = np.column_stack([record["axes"][k] for k in ("x", "y", "up")])
    plan_xyz = np.column_stack([cloud.x, cloud.y, cloud.z])
    assert np.abs(plan_xyz - xyz @ axes).max() <= cloud.header.scales.max()

    with rasterio.open(ws.ortho_file("height.tif")) as src:
        heights, t = src.read(1), src.transform
    col = np.floor((plan_xyz[:, 0] - t.c) / t.a).astype(int)
    row = np.floor((t.f - plan_xyz[:, 1]) / t.a).astype(int)
    inside = (col >= 0) & (col < heights.shape[1]) & (row >= 0) & (row < heights.shape[0])
    top = np.full(heights.shape, -np.inf)
    np.maximum.at(top, (row[inside], col[inside]), plan_xyz[inside, 2])
    raw = np.isfinite(top)  # cells with points of their own (the rest were filled)
    assert raw.mean() > 0.3
    agree = np.abs(heights[raw] - top[raw]) < 1e-4  # float32 of the same highest point
    assert agree.mean() > 0.99, agree.mean()  # a point on a cell's edge may fall either side


def test_rasterize_keeps_the_highest_point_of_each_cell():
    frame = Frame(right=np.array([1.0, 0, 0]), forward=np.array([0, 1.0, 0]),
                  up=np.array([0, 0, 1.0]))
    xyz = np.array([[0.5, 0.5, 0.0], [0.5, 0.5, 1.0], [1.0, 1.0, 0.5], [0.0, 0.0, 0.2]])
    rgb = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [9, 9, 9]], np.uint8)
    grid = plan_grid(xyz, frame, 0.1, 1000)
    colour, heights, filled = rasterize(xyz, rgb, frame, grid)
    (x0, y0), gsd = grid.corner, grid.cell
    col, row = int((0.5 - x0) // gsd), int((y0 - 0.5) // gsd)
    assert heights[row, col] == pytest.approx(1.0) and tuple(colour[row, col]) == (0, 255, 0)
    assert filled.sum() == 3
    assert plan_grid(xyz, frame, 0.001, 100).cell > 0.01  # coarsened to fit 100 cells
    # points outside the grid are left out, not wrapped onto its edge
    outside = rasterize(xyz + [5.0, 0, 0], rgb, frame, grid)[2]
    assert outside.sum() == 0
    with pytest.raises(ValueError):
        plan_grid(xyz[:, :2], frame, 0.1, 1000)
    with pytest.raises(ValueError):
        plan_grid(xyz, frame, 0.0, 1000)
    with pytest.raises(ValueError):
        rasterize(xyz[:, :2], rgb, frame, grid)
    assert scale_bar_length(7.3) == 1.0 and scale_bar_length(230) == 20.0
    assert world_file(0.5, (10.0, 20.0)).split() == ["0.5", "0", "0", "-0.5", "10.25", "19.75"]


@pytest.mark.slow
def test_without_a_dense_cloud_the_sparse_points_make_the_plan(plan):
    ws, dense = plan
    done = CliRunner().invoke(main, ["ortho", "-w", str(ws.root), "--source", "sparse",
                                     "--json"])
    assert done.exit_code == 0, done.stderr
    sparse = json.loads(done.stdout)
    from cmapsfm.core.colmap import pycolmap

    assert sparse["source"] == "sparse"
    assert sparse["points"] == pycolmap.Reconstruction(str(ws.sparse_model_dir(0))).num_points3D()
    assert sparse["coverage"] < dense["coverage"]  # 3,000 points leave most cells empty
