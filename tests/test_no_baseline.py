"""Frames that link but hold no depth: a camera that only turns, and one view again and again.
Every pair verifies with thousands of matches, so no "nothing links" stop fires; the mapper
would fit points at any depth to them and call it a model. The build must say no before
mapping, in numbers, and not build the originals to check."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from conftest import SAMPLES

from cmapsfm.core import errors
from cmapsfm.core.executor import LocalExecutor
from cmapsfm.core.options import EnhanceOptions, SelectOptions
from cmapsfm.core.turning import ROTATION_RESIDUAL, rotation_residuals
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import read_image, scan_images, sequence_order
from cmapsfm.select.depth import Depth, DepthQuestion, spread
from cmapsfm.select.scorer import PairScorer
from cmapsfm.select.selection import read_selection, read_tournaments
from cmapsfm.testing import still_clip, turning_clip

WIDTH, HEIGHT, FOCAL = 640, 360, 450.0


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cmapsfm.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=900)


def _k(focal: float, width: int, height: int) -> np.ndarray:
    return np.array([[focal, 0, width / 2], [0, focal, height / 2], [0, 0, 1.0]])


def _turning_clip(folder):
    """12 frames of a camera turning 16 degrees on the spot over a sample frame."""
    return turning_clip(read_image(sorted(SAMPLES.glob("*.jpg"))[0]), folder,
                        width=WIDTH, height=HEIGHT, focal=FOCAL)


def _still_clip(folder):
    """One sample frame, 10 times over, each with its own sensor noise."""
    return still_clip(read_image(sorted(SAMPLES.glob("*.jpg"))[3]), folder, width=WIDTH,
                      height=HEIGHT)


def test_a_turning_camera_s_homographies_are_rotations_and_a_moving_one_s_are_not():
    rng = np.random.default_rng(2)
    k = np.tile([[500.0, 320, 180]], (20, 1))
    K = _k(500, 640, 360)
    turns = [cv2.Rodrigues(rng.normal(0, 0.2, 3))[0] for _ in range(20)]
    pure = np.array([K @ r @ np.linalg.inv(K) for r in turns])
    assert (rotation_residuals(pure, k, k, 1.0) < 1e-9).all()
    assert (rotation_residuals(pure, k, k, 1.5) > ROTATION_RESIDUAL).mean() > 0.5  # wrong focal
    # a nadir camera moving a fifth of its altitude over flat ground
    normal = np.array([0, 0, 1.0])
    moved = np.array([K @ (r + np.outer(rng.normal(0, 1, 3) * [0.2, 0.2, 0.05], normal))
                      @ np.linalg.inv(K) for r in turns])
    for factor in (0.25, 0.5, 1.0, 2.0, 4.0):
        assert (rotation_residuals(moved, k, k, factor) > ROTATION_RESIDUAL).all()
    broken = np.full((1, 3, 3), np.nan)
    assert rotation_residuals(broken, k[:1], k[:1], 1.0)[0] == np.inf


@pytest.mark.slow
@pytest.mark.parametrize("clip", [_turning_clip, _still_clip])
def test_frames_without_depth_are_a_no_before_mapping(tmp_path, clip):
    frames = clip(tmp_path / "clip")
    done = _cli("reconstruct", frames, "-w", tmp_path / "ws", "--variant", "enhanced")
    assert done.returncode == errors.TOO_FEW_MATCHES, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith(f"cmapsfm: error: {frames}: no depth: not mapped")
    assert "verified pairs are the camera turning alone or not moving" in last
    assert "mapping: started" not in done.stderr and "(original)" not in done.stderr
    assert not (tmp_path / "ws" / "sparse" / "0").exists()
    if clip is _turning_clip:  # the focal length the rotations imply is the clip's
        focal = float(last.split("at a focal length of ")[1].split(" px")[0])
        assert focal == pytest.approx(FOCAL, rel=0.05)
    else:  # no focal length is implied where nothing moves
        assert "the views do not move" in last and "focal length of" not in last


@pytest.mark.slow
@pytest.mark.parametrize("clip", [_turning_clip, _still_clip])
def test_run_says_no_depth_in_the_race_before_anything_is_built(tmp_path, clip):
    frames = clip(tmp_path / "clip")
    done = _cli("run", frames, "-w", tmp_path / "ws")
    assert done.returncode == errors.TOO_FEW_MATCHES, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith(f"cmapsfm: error: {frames}: no depth, nothing built. No depth: "
                           "the race's first 3 consecutive pairs turned")
    assert "are the camera turning alone or not moving" in last
    assert "enhance: started" not in done.stderr and "mapping" not in done.stderr
    ws = Workspace.open(tmp_path / "ws")
    depth = read_selection(ws)["depth"]
    assert depth["possible"] is False and depth["sampled"] == 10
    assert depth["rotations"] >= 0.9 * depth["pairs"] >= 0.9 * 45
    assert [len(t.rounds) for t in read_tournaments(ws)] == [3]
    assert not ws.enhanced_dir.exists() and not (tmp_path / "ws" / "sparse").exists()
    if clip is _turning_clip:  # in the frames' own pixels, not the race's
        assert depth["focal"] == pytest.approx(FOCAL, rel=0.05)
    else:
        assert depth["still"] and "the views do not move" in last


def test_a_survey_s_frames_hold_depth_wherever_the_race_asks(tmp_path):
    """The samples, a dive's frames: no run of their consecutive pairs turns, and frames
    spread along them move against each other."""
    ws = Workspace.create(tmp_path / "ws", SAMPLES)
    names = sequence_order(scan_images(SAMPLES).names, None)
    opts = SelectOptions(max_size=512)
    with PairScorer(ws, opts, EnhanceOptions(), LocalExecutor(1)) as scorer:
        question = DepthQuestion(scorer, names, ["enhanced", "original"])
        assert question.variant == "original"
        runs = [list(zip(names[i:i + 3], names[i + 1:i + 4])) for i in range(len(names) - 3)]
        assert not any(question.first_pairs_turn(run) for run in runs)
        found = question.sampled()
    assert found.possible and found.sampled == 10 and found.pairs >= 30
    assert found.rotations == 0 and found.largest == 10


def test_the_depth_rule_needs_nearly_every_sampled_pair_turning_and_few_frames_moved():
    def depth(pairs, rotations, largest, sampled=10):
        return Depth(images=30, sampled=sampled, pairs=pairs, rotations=rotations, focal=900.0,
                     largest=largest, still=False, size=512, variant="original")

    assert not depth(45, 45, 1).possible
    assert not depth(45, 41, 4).possible  # 41 >= 0.9 x 45; 4 of 10 frames moved
    assert depth(45, 40, 4).possible  # fewer than 90% turn
    assert depth(45, 41, 5).possible  # half the frames sampled move against each other
    assert depth(8, 8, 1).possible  # too few pairs verify to span the 10 frames sampled
    assert not depth(9, 9, 1).possible
    assert spread([f"{i}" for i in range(30)]) == ["0", "3", "6", "10", "13", "16", "19", "23",
                                                     "26", "29"]
    assert spread(["a", "b", "c"]) == ["a", "b", "c"]


def test_select_colormap_alone_exits_with_run_s_code_on_a_clip_without_depth(tmp_path):
    """``select-colormap`` on its own gives the same no as ``run``: its record and summary
    written, then the verdict as the error line and exit 5."""
    frames = _still_clip(tmp_path / "clip")
    done = _cli("select-colormap", frames, "-w", tmp_path / "ws", "--json")
    assert done.returncode == errors.TOO_FEW_MATCHES, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith(f"cmapsfm: error: {frames}: no depth, nothing built. No depth:")
    summary = json.loads(done.stdout)
    assert summary["verdict"] in last
    assert read_selection(Workspace.open(tmp_path / "ws"))["depth"]["possible"] is False
