"""``cmapsfm scale``: markers of known size rendered into the ray-cast scene (metres) give a
model of arbitrary scale its metres back; so does one known distance; and what cannot be
measured is an error naming the file."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cmapsfm.cli import main
from cmapsfm.core import ply
from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.workspace import Workspace
from cmapsfm.survey.markers import detect_markers, marker_dictionary
from cmapsfm.survey.scale import parse_distance
from cmapsfm.testing import Marker, make_scene

SIDE = 0.35
MARKERS = (Marker(3, -1.1, 1.3, SIDE), Marker(7, 0.0, 1.3, SIDE), Marker(11, 1.1, 1.3, SIDE))
#: The model as a mapper might give it: the scene's metres times this, turned and moved.
UNITS = 0.37


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("scale")
    images, model, _ = make_scene(root / "scene", views=6, markers=MARKERS)
    return images, model


def _workspace(tmp_path, scene) -> Workspace:
    """The scene's exact model, moved out of metres by a similarity, as the workspace's."""
    images, model = scene
    ws = Workspace.create(tmp_path / "ws", images)
    rec = pycolmap.Reconstruction(str(model))
    rec.transform(pycolmap.Sim3d(UNITS, pycolmap.Rotation3d(np.array([0.1, 0.3, -0.2, 0.9])
                                                             / np.linalg.norm([0.1, 0.3, -0.2,
                                                                               0.9])),
                                 np.array([0.4, -1.0, 2.0])))
    ws.sparse_model_dir(0).mkdir(parents=True)
    rec.write(str(ws.sparse_model_dir(0)))
    return ws


def _centres(model_dir) -> np.ndarray:
    rec = pycolmap.Reconstruction(str(model_dir))
    return np.array([rec.image(i).projection_center() for i in sorted(rec.reg_image_ids())])


def _spans(centres: np.ndarray) -> np.ndarray:
    return np.linalg.norm(centres[:, None] - centres[None], axis=-1)[np.triu_indices(len(centres),
                                                                                     1)]


def _scale(ws, *flags):
    return CliRunner().invoke(main, ["scale", "-w", str(ws.root), "--json", *flags])


@pytest.mark.slow
def test_the_markers_are_found_with_their_ids_and_corners_in_colmaps_pixels(scene):
    images, _ = scene
    from cmapsfm.image.imageio import read_image

    found = detect_markers(read_image(images / "view02.png"), marker_dictionary("4x4_50"))
    assert sorted(found) == [3, 7, 11]
    left, right = found[3], found[11]
    assert left[:, 0].max() < right[:, 0].min()  # 3 hangs left of 11, as seen from the front
    assert (left[0, 1] < left[3, 1])  # the first corner is a top one
    with pytest.raises(ValueError):
        detect_markers(np.zeros((4, 4), np.float32), marker_dictionary("4X4_50"))


@pytest.mark.slow
def test_markers_of_known_size_give_the_model_metres(tmp_path, scene):
    """Every distance between cameras comes out within 1% of the scene's metres, the residual
    says the sides agree, and a second call finds the model already in metres."""
    ws = _workspace(tmp_path, scene)
    truth = _spans(_centres(scene[1]))
    done = _scale(ws, "--markers", "4X4_50", "--marker-size", str(SIDE))
    assert done.exit_code == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["lengths"] == 12 and result["residual"] < 0.01
    assert sorted(result["markers"]) == ["11", "3", "7"]
    error = np.abs(_spans(_centres(ws.sparse_model_dir(0))) / truth - 1)
    assert error.max() < 0.01, error.max()
    assert result["factor"] == pytest.approx(1 / UNITS, rel=0.01)
    again = json.loads(_scale(ws, "--markers", "4X4_50", "--marker-size", str(SIDE)).stdout)
    assert again["factor"] == pytest.approx(1.0, abs=1e-6)
    record = json.loads(ws.scale_report.read_text())
    assert record["total_factor"] == pytest.approx(result["factor"], rel=1e-6)
    assert record["pending"] == []
    page = CliRunner().invoke(main, ["report", "-w", str(ws.root), "--json"])
    assert page.exit_code == 0, page.stderr
    assert "scale" in json.loads(page.stdout)["sections"]
    html = ws.report_html.read_text()
    assert f"{record['total_factor']:.6g} metres per unit" in html
    assert f"spread by {100 * again['residual']:.2f}%" in html


@pytest.mark.slow
def test_a_known_distance_scales_the_model_and_its_clouds(tmp_path, scene):
    """Two model points named by a pixel each; the dense model, cloud and mesh in the
    workspace are scaled by the same factor."""
    ws = _workspace(tmp_path, scene)
    rec = pycolmap.Reconstruction(str(ws.sparse_model_dir(0)))
    truth_rec = pycolmap.Reconstruction(str(scene[1]))
    image = rec.find_image_with_name("view01.png")
    observed = [p for p in image.points2D if p.has_point3D()]
    a, b = observed[0], max(observed, key=lambda p: np.linalg.norm(p.xy - observed[0].xy))
    metres = float(np.linalg.norm(truth_rec.point3D(a.point3D_id).xyz
                                  - truth_rec.point3D(b.point3D_id).xyz))
    d = ws.dense_paths
    d.root.mkdir(parents=True)
    shutil.copytree(ws.sparse_model_dir(0), d.sparse)
    rec.export_PLY(str(d.fused))
    mesh_before = ply.read_vertices(d.fused)
    (d.root / "mesh.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
        "end_header\n1 2 3\n4 5 6\n7 8 9\n3 0 1 2\n")
    done = _scale(ws, "--distance", f"view01.png:{a.xy[0] + 0.2:.2f},{a.xy[1]:.2f}",
                  f"view01.png:{b.xy[0]:.2f},{b.xy[1] - 0.2:.2f}", f"{metres:.6f}")
    assert done.exit_code == 0, done.stderr
    factor = json.loads(done.stdout)["factor"]
    assert factor == pytest.approx(1 / UNITS, rel=1e-4)
    error = np.abs(_spans(_centres(ws.sparse_model_dir(0))) / _spans(_centres(scene[1])) - 1)
    assert error.max() < 1e-4
    assert np.allclose(_spans(_centres(d.sparse)), _spans(_centres(ws.sparse_model_dir(0))))
    fused = ply.read_vertices(d.fused)
    for c in "xyz":
        assert np.allclose(fused[c], mesh_before[c] * factor, rtol=1e-5)
    assert np.array_equal(fused["red"], mesh_before["red"])
    mesh = ply.read_vertices(d.mesh)
    assert np.allclose(mesh["x"], np.array([1, 4, 7]) * factor)
    assert d.mesh.read_text().endswith("3 0 1 2\n")  # the faces as they were


@pytest.mark.slow
def test_what_cannot_be_measured_is_an_error_naming_the_file(tmp_path, scene):
    ws = _workspace(tmp_path, scene)
    before = (ws.sparse_model_dir(0) / "points3D.bin").read_bytes()
    off = _scale(ws, "--distance", "view01.png:-100,-100", "view01.png:300,200", "1.0")
    assert off.exit_code == 3 and "view01.png" in off.stderr and "no model point" in off.stderr
    absent = _scale(ws, "--distance", "nope.png:2,2", "view01.png:300,200", "1.0")
    assert absent.exit_code == 3 and "nope.png" in absent.stderr
    other = _scale(ws, "--markers", "5X5_100", "--marker-size", "0.2")  # not the ones laid
    assert other.exit_code == 3 and "no 5X5_100 marker" in other.stderr
    assert _scale(ws).exit_code == 2
    assert _scale(ws, "--markers", "4X4_50").exit_code == 2  # no size
    assert (ws.sparse_model_dir(0) / "points3D.bin").read_bytes() == before
    assert not ws.scale_report.exists()


def test_parse_distance_takes_two_ends_and_metres():
    d = parse_distance("a.png:10.5,20 c.png:3,4 1.25")
    assert d.ends == (("a.png", 10.5, 20.0), ("c.png", 3.0, 4.0)) and d.metres == 1.25
    for bad in ("a.png:1,2 c.png:3,4", "a.png:1 c.png:3,4 1", "a.png:1,2 c.png:3,4 -1"):
        with pytest.raises(Exception, match="IMG:X,Y IMG:X,Y METRES"):
            parse_distance(bad)


@pytest.mark.slow
def test_a_call_stopped_while_scaling_finishes_with_its_own_factor(tmp_path, scene):
    """The record names what a stopped call had not scaled yet (here the fused cloud, left as
    it was): the next call scales it by that call's factor first, and nothing twice."""
    ws = _workspace(tmp_path, scene)
    d = ws.dense_paths
    d.root.mkdir(parents=True)
    rec = pycolmap.Reconstruction(str(ws.sparse_model_dir(0)))
    rec.export_PLY(str(d.fused))
    unscaled_bytes, unscaled = d.fused.read_bytes(), ply.read_vertices(d.fused)
    image = rec.find_image_with_name("view02.png")
    a, b = [p for p in image.points2D if p.has_point3D()][:2]
    distance = ["--distance", f"view02.png:{a.xy[0]:.3f},{a.xy[1]:.3f}",
                f"view02.png:{b.xy[0]:.3f},{b.xy[1]:.3f}", "0.5"]
    first = json.loads(_scale(ws, *distance).stdout)
    record = json.loads(ws.scale_report.read_text())
    d.fused.write_bytes(unscaled_bytes)  # as a call stopped before the cloud's turn leaves it
    ws.scale_report.write_text(json.dumps({**record, "pending": ["fused"]}))
    second = json.loads(_scale(ws, *distance).stdout)
    assert first["factor"] != pytest.approx(1.0)
    assert second["factor"] == pytest.approx(1.0, abs=1e-9)  # the model was in metres
    fused = ply.read_vertices(d.fused)
    for c in "xyz":
        assert np.allclose(fused[c], unscaled[c] * first["factor"], rtol=1e-5)


