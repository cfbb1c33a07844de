"""Frames that link strongly but take turns between models: something moving in front of a
still camera is a no after the first mapping, before any repair."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import SAMPLES

from cmapsfm.core import errors
from cmapsfm.image.imageio import read_image
from cmapsfm.sfm.rigid import interleaving_of
from cmapsfm.testing import moving_clip


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cmapsfm.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=900)


@pytest.mark.slow
def test_an_animal_swimming_past_a_still_camera_is_no_one_scene(tmp_path):
    frames = moving_clip(read_image(sorted(SAMPLES.glob("*.jpg"))[5]), tmp_path / "clip",
                         frames=30, width=1280, height=720)
    ws = tmp_path / "ws"
    # one mapper thread: with two, the split changes from run to run, and once in about five
    # the mapper kept a single 30-image scrap that the floor refuses instead
    args = ["reconstruct", frames, "-w", ws, "--variant", "original", "--mapper-threads", "1"]
    done = _cli(*args)
    assert done.returncode == errors.TOO_FEW_MATCHES, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith(f"cmapsfm: error: {frames}: no one scene: not repaired, since the "
                           "30 frames mapped into"), last
    assert "take turns along the capture order" in last
    turns, within = (float(last.split(s)[1].split()[0].rstrip("),"))
                     for s in ("share a median ", "pairs within a model: "))
    assert turns >= 0.5 * within  # the models part where the frames link strongly
    assert "repair: started" not in done.stderr
    assert not (ws / "sparse" / "0").exists() and (ws / "fragments" / "1").is_dir()
    # the verdict is kept: a rerun says it again without mapping or repairing
    again = _cli(*args)
    assert again.returncode == errors.TOO_FEW_MATCHES, again.stderr
    assert again.stderr.strip().splitlines()[-1] == last
    assert "mapping: started" not in again.stderr and "repair: started" not in again.stderr


def _chain(n: int, inliers) -> tuple[list[str], dict[tuple[str, str], int]]:
    """``n`` frames in capture order and their consecutive links, ``inliers(k)`` between
    frames k and k+1."""
    order = [f"f{k:02d}.jpg" for k in range(n)]
    return order, {(a, b): inliers(k) for k, (a, b) in enumerate(zip(order, order[1:]))}


def _split(order: list[str], model_of_frame) -> tuple[dict[str, int], list[int]]:
    where = {name: m for k, name in enumerate(order) if (m := model_of_frame(k)) is not None}
    return where, [list(where.values()).count(m) for m in sorted(set(where.values()))]


def test_frames_left_out_between_registered_ones_take_turns():
    """The moving clip's first 20 frames: a body wave of 5 frames leaves 3 of every 5 in two
    models and the other 2 out, though every consecutive pair holds ~250 inliers."""
    order, links = _chain(20, lambda k: 240 + k % 3 * 10)
    where, sizes = _split(order, lambda k: None if k % 5 in (3, 4) else 0 if k < 15 else 1)
    found = interleaving_of(order, where, sizes, links)
    assert (found.sizes, found.left_out, found.consecutive) == ([9, 3], 8, 15)
    assert found.strong_turns == 7 and found.takes_turns()
    assert "2 models (9, 3 images) and 8 left out" in found.sentence(20)


def test_a_run_of_frames_left_out_is_not_turns():
    """Lund's first mapping: 2 of 29 frames registered, the rest one run the repairs join,
    strongly linked all along: two ends, not turns."""
    order, links = _chain(29, lambda k: 300)
    for first in (0, 13):
        where, sizes = _split(order, lambda k: 0 if first <= k < first + 2 else None)
        found = interleaving_of(order, where, sizes, links)
        assert found.strong_turns == (1 if first == 0 else 2) and not found.takes_turns()


def test_weak_links_at_splits_and_left_out_frames_are_not_turns():
    """A survey split where the camera went too fast, and a frame in 4 too blurred to
    register: each turn sits on a weak link."""
    order, links = _chain(24, lambda k: 30 if k == 11 else 2700)
    where, sizes = _split(order, lambda k: 0 if k < 12 else 1)
    assert interleaving_of(order, where, sizes, links).strong_turns == 0
    order, links = _chain(24, lambda k: 40 if k % 4 in (2, 3) else 900)
    where, sizes = _split(order, lambda k: None if k % 4 == 3 else 0)
    found = interleaving_of(order, where, sizes, links)
    assert (found.left_out, found.strong_turns) == (6, 0) and not found.takes_turns()
