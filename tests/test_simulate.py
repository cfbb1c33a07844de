"""The survey simulator: the truth it writes is the truth of the frames it renders."""

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import SAMPLES, digest_tree

from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.errors import OptionsError, WorkspaceError
from cmapsfm.core.options import SimulateOptions
from cmapsfm.simulate import paths as flight
from cmapsfm.simulate.camera import gopro
from cmapsfm.simulate.stage import simulate
from cmapsfm.simulate.truth import read_height, read_markers

SMALL = dict(width=480, height=270, textures=str(SAMPLES))


def _detect(image: np.ndarray) -> dict[int, np.ndarray]:
    """ArUco 4X4_50 corners by id, in COLMAP's pixel convention (centres at +0.5)."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), params)
    corners, ids, _ = detector.detectMarkers(image)
    return {} if ids is None else {int(i): c[0] + 0.5 for c, i in zip(corners, ids.ravel())}


@pytest.fixture(scope="module")
def plot(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "plot"
    simulate(out, SimulateOptions(output=str(out), frames=24, markers=True, seed=3, **SMALL))
    return out


def test_the_true_cameras_read_back_and_the_markers_land_where_they_project(plot):
    model = pycolmap.Reconstruction(str(plot / "truth" / "sparse"))
    names = sorted(p.name for p in (plot / "images").iterdir())
    assert sorted(im.name for im in model.images.values()) == names and len(names) == 24
    camera = next(iter(model.cameras.values()))
    assert camera.model.name == "OPENCV" and (camera.width, camera.height) == (480, 270)
    boards = {b.marker_id: b for b in read_markers(plot / "truth" / "markers.csv")}
    assert len(boards) >= 4
    errors = []
    for image in model.images.values():
        found = _detect(cv2.imread(str(plot / "images" / image.name)))
        for marker_id, corners in found.items():
            assert marker_id in boards, f"{image.name} shows marker {marker_id}, not laid"
            pose = image.cam_from_world()
            uv = np.array([camera.img_from_cam(pose * x) for x in boards[marker_id].corners()])
            errors.append(np.linalg.norm(uv - corners, axis=1).max())
    # every marker is seen in several frames, each corner where the true camera puts it
    assert len(errors) >= 2 * len(boards)
    assert np.median(errors) < 1.0 and np.percentile(errors, 90) < 2.0


def test_the_surface_mesh_height_map_and_albedo_agree(plot):
    truth = plot / "truth"
    floor = read_height(truth / "height.tif")
    from cmapsfm.core.ply import face_count, vertex_count

    rows, cols = floor.heights.shape
    assert vertex_count(truth / "surface.ply") == rows * cols
    assert face_count(truth / "surface.ply") == 2 * (rows - 1) * (cols - 1)
    survey = json.loads((truth / "survey.json").read_text())
    assert np.allclose(floor.extent, survey["floor_extent"], atol=1e-6)
    relief = np.ptp(floor.heights)
    assert 0.2 < relief < 3.0  # rubble, coral heads and ledges, in metres
    pgw = [float(v) for v in (truth / "albedo.pgw").read_text().split()]
    albedo = cv2.imread(str(truth / "albedo.png"))
    assert pgw[0] == pytest.approx(survey["albedo_texel_m"]) and pgw[3] == -pgw[0]
    assert pgw[4] == pytest.approx(floor.x0, abs=1e-9)
    assert pgw[5] == pytest.approx(floor.y0 + (albedo.shape[0] - 1) * pgw[0], abs=1e-9)
    # a board's centre, read through the world file, is white margin around black code
    board = read_markers(truth / "markers.csv")[0]
    col = int(round((board.x - pgw[4]) / pgw[0]))
    row = int(round((pgw[5] - board.y) / -pgw[3]))
    s = int(board.size / pgw[0] / 2)
    square = albedo[row - s:row + s, col - s:col + s]
    assert square.min() < 40 and square.max() > 200
    margin = albedo[row - int(1.4 * s), col - s:col + s]
    assert margin.min() > 200


def test_a_rerun_renders_only_what_is_missing_and_new_options_start_over(tmp_path):
    out = tmp_path / "plot"
    opts = SimulateOptions(output=str(out), plot=1.5, frames=0, **SMALL)
    first = simulate(out, opts)
    assert first.rendered == first.frames >= 6
    images = sorted((out / "images").iterdir())
    kept = {p.name: p.stat().st_mtime_ns for p in images[2:]}
    for p in images[:2]:
        p.unlink()
    again = simulate(out, opts)
    assert again.rendered == 2
    assert {p.name: p.stat().st_mtime_ns for p in sorted((out / "images").iterdir())[2:]} \
        == kept
    changed = simulate(out, SimulateOptions(output=str(out), plot=1.5, frames=0, seed=9,
                                            **SMALL))
    assert changed.rendered == changed.frames


def test_murkier_water_takes_contrast_and_red_first(tmp_path):
    def frames(water: str) -> np.ndarray:
        out = tmp_path / water
        simulate(out, SimulateOptions(output=str(out), frames=4, path="transect", water=water,
                                      noise=0, **SMALL))
        return np.stack([cv2.imread(str(p))[..., ::-1] for p in
                         sorted((out / "images").iterdir())]).astype(np.float64)

    clear, turbid = frames("clear"), frames("turbid")
    contrast = [np.mean([cv2.Laplacian(f.mean(-1), cv2.CV_64F).std() for f in fs])
                for fs in (clear, turbid)]
    assert contrast[1] < 0.6 * contrast[0]
    red, green, blue = clear.reshape(-1, 3).mean(0)
    assert red < 0.5 * min(green, blue)  # ten metres down, red is the first colour lost


def test_lawnmower_plot_is_sized_to_the_frames_and_strips_overlap():
    camera = gopro(1280, 720, 86.0)
    step, strip = flight.spacings(camera, 1.5, 0.8, 0.6, 0.3, 0.0)
    side = flight.plot_for("lawnmower", 500, step, strip)
    assert flight.count("lawnmower", side, step, strip) >= 500
    assert flight.count("lawnmower", side * 0.97, step, strip) < 500
    across, along = camera.footprint(1.5)
    assert step == pytest.approx(0.2 * along) and strip == pytest.approx(0.4 * across)


def test_the_output_holds_only_simulations_and_the_textures_are_never_written(tmp_path):
    textures = tmp_path / "photos"
    textures.mkdir()
    for src in sorted(SAMPLES.glob("*.jpg"))[:3]:
        (textures / src.name).write_bytes(src.read_bytes())
    before = digest_tree(textures)
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(WorkspaceError, match="other files"):
        simulate(other, SimulateOptions(output=str(other), plot=1.0, frames=0,
                                        textures=str(textures)))
    assert (other / "notes.txt").read_text() == "keep me"
    with pytest.raises(WorkspaceError, match="overlaps the input"):
        simulate(textures / "out", SimulateOptions(output=str(textures / "out"), plot=1.0,
                                                   frames=0, textures=str(textures)))
    assert digest_tree(textures) == before
    with pytest.raises(OptionsError):
        SimulateOptions(frames=0)


def test_the_command_writes_a_video_that_frames_names_as_the_truth_does(tmp_path):
    out, ws = tmp_path / "clip", tmp_path / "ws"
    env = {**os.environ, "CMAPSFM_SIMULATE_WIDTH": "320", "CMAPSFM_SIMULATE_HEIGHT": "180"}
    cmapsfm = [sys.executable, "-m", "cmapsfm.cli"]
    done = subprocess.run(cmapsfm + ["simulate", "-o", str(out), "--frames", "12", "--video",
                                     "--textures", str(SAMPLES), "--json", "-j", "1"],
                          capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["frames"] == 12 and summary["video"]
    assert not (out / "images").exists() and not (out / "frames-to-encode").exists()
    capture = cv2.VideoCapture(str(out / "video.mp4"))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 12
    capture.release()
    encoded = (out / "video.mp4").stat().st_mtime_ns
    again = subprocess.run(cmapsfm + ["simulate", "-o", str(out), "--frames", "12", "--video",
                                      "--textures", str(SAMPLES), "--json", "-j", "1"],
                           capture_output=True, text=True, env=env)
    assert json.loads(again.stdout)["rendered"] == 0
    assert (out / "video.mp4").stat().st_mtime_ns == encoded
    done = subprocess.run(cmapsfm + ["frames", str(out / "video.mp4"), "-w", str(ws),
                                     "--min-motion", "0"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    truth = {im.name for im in
             pycolmap.Reconstruction(str(out / "truth" / "sparse")).images.values()}
    kept = {p.name for p in (ws / "frames").iterdir()}
    assert kept and kept <= truth
    missing = subprocess.run(cmapsfm + ["simulate", "--frames", "4"], capture_output=True,
                             text=True)
    assert missing.returncode == 2 and "--output" in missing.stderr


@pytest.mark.slow
def test_run_on_a_simulated_plot_registers_every_frame_and_delivers_to_the_truth(tmp_path):
    from cmapsfm.core.options import ReconstructOptions
    from cmapsfm.core.workspace import Workspace
    from cmapsfm.model.groundtruth import accuracy, load_ground_truth
    from cmapsfm.pipeline import PipelineOptions, run
    from cmapsfm.survey.accuracy import survey_accuracy
    from cmapsfm.survey.ortho import ortho

    out = tmp_path / "plot"
    simulate(out, SimulateOptions(output=str(out), frames=24, width=640, height=360,
                                  textures=str(SAMPLES), seed=5))
    ws = Workspace.create(tmp_path / "ws", out / "images")
    # the wide lens needs COLMAP's OPENCV model: SIMPLE_RADIAL's one coefficient bends it
    result = run(ws, PipelineOptions(reconstruct=ReconstructOptions(camera_model="OPENCV",
                                                                    dense=True)))
    report = result.reconstruction.report
    assert report.registered_images == 24 and len(report.models) == 1
    model = pycolmap.Reconstruction(str(result.reconstruction.model_dir))
    cameras = accuracy(model, load_ground_truth(out / "truth"))
    assert cameras["evaluated_images"] == 24
    assert cameras["centre_error_median_fraction"] < 0.001
    assert cameras["rotation_error_median_deg"] < 0.2
    ortho(ws)
    delivered = survey_accuracy(ws, out / "truth")
    # the targets for a plot: completeness >= 80% at 5 GSD, height RMSE <= 3 GSD,
    # the orthomosaic within 2 GSD
    assert delivered["cloud"]["completeness_5gsd"] >= 0.8
    assert delivered["cloud"]["accuracy_5gsd"] >= 0.9
    assert delivered["height"]["rmse_gsd"] <= 3.0 and delivered["height"]["coverage"] > 0.8
    assert delivered["ortho"]["median_shift_gsd"] <= 2.0


@pytest.mark.parametrize("kind", ["transect", "spiral"])
def test_transects_and_spirals_keep_their_spacing_and_shape(kind):
    from cmapsfm.simulate.seafloor import make_seafloor

    camera = gopro(640, 360, 86.0)
    step, strip = flight.spacings(camera, 1.5, 0.8, 0.6, 0.3, 0.0)
    side = flight.plot_for(kind, 60, step, strip)
    floor = make_seafloor((-side, -side, side, side), 0.02, 1)
    poses = flight.fly(kind, side, step, strip, 1.5, 0.3, floor, np.random.default_rng(1), 60)
    assert len(poses) == 60
    centres = np.array([p.C for p in poses])
    gaps = np.linalg.norm(np.diff(centres[:, :2], axis=0), axis=1)
    assert np.median(gaps) == pytest.approx(step, rel=0.1)
    clearance = centres[:, 2] - floor.height_at(centres[:, 0], centres[:, 1])
    assert clearance.min() > 0.6 * 1.5 * 0.9  # over coral heads the diver rises
    times = [p.time for p in poses]
    assert times[-1] == pytest.approx(59 * step / 0.3)
    looks_down = [p.R[2] @ [0, 0, -1] for p in poses]  # the optical axis, in the world
    assert min(looks_down) > np.cos(np.radians(10))
    radius = np.linalg.norm(centres[:, :2], axis=1)
    if kind == "spiral":  # outwards from the centre
        assert radius[0] < 0.1 and radius[-1] > 0.8 * side / 2
    else:
        assert np.ptp(centres[:, 1]) < 0.3 and np.ptp(centres[:, 0]) > 0.9 * side


def test_the_floor_has_its_scales_and_a_wreck_when_asked():
    from cmapsfm.simulate.seafloor import make_seafloor

    extent = (-4.0, -4.0, 4.0, 4.0)
    plain = make_seafloor(extent, 0.02, 7)
    wrecked = make_seafloor(extent, 0.02, 7, wreck=True)
    centre = wrecked.height_at(np.array([0.0]), np.array([0.0]))[0]
    assert centre - plain.height_at(np.array([0.0]), np.array([0.0]))[0] > 0.3
    assert wrecked.heights.max() > 0.75  # the hull stands 0.8 m
    slope = np.degrees(np.arctan(np.hypot(*np.gradient(plain.heights, 0.02))))
    assert np.percentile(slope, 99.5) > 55  # ledges' and coral heads' steep faces
    assert np.median(slope) < 30  # a floor, mostly
    rubble = plain.heights - cv2.GaussianBlur(plain.heights, (0, 0), 5)
    assert 0.003 < rubble.std() < 0.05  # centimetres of rubble