def test_control_points_in_utm_coordinates_fit_a_model_about_whole_kilometres():
    from cmapsfm.core.similarity import Similarity
    from cmapsfm.survey.control import ControlPoint, fit

    rng = np.random.default_rng(3)
    model = rng.uniform(-2.0, 2.0, (8, 3))
    turn = np.radians(30.0)
    rotation = np.array([[np.cos(turn), -np.sin(turn), 0], [np.sin(turn), np.cos(turn), 0],
                         [0, 0, 1]])
    place = np.array([512_345.678, 5_210_987.654, 12.0])
    xyz = Similarity(2.5, rotation, np.array([3.0, 4.0, 1.0])).points(model) + place
    points = [ControlPoint(str(k), tuple(p), 0.002, k == 7) for k, p in enumerate(xyz)]
    fitted = fit(points, {str(k): m for k, m in enumerate(model)}, Path("gcp.csv"))
    assert fitted.offset == (512_000.0, 5_211_000.0, 0.0)
    assert fitted.check_rmse_m["points"] == 1 and fitted.check_rmse_m["total"] < 1e-6
    moved = fitted.move.points(model)
    np.testing.assert_allclose(moved + fitted.offset, xyz, rtol=0, atol=1e-6)
    # what COLMAP's float32 PLY files keep of the moved model: a tenth of a millimetre here,
    # where the control points' own coordinates would keep half a metre
    assert np.abs(moved.astype(np.float32) + np.array(fitted.offset) - xyz).max() < 1e-4
    assert np.abs(xyz.astype(np.float32) - xyz).max() > 0.1


