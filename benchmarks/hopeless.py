"""A clip with nothing to reconstruct: how fast ``cmapsfm run`` says no, against plain
pycolmap's whole run on the same frames, one run each, back to back.

    python benchmarks/hopeless.py [--clip tiles|turning|still|moving] [--plain-overlap 10]
        [--rows results/hopeless.jsonl]

The clips, 1280 x 720:
- ``tiles`` (nothing links): 28 frames, each a different tile of one image of a different
  shared set (fountain-P11, Lund, SUBVO, templeRing, dinoSparseRing), interleaved so that no
  two frames share a view: every pair holds only chance matches;
- ``turning`` (everything links, nothing has depth): 30 frames of a camera turning 40° on the
  spot over a SUBVO frame (``cmapsfm.testing.turning_clip``);
- ``still``: one SUBVO frame 30 times, each with its own noise;
- ``moving`` (open water): a still camera over blue water with drifting particles, and an
  animal textured from a SUBVO frame swimming across it, its body bending as it goes
  (``cmapsfm.testing.moving_clip``), 30 frames.

Plain pycolmap: SIFT, sequential matching
(``--plain-overlap`` neighbours, quadratic), incremental mapping (``reconstruct.py``'s
``plain_pycolmap``). cmapsfm: ``run`` with its defaults; its exit is 5 with one line, and the
lines below the table say what the selection played and weighed, and what was built.
Target: exit 5 in at most plain pycolmap's wall time.
"""

from __future__ import annotations

import argparse
import itertools
import json
import tempfile
import time
from pathlib import Path

import cv2
import results
from bench_inputs import DATASETS
from reconstruct import plain_pycolmap

from cmapsfm.core import atomic
from cmapsfm.core.errors import TooFewMatchesError
from cmapsfm.core.options import ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import read_image, write_image
from cmapsfm.pipeline import run
from cmapsfm.testing import moving_clip, still_clip, turning_clip

#: (dataset, image, tiles across, tiles down): one image of each set, cut into tiles.
SOURCES = (("strecha_fountain-P11", "0000.jpg", 3, 2), ("opensfm_lund", "01.jpg", 3, 2),
           ("subvo_full", "frame_00_00_21.000.jpg", 2, 2),
           ("subvo_full", "frame_00_04_00.000.jpg", 2, 2),
           ("middlebury_templeRing", "templeR0001.png", 2, 2),
           ("middlebury_dinoSparseRing", "dinoSR0001.png", 2, 2))


def unrelated_frames(into: Path) -> Path:
    """The clip: each source image cut into tiles, frames taken from each source in turn."""
    into.mkdir(parents=True)
    tiles = []
    for dataset, name, across, down in SOURCES:
        img = read_image(DATASETS / dataset / "images" / name)
        h, w = img.shape[0] // down, img.shape[1] // across
        tiles.append([cv2.resize(img[r * h:(r + 1) * h, c * w:(c + 1) * w], (1280, 720),
                                 interpolation=cv2.INTER_AREA)
                      for r in range(down) for c in range(across)])
    frames = [t for round_ in itertools.zip_longest(*tiles) for t in round_ if t is not None]
    for k, tile in enumerate(frames):
        write_image(into / f"clip_{k:03d}.jpg", tile)
    return into


def clip(kind: str, into: Path) -> Path:
    if kind == "tiles":
        return unrelated_frames(into)
    frame = read_image(DATASETS / "subvo_full" / "images" / "frame_00_02_55.000.jpg")
    if kind == "turning":
        return turning_clip(frame, into, frames=30, width=1280, height=720, focal=900.0,
                            yaw_deg=40.0)
    if kind == "moving":
        return moving_clip(frame, into, frames=30, width=1280, height=720)
    return still_clip(frame, into, frames=30, width=1280, height=720)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clip", choices=("tiles", "turning", "still", "moving"), default="tiles")
    parser.add_argument("--plain-overlap", type=int, default=10)
    parser.add_argument("--rows", type=Path, default=results.path_of("hopeless"))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        images = clip(args.clip, Path(tmp) / "images")
        count = len(list(images.iterdir()))
        (Path(tmp) / "plain").mkdir()
        plain_s, plain = plain_pycolmap(images, Path(tmp) / "plain", ReconstructOptions(
            matcher="sequential", sequential_overlap=args.plain_overlap))
        print(f"{'pipeline':<10}{'wall s':>8}{'ratio':>7}  outcome", flush=True)
        print(f"{'plain':<10}{plain_s:>8.0f}{1:>7.2f}  {plain['registered']}/{count} "
              f"registered, models {plain['models']}, {plain['points3D']} points", flush=True)
        ws = Workspace.create(Path(tmp) / "ws", images)
        start = time.perf_counter()
        said_no = False
        try:
            run(ws)
            outcome = "a model (not expected)"
        except TooFewMatchesError as err:
            outcome, said_no = f"exit 5: {err}", True
        seconds = time.perf_counter() - start
        selection = atomic.read_json(ws.selection_file("ranking.json"))
        state = atomic.read_json(ws.models().state_file)
        print(f"{'cmapsfm':<10}{seconds:>8.0f}{seconds / plain_s:>7.2f}  {outcome}")
        rounds = json.loads(ws.selection_file("rounds.json").read_text())
        print(f"  select-colormap {selection.get('seconds', 0):.0f} s, race rounds "
              f"{sum(len(t['rounds']) for t in rounds)}, weighed: {selection.get('evidence')}")
        print(f"  built: {'pairs ' + str(state['pairs']) if 'pairs' in state else 'nothing'}")
        results.append(args.rows, {
            "clip": args.clip, "frames": count, "plain_s": round(plain_s, 1),
            "plain_registered": plain["registered"], "plain_models": plain["models"],
            "plain_points": plain["points3D"], "cmapsfm_s": round(seconds, 1),
            "ratio": round(seconds / plain_s, 3), "said_no": said_no, "outcome": outcome})


if __name__ == "__main__":
    main()
