"""Frames that link strongly but take turns between models: something moving in front of a
still camera is a no after the first mapping, before any repair."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import SAMPLES

from cmapsfm.core import errors
from cmapsfm.image.imageio import read_image
from cmapsfm.testing import moving_clip


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cmapsfm.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=900)


@pytest.mark.slow
def test_an_animal_swimming_past_a_still_camera_is_no_one_scene(tmp_path):
    frames = moving_clip(read_image(sorted(SAMPLES.glob("*.jpg"))[5]), tmp_path / "clip",
                         frames=30, width=1280, height=720)
    ws = tmp_path / "ws"
    args = ["reconstruct", frames, "-w", ws, "--variant", "original"]
    done = _cli(*args)
    assert done.returncode == errors.TOO_FEW_MATCHES, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith(f"cmapsfm: error: {frames}: no one scene: not repaired, since the "
                           "30 frames mapped into"), last
    assert "take turns along the capture order" in last
    crossing, within = (float(last.split(s)[1].split()[0].rstrip("),"))
                        for s in ("share a median ", "pairs within a model: "))
    assert crossing >= 0.5 * within  # the models part where the frames link strongly
    assert "repair: started" not in done.stderr
    assert not (ws / "sparse" / "0").exists() and (ws / "fragments" / "1").is_dir()
    # the verdict is kept: a rerun says it again without mapping or repairing
    again = _cli(*args)
    assert again.returncode == errors.TOO_FEW_MATCHES, again.stderr
    assert again.stderr.strip().splitlines()[-1] == last
    assert "mapping: started" not in again.stderr and "repair: started" not in again.stderr
