"""``cmapsfm scale --gcp``: a simulated plot's markers, surveyed where the simulator laid them in
UTM-sized coordinates, put the model into the survey's frame. The check points, left out of the
fit, must land within a fraction of the ground sampling distance; a blundered control point and
one the model never saw are named, not used; the site plan and the LAS cloud then lie in the
control points' frame, to the millimetre, while the model keeps small coordinates."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import SAMPLES

from cmapsfm.core import errors
from cmapsfm.core.colmap import pycolmap
from cmapsfm.model.groundtruth import load_ground_truth

pytestmark = pytest.mark.slow

BLUNDER_M = 0.3
#: The plot's place in the control points' frame: a UTM easting and northing, a height.
PLACE = np.array([512_000.0, 5_210_000.0, 30.0])
#: Where the model's origin lies there: whole kilometres.
ORIGIN = np.array([512_000.0, 5_210_000.0, 0.0])


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cmapsfm.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def surveyed(tmp_path_factory):
    """A 24-frame plot with 16 markers, its model, and a control file: two thirds control
    points, a third check points, one control point 0.3 m off, one marker that is not there."""
    root = tmp_path_factory.mktemp("gcp")
    plot, ws = root / "plot", root / "ws"
    made = _cli("simulate", "-o", plot, "--frames", 24, "--width", 640, "--height", 360,
                "--textures", SAMPLES, "--markers", "--marker-spacing", 0.6, "--seed", 5, "-q",
                "--json")
    assert made.returncode == 0, made.stderr
    built = _cli("reconstruct", plot / "images", "-w", ws, "--variant", "original",
                 "--camera-model", "OPENCV", "-q", "--json")
    assert built.returncode == 0 and json.loads(built.stdout)["registered_images"] == 24
    rows = ["id,x,y,z,accuracy,check"]
    markers = (plot / "truth" / "markers.csv").read_text().splitlines()[1:]
    assert len(markers) == 16
    for k, row in enumerate(markers):
        marker, *xyz = row.split(",")[:4]
        x, y, z = np.array(xyz, float) + PLACE + [BLUNDER_M if k == 4 else 0.0, 0, 0]
        rows.append(f"{marker},{x:.4f},{y:.4f},{z:.4f},0.002,{int(k % 3 == 2)}")
    rows.append(f"49,{PLACE[0] + 1},{PLACE[1] + 1},{PLACE[2]},0.002,0")  # not on the plot
    gcp = root / "gcp.csv"
    gcp.write_text("\n".join(rows) + "\n")
    done = _cli("scale", "-w", ws, "--gcp", gcp, "--markers", "4X4_50", "--crs", "EPSG:32633",
                "--json")
    return plot, ws, gcp, done, json.loads(made.stdout)["gsd_m"]


def test_check_points_land_within_a_fraction_of_a_pixel_and_blunders_are_named(surveyed):
    plot, ws, _, done, gsd = surveyed
    assert done.returncode == 0, done.stderr
    control = json.loads(done.stdout[done.stdout.index("{"):])["control"]
    use = {pid: p["use"] for pid, p in control["points"].items()}
    assert use["4"] == "rejected" and use["49"] == "not seen"
    assert sorted(use.values()).count("check") == 5 and sorted(use.values()).count("control") == 10
    assert "control point 4 left out" in done.stderr and "49 is not seen" in done.stderr
    assert abs(np.linalg.norm(control["points"]["4"]["error_m"]) - BLUNDER_M) < 0.01
    assert control["check_rmse_m"]["points"] == 5
    assert control["check_rmse_m"]["total"] < 0.5 * gsd
    # the coordinates are exact though stated to 2 mm: the residuals are far inside what that
    # accuracy gives, so the model's own error is not resolved, and the estimate is the 2 mm
    # carried through a fit of 10 points (about 2 mm x sqrt(7/10))
    estimate = control["estimated_error_m"]
    assert estimate["at"] == "check points" and estimate["model"] == 0
    assert 0.001 < estimate["total"] == estimate["from_control_accuracy"] < 0.002
    np.testing.assert_array_equal(control["offset"], ORIGIN)
    # The cameras are now where the truth has them across the plot. Their heights keep the
    # focal length's error: over near-flat ground a nadir survey cannot tell a shorter focal
    # length from a lower camera, so the height is off by the altitude times that error.
    model = pycolmap.Reconstruction(str(ws / "sparse" / "0"))
    truth = load_ground_truth(plot / "truth")
    ours = np.array([im.projection_center() for im in model.images.values()])
    # the model holds the coordinates less the origin: small enough for float32 files
    assert np.abs(ours).max() < 100 and np.abs(model.points3D[next(iter(
        model.points3D))].xyz).max() < 100
    ours = ours + ORIGIN - PLACE
    true = np.array([truth[im.name].C for im in model.images.values()])
    assert len(ours) == 24 and np.median(np.linalg.norm((ours - true)[:, :2], axis=1)) < gsd
    f_model = model.cameras[1].params[0]
    f_true = float((plot / "truth" / "sparse" / "cameras.txt").read_text()
                   .splitlines()[-1].split()[4])
    altitude = float(np.median(true[:, 2]))
    expected = altitude * (f_model / f_true - 1)
    assert abs(float(np.median(ours[:, 2] - true[:, 2])) - expected) < 0.25 * gsd
    page = (ws / "reports" / "report.html").read_text(encoding="utf-8")
    assert "check point(s)" in page and "rejected" in page
    assert "not resolved below the stated accuracy" in page


def test_the_site_plan_lies_in_the_control_points_frame(surveyed):
    import rasterio

    plot, ws, _, done, gsd = surveyed
    assert done.returncode == 0, done.stderr
    made = _cli("ortho", "-w", ws, "-q", "--json")
    assert made.returncode == 0, made.stderr
    with rasterio.open(ws / "ortho" / "height.tif") as ours, \
            rasterio.open(plot / "truth" / "height.tif") as truth:
        heights, t = ours.read(1), ours.transform
        rows, cols = np.nonzero(np.isfinite(heights))
        # the GeoTIFF's transform is in the control points' frame: less the plot's place, the
        # truth's
        x, y = t.c + (cols + 0.5) * t.a - PLACE[0], t.f - (rows + 0.5) * t.a - PLACE[1]
        true = np.array(list(truth.sample(zip(x, y))))[:, 0]
        assert ours.crs.to_epsg() == 32633  # the control points' CRS, as --crs named it
    inside = (np.abs(x) < 0.8) & (np.abs(y) < 0.8)
    assert inside.sum() > 10_000
    assert np.median(np.abs(heights[rows, cols] - PLACE[2] - true)[inside]) < 2 * gsd
    exported = _cli("export", "-w", ws, "--format", "laz", "-q", "--json")
    assert exported.returncode == 0, exported.stderr
    import laspy
    from rasterio.crs import CRS

    cloud = laspy.read(json.loads(exported.stdout)["paths"][0])
    wkt = [v.string for v in cloud.header.vlrs
           if isinstance(v, laspy.vlrs.known.WktCoordinateSystemVlr)]
    assert len(wkt) == 1 and CRS.from_wkt(wkt[0]).to_epsg() == 32633
    # every point where the model has it, plus the origin, to a tenth of a millimetre
    model = pycolmap.Reconstruction(str(ws / "sparse" / "0"))
    xyz = np.array([p.xyz for p in model.points3D.values()]) + ORIGIN
    las = np.column_stack([cloud.x, cloud.y, cloud.z])
    assert len(las) == len(xyz) and np.abs(las.mean(0) - PLACE).max() < 5
    np.testing.assert_allclose(np.sort(las, axis=0), np.sort(xyz, axis=0), rtol=0, atol=1e-4)


def test_control_files_that_cannot_fit_are_one_line_naming_the_file(surveyed, tmp_path):
    _, ws, gcp, _, _ = surveyed
    no_header = tmp_path / "no_header.csv"
    no_header.write_text("0,1,2,3\n")
    too_few = tmp_path / "too_few.csv"
    too_few.write_text("\n".join(gcp.read_text().splitlines()[:3]) + "\n49,0,0,0\n")
    wrong = _cli("scale", "-w", ws, "--gcp", gcp, "--markers", "4X4_50", "--crs", "EPSG:1",
                 "-q")
    assert wrong.returncode == errors.USAGE and "EPSG:1" in wrong.stderr
    for path, message in ((no_header, "header row with id, x, y, z"),
                          (too_few, "2 control point(s) seen in the model, need 3")):
        refused = _cli("scale", "-w", ws, "--gcp", path, "--markers", "4X4_50", "-q")
        assert refused.returncode == errors.BAD_INPUT, refused.stderr
        assert len(refused.stderr.strip().splitlines()) == 1 and str(path) in refused.stderr
        assert message in refused.stderr
