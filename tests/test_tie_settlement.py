"""A tie in the race settled by the model's tracks, not by a fixed order: hand-made match
graphs with known counts, and a tie on murky real frames where the fixed order takes the
originals and the tracks take the enhanced images."""

import json

import numpy as np
import pytest
from conftest import SAMPLES

from cmapsfm.core.executor import LocalExecutor
from cmapsfm.core.options import FeatureOptions, SelectOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import read_image, write_image
from cmapsfm.select.selection import select_colormap
from cmapsfm.select.settle import consistent_tracks, played_runs
from cmapsfm.select.tournament import PairScore, Round, Tournament


def test_tracks_in_three_views_count_and_contradictions_do_not():
    three = {(0, 1): [[0, 0], [1, 1]], (1, 2): [[0, 0], [1, 2]], (0, 2): [[0, 0]]}
    assert consistent_tracks([3, 3, 3], three) == 2  # 0-0-0 (a triangle) and 1-1-2 (a chain)
    assert consistent_tracks([3, 3, 3], {(0, 1): [[0, 0], [1, 1]]}) == 0  # two views only
    # keypoints 0 and 1 of image 0 both end in one track: not a point
    contradiction = {(0, 1): [[0, 0]], (1, 2): [[0, 0]], (0, 2): [[1, 0]]}
    assert consistent_tracks([2, 1, 1], contradiction) == 0
    assert consistent_tracks([2, 2], {}) == 0
    with pytest.raises(ValueError, match="keypoint they lack"):
        consistent_tracks([1, 1], {(0, 1): [[0, 1]]})


def test_the_runs_are_the_consecutive_frames_the_race_played_at_full_size():
    names = [f"f{i:02d}" for i in range(20)]
    played = [(3, False), (4, False), (5, False), (12, False), (16, True), (17, True),
              (18, True), (8, False), (9, False)]
    rounds = [Round(k, (names[i], names[i + 1]), {c: PairScore(900, 400) for c in "ab"}, {}, [],
                    coarse=coarse) for k, (i, coarse) in enumerate(played)]
    t = Tournament(seed=0, score="inliers", candidates=["a", "b"], rounds=rounds, tie=["a", "b"])
    # f12-f13 alone has no third view; the coarse run is not judged
    assert played_runs(names, t) == [names[3:7], names[8:11]]
    assert played_runs(names, t, longest=3) == [names[3:6], names[8:11]]  # f05-f06 cut off


def _murky(folder, count):
    folder.mkdir()
    rng = np.random.default_rng(0)
    for src in sorted(SAMPLES.glob("*.jpg"))[:count]:
        img = read_image(src).astype(np.float32)
        out = 128 + (img - 128) * 0.08 + rng.normal(0, 1.0, img.shape)
        write_image(folder / (src.stem + ".png"), np.clip(np.rint(out), 0, 255).astype(np.uint8))
    return folder


def test_a_tie_on_murky_frames_goes_to_the_candidate_with_more_tracks(tmp_path):
    # Contrast at 8% about mid-gray, COLMAP's fixed SIFT threshold: the originals starve and
    # the enhanced images do not. A tolerance no one can miss ties them, and the fixed order
    # would take the originals.
    images = _murky(tmp_path / "murky", 6)
    ws = Workspace.create(tmp_path / "ws", images)
    opts = SelectOptions(candidates="original,enhanced", max_size=400, coarse_size=0,
                         min_pairs=2, max_rounds=4, tolerance=50.0, far_behind=0,
                         confidence=1e6, evidence_floor=0)
    run = dict(executor=LocalExecutor(1), feature_opts=FeatureOptions(min_features=0))
    result = select_colormap(ws, opts, **run)
    record = json.loads(ws.selection_file("ranking.json").read_text())
    settled = record["tie_settled"]
    tracks = settled["tracks"]
    assert set(tracks) == {"original", "enhanced"} and settled["fixed"] == "original"
    assert settled["runs"] and all(len(run) >= 3 for run in settled["runs"])
    assert tracks["enhanced"] > 3 * tracks["original"] and tracks["enhanced"] > 20
    assert result.winner == record["winner"] == settled["winner"] == "enhanced"
    assert result.tournaments[0].tie == ["enhanced", "original"]
    assert "tracks seen in 3 or more frames of" in result.verdict
    # by the fixed order, the same race takes the originals
    fixed = select_colormap(Workspace.create(tmp_path / "fixed", images),
                            SelectOptions(**{**vars(opts), "tie_tracks": False}), **run)
    assert fixed.winner == "original" and "tie_settled" not in json.loads(
        (tmp_path / "fixed" / "selection" / "ranking.json").read_text())
    # a rerun settles it again from the ledger: nothing extracted, nothing matched
    again = select_colormap(ws, opts, **run)
    assert again.winner == "enhanced" and again.timing.extractions == 0
    again_settled = json.loads(ws.selection_file("ranking.json").read_text())["tie_settled"]
    assert {**again_settled, "seconds": 0} == {**settled, "seconds": 0}
