"""The deliverables' accuracy against a simulation's truth, on hand-made answers: the truth
itself moved into a model frame by a known similarity, then moved off by known amounts."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import SAMPLES

from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.options import OrthoOptions, SimulateOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.simulate.stage import simulate
from cmapsfm.simulate.truth import read_height
from cmapsfm.survey.accuracy import survey_accuracy
from cmapsfm.survey.ortho import ortho

#: The model's frame: the truth scaled by 2.5, turned 30 degrees about a tilted axis, moved.
SCALE, AXIS, SHIFT = 2.5, np.array([0.2, -0.3, 0.93]), np.array([4.0, -1.0, 7.0])


def _rotation() -> np.ndarray:
    axis = AXIS / np.linalg.norm(AXIS)
    return cv2.Rodrigues(axis * np.radians(30))[0]


def _write_cloud(path: Path, xyz: np.ndarray, rgb: np.ndarray) -> None:
    rows = np.empty(len(xyz), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"),
                               ("green", "u1"), ("blue", "u1")])
    for k, c in enumerate("xyz"):
        rows[c] = xyz[:, k]
    rows["red"], rows["green"], rows["blue"] = rgb.T
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(rows)}\n"
              "property float x\nproperty float y\nproperty float z\nproperty uchar red\n"
              "property uchar green\nproperty uchar blue\nend_header\n")
    path.write_bytes(header.encode() + rows.tobytes())


@pytest.fixture(scope="module")
def plot(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("acc") / "plot"
    simulate(out, SimulateOptions(output=str(out), plot=4.0, frames=0, width=480, height=270,
                                  textures=str(SAMPLES), seed=2))
    return out


def _workspace(tmp_path: Path, plot: Path, moved_m: np.ndarray) -> Workspace:
    """The true cameras and the true surface (coloured by the true albedo, its points moved
    by ``moved_m`` metres in the truth's frame) in the model frame, with their site plan."""
    ws = Workspace.create(tmp_path / "ws", plot / "images")
    rot = _rotation()
    model = pycolmap.Reconstruction(str(plot / "truth" / "sparse"))
    floor = read_height(plot / "truth" / "height.tif")
    vertices, _ = floor.mesh()
    for xyz in vertices[:: len(vertices) // 500]:  # sparse points: the plan looks down on them
        model.add_point3D(xyz.astype(np.float64), pycolmap.Track(), np.full(3, 128, np.uint8))
    model.transform(pycolmap.Sim3d(SCALE, pycolmap.Rotation3d(rot), SHIFT))
    ws.sparse_model_dir(0).mkdir(parents=True)
    model.write(str(ws.sparse_model_dir(0)))
    albedo = cv2.imread(str(plot / "truth" / "albedo.png"))[..., ::-1]
    world = [float(v) for v in (plot / "truth" / "albedo.pgw").read_text().split()]
    cols = np.clip(np.round((vertices[:, 0] - world[4]) / world[0]), 0, albedo.shape[1] - 1)
    rows = np.clip(np.round((world[5] - vertices[:, 1]) / world[0]), 0, albedo.shape[0] - 1)
    colours = albedo[rows.astype(int), cols.astype(int)]
    moved = vertices.astype(np.float64) + moved_m
    _write_cloud(ws.dense_paths.fused, SCALE * moved @ rot.T + SHIFT, colours)
    gsd = float(json.loads((plot / "truth" / "survey.json").read_text())["gsd_m"])
    ortho(ws, OrthoOptions(gsd=4 * gsd * SCALE, fill=0))  # cells of several 1 cm grid points
    return ws


@pytest.fixture(scope="module")
def scores(tmp_path_factory, plot) -> dict:
    """The truth as it is, moved 3 GSD across, and moved 4 GSD up."""
    gsd = float(json.loads((plot / "truth" / "survey.json").read_text())["gsd_m"])
    moves = {"none": np.zeros(3), "across": np.array([1.8, 2.4, 0.0]) * gsd,
             "up": np.array([0.0, 0.0, 4.0]) * gsd}
    return {name: survey_accuracy(_workspace(tmp_path_factory.mktemp(name), plot, move),
                                  plot / "truth") for name, move in moves.items()}


def test_the_truth_itself_scores_full_marks_through_any_similarity(scores):
    truth = scores["none"]
    assert truth["scale"] == pytest.approx(1 / SCALE, rel=1e-6)
    assert truth["cloud"]["accuracy_2gsd"] > 0.999 and truth["cloud"]["completeness_2gsd"] > 0.999
    # a plan cell (4 GSD here) holds its highest point, which on the ledges and coral heads
    # stands above the surface at the cell's centre, and shows its colour off the centre
    height = truth["height"]
    assert height["coverage"] > 0.99 and 0 <= height["median_gsd"] < 2.0
    assert truth["ortho"]["tiles"] >= 4 and truth["ortho"]["median_shift_gsd"] < 0.5


def test_a_plan_moved_three_gsd_across_is_measured_three_gsd_off(scores):
    assert scores["across"]["ortho"]["median_shift_gsd"] == pytest.approx(3.0, abs=0.4)
    assert scores["up"]["ortho"]["median_shift_gsd"] < 0.5


def test_a_cloud_moved_four_gsd_up_raises_the_height_map_and_fails_the_tighter_tau(scores):
    raised = scores["up"]["height"]["median_gsd"] - scores["none"]["height"]["median_gsd"]
    assert raised == pytest.approx(4.0, abs=0.3)
    cloud = scores["up"]["cloud"]
    assert cloud["accuracy_2gsd"] < 0.2 and cloud["accuracy_5gsd"] > 0.9
    assert cloud["completeness_2gsd"] < 0.2 and cloud["completeness_5gsd"] > 0.9


def test_no_truth_of_a_simulation_measures_nothing(tmp_path, plot):
    ws = Workspace.create(tmp_path / "ws", plot / "images")
    assert survey_accuracy(ws, plot / "truth" / "sparse") == {}