@pytest.mark.parametrize("survey_m, model_m", [(0.004, 0.0002), (0.0005, 0.003)])
def test_the_estimated_error_is_the_models_not_the_check_points_survey_noise(survey_m, model_m):
    """Markers on a 3 x 2 m plot, a third of them check points: the model places each with
    its own error, the survey gives each coordinate its own noise, 20 draws. The check RMSE
    against the surveyed coordinates holds both; the estimate, told the survey's accuracy,
    finds the model's error against the markers' true places, whichever dominates. It is an
    expectation: the fit's error in one draw comes from the control points' noise, which no
    residual shows, so one draw's true error scatters about it."""
    from cmapsfm.survey.control import ControlPoint, fit

    rng = np.random.default_rng(11)
    truth = np.column_stack([rng.uniform(0, 3, 45), rng.uniform(0, 2, 45),
                             rng.normal(0, 0.05, 45)])
    checks = [k for k in range(45) if k % 3 == 2]
    rows = []
    for _ in range(20):
        model = truth + rng.normal(0, model_m, truth.shape)
        surveyed = truth + rng.normal(0, survey_m, truth.shape)
        points = [ControlPoint(str(k), tuple(p), survey_m, k in checks)
                  for k, p in enumerate(surveyed)]
        fitted = fit(points, {str(k): m for k, m in enumerate(model)}, Path("gcp.csv"))
        assert fitted.estimated_error_m["at"] == "check points"
        true = np.sqrt(np.mean(np.sum((fitted.move.points(model[checks]) - truth[checks]) ** 2,
                                      axis=1)))
        rows.append((fitted.estimated_error_m["total"], fitted.check_rmse_m["total"], true))
    estimate, reported, true = np.array(rows).T
    assert 0.8 < np.sqrt(np.mean(estimate ** 2) / np.mean(true ** 2)) < 1.25
    assert np.mean((estimate / true > 1 / 1.5) & (estimate / true < 1.5)) >= 0.7
    if survey_m > model_m:  # the check points measure their own survey's noise
        assert np.all(reported / true > 1.5)


def test_the_scale_line_of_a_control_fit_gives_its_errors_in_millimetres():
    from cmapsfm.cli import _scale_spread
    from cmapsfm.survey.control import ControlPoint, fit
    from cmapsfm.survey.scale import ScaleResult

    rng = np.random.default_rng(5)
    truth = rng.uniform(0, 2, (9, 3))
    points = [ControlPoint(str(k), tuple(p + rng.normal(0, 0.003, 3)), 0.003, k >= 6)
              for k, p in enumerate(truth)]
    fitted = fit(points, {str(k): p for k, p in enumerate(truth)}, Path("gcp.csv"))
    line = _scale_spread(ScaleResult(fitted.move.scale, "control points gcp.csv", 6,
                                     fitted.control_rmse_m, control=fitted.summary()))
    assert f"6 control points fit to {1000 * fitted.control_rmse_m:.1f} mm RMSE" in line
    assert f"3 check points: {1000 * fitted.check_rmse_m['total']:.1f} mm RMSE" in line
    assert "estimated error" in line and "marker sides" not in line
