"""select-colormap on real frames: determinism, records, errors, and the tone-curve shortcut."""

import json
import shutil

import cv2
import numpy as np
import pytest
from conftest import SAMPLES

from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.errors import InputError, OptionsError
from cmapsfm.core.executor import LocalExecutor
from cmapsfm.core.options import EnhanceOptions, FeatureOptions, SelectOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.colormaps import colormap_image
from cmapsfm.image.enhance import enhance_image
from cmapsfm.image.imageio import natural_key, read_image, sequence_order, write_image
from cmapsfm.image.sift import match, resize_long_side
from cmapsfm.select.scorer import PairScorer
from cmapsfm.select.selection import parse_candidates, select_colormap

#: The tests' tournaments are small: in this process, no pool to start; and at COLMAP's fixed
#: SIFT threshold (adaptation doubles their time; tests/test_density.py tests it).
ONE = LocalExecutor(1)
FIXED = FeatureOptions(min_features=0)
RUN = dict(executor=ONE, feature_opts=FIXED)

FAST = dict(max_size=400, candidates="original,enhanced,bone,jet,hsv", schedule="paper")


def test_same_seed_same_tournament_and_all_records_written(sample_images, tmp_path):
    a, b = (select_colormap(Workspace.create(tmp_path / ws, sample_images), SelectOptions(**FAST),
                            **RUN) for ws in ("a", "b"))
    assert [t.to_dict() for t in a.tournaments] == [t.to_dict() for t in b.tournaments]
    assert len(a.tournaments[0].rounds) == 4 and len(a.ranking) == 5
    sel = tmp_path / "a" / "selection"
    ranking = json.loads((sel / "ranking.json").read_text())
    assert ranking["winner"] == a.winner == ranking["ranking"][0]["name"]
    rounds = json.loads((sel / "rounds.json").read_text())[0]["rounds"]
    assert [r["dropped"] for r in rounds] == [r.dropped for r in a.tournaments[0].rounds]
    text = (sel / "rounds.txt").read_text()
    assert text.count(" round ") == 4 and f"winner: {a.winner}" in text
    assert (sel / "tournament.png").read_bytes()[:4] == b"\x89PNG"
    # Scores are real: jet folds the tone range and matches far worse than bone on these frames.
    first = a.tournaments[0].rounds[0].scores
    assert first["bone"].inliers > 50 and first["bone"].inliers <= first["bone"].matches
    assert first["jet"].inliers < first["bone"].inliers


def test_drop_two_keep_two_and_repeats_report_agreement(sample_images, tmp_path):
    ws = Workspace.create(tmp_path / "ws", sample_images)
    result = select_colormap(ws, SelectOptions(**FAST, drop=2, keep=2, repeats=2), **RUN)
    assert [len(t.rounds) for t in result.tournaments] == [2, 2]
    assert [t.seed for t in result.tournaments] == [0, 1]
    assert all(len(t.rounds[0].dropped) == 2 and len(t.rounds[1].dropped) == 1
               for t in result.tournaments)
    record = json.loads(ws.selection_file("ranking.json").read_text())
    assert record["repeats"]["tournaments"] == 2
    assert sum(d["first"] for d in record["repeats"]["candidates"]) == 2
    assert "agreement" in result.summary()


def test_hard_pairs_and_robust_score_on_real_pixels(sample_images, tmp_path):
    """--pairs hard scores every consecutive pair on the originals first, plays the hardest in
    round one, and the tournament reuses those scores for 'original'."""
    ws = Workspace.create(tmp_path / "ws", sample_images)
    result = select_colormap(ws, SelectOptions(**FAST, pairs="hard", score="weakest"), **RUN)
    difficulty = json.loads(ws.selection_file("difficulty.json").read_text())
    assert len(difficulty) == 3  # 4 images, 3 consecutive pairs
    counts = [d["original_inliers"] for d in difficulty]
    assert counts == sorted(counts) and counts[0] > 0
    assert list(result.tournaments[0].rounds[0].pair) == difficulty[0]["pair"]
    assert result.tournaments[0].rounds[0].scores["original"].inliers == counts[0]
    assert result.timing.pairs_reused >= 1
    assert "pairs hard" in ws.selection_file("rounds.txt").read_text()


def test_rerun_reuses_finished_pairs(sample_images, tmp_path):
    ws = Workspace.create(tmp_path / "ws", sample_images)
    first = select_colormap(ws, SelectOptions(**FAST), **RUN)
    again = select_colormap(ws, SelectOptions(**FAST), **RUN)
    assert again.timing.extractions == 0 and again.timing.pairs_scored == 0
    assert again.ranking == first.ranking


def test_a_pair_without_matches_still_ranks(tmp_path):
    # Two unrelated noise images: features but no geometrically consistent matches.
    src = tmp_path / "noise"
    src.mkdir()
    rng = np.random.default_rng(0)
    for i in range(2):
        noise = cv2.GaussianBlur(rng.integers(0, 256, (200, 240, 3)).astype(np.uint8), (3, 3), 0)
        write_image(src / f"n{i}.png", noise)
    result = select_colormap(Workspace.create(tmp_path / "ws", src), SelectOptions(**FAST),
                             **RUN)
    assert all(s.inliers == 0 for r in result.tournaments[0].rounds for s in r.scores.values())
    assert [r["name"] for r in result.ranking][0] == "original"  # ties favour no colormap
    assert result.verdict.startswith("No colormap wins")


def test_one_image_bad_candidates_and_bad_order_file_are_clear_errors(sample_images, tmp_path):
    single = tmp_path / "single"
    single.mkdir()
    shutil.copy2(next(sample_images.iterdir()), single)
    with pytest.raises(InputError, match="need at least 2 images"):
        select_colormap(Workspace.create(tmp_path / "ws1", single), SelectOptions(**FAST),
                        **RUN)
    with pytest.raises(OptionsError, match="unknown colormap 'jett'"):
        parse_candidates("bone,jett")
    with pytest.raises(OptionsError, match="keep"):
        select_colormap(Workspace.create(tmp_path / "ws2", sample_images),
                        SelectOptions(**{**FAST, "candidates": "bone,jet"}, keep=2), **RUN)
    order = tmp_path / "order.txt"
    order.write_text("missing.jpg\n")
    with pytest.raises(InputError, match="not in the input folder, first 'missing.jpg'"):
        sequence_order(["a.jpg"], order)


def test_sequence_order_natural_and_from_a_file(tmp_path):
    names = ["f10.jpg", "f2.jpg", "f1.jpg"]
    assert sorted(names, key=natural_key) == ["f1.jpg", "f2.jpg", "f10.jpg"]
    assert sequence_order(names, None) == ["f1.jpg", "f2.jpg", "f10.jpg"]
    order = tmp_path / "order.txt"
    order.write_text("# capture order\nf10.jpg\nf1.jpg\n\nf2.jpg\n")
    assert sequence_order(names, order) == ["f10.jpg", "f1.jpg", "f2.jpg"]


def test_unordered_images_via_order_file(sample_images, tmp_path):
    names = sorted(p.name for p in sample_images.iterdir())
    order = tmp_path / "order.txt"
    order.write_text("\n".join(names[::-1]) + "\n")
    result = select_colormap(Workspace.create(tmp_path / "ws", sample_images),
                             SelectOptions(**FAST, order=str(order)), **RUN)
    for r in result.tournaments[0].rounds:
        assert names.index(r.pair[0]) == names.index(r.pair[1]) + 1  # successor in that order


@pytest.mark.parametrize("colormap", ["jet", "bone"])
def test_tone_curve_path_equals_extracting_from_written_colormapped_files(tmp_path, colormap):
    """The shortcut (curve on the enhanced gray) sees exactly what COLMAP sees in the files."""
    names = sorted(p.name for p in SAMPLES.glob("*.jpg"))[:2]
    src = tmp_path / "images"
    src.mkdir()
    for n in names:
        shutil.copy2(SAMPLES / n, src / n)
    opts = SelectOptions(**{**FAST, "candidates": f"original,{colormap}"})
    ws = Workspace.create(tmp_path / "ws", src)
    # COLMAP's fixed threshold, as the files are extracted below
    with PairScorer(ws, opts, EnhanceOptions(), density=FeatureOptions(min_features=0)) as scorer:
        shortcut = scorer.evaluate(tuple(names), [colormap])[colormap]
        shortcut_features = [scorer._features[(n, colormap)] for n in names]

    # The long way: write the colormapped images (PNG, lossless), let pycolmap read the files.
    folder = tmp_path / "colormapped"
    folder.mkdir()
    for n in names:
        small = resize_long_side(read_image(src / n, at_least=opts.max_size), opts.max_size)
        write_image(folder / (n + ".png"), colormap_image(enhance_image(small), colormap))
    db_path = tmp_path / "db.db"
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = 1
    extraction.sift.first_octave = opts.first_octave
    extraction.sift.max_num_features = opts.max_features
    pycolmap.extract_features(db_path, folder, extraction_options=extraction)
    with pycolmap.Database.open(str(db_path)) as db:
        images = {im.name: im.image_id for im in db.read_all_images()}
        from_files = []
        for n in names:
            kp = db.read_keypoints(images[n + ".png"])
            from_files.append((kp, db.read_descriptors(images[n + ".png"])))
    for feats, (kp, desc) in zip(shortcut_features, from_files):
        assert len(feats) == len(kp) > 100
        np.testing.assert_allclose(feats.keypoints[:, :2], kp[:, :2], atol=1e-3)
        np.testing.assert_array_equal(feats.descriptors, np.asarray(desc.data))
    from cmapsfm.image.sift import Features

    long_way = match(*(Features(kp.astype(np.float32), np.asarray(d.data)) for kp, d in from_files))
    assert len(long_way) == shortcut.matches


def test_a_rerun_says_it_reused_the_work_and_keeps_its_timings(sample_images, tmp_path):
    ws = Workspace.create(tmp_path / "ws", sample_images)
    first = select_colormap(ws, SelectOptions(**FAST), **RUN)
    recorded = json.loads(ws.selection_file("ranking.json").read_text())
    again = select_colormap(ws, SelectOptions(**FAST), **RUN)
    assert again.reused_seconds == recorded["seconds"] == round(first.seconds, 3)
    assert again.cost().startswith(f"reused: {len(first.tournaments[0].rounds)} rounds from an "
                                   "earlier run")
    assert json.loads(ws.selection_file("ranking.json").read_text())["timing"] == \
        recorded["timing"]
    assert first.reused_seconds is None and first.cost().endswith(" s")


def test_the_race_on_real_frames_scores_its_first_rounds_coarse(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    for src in sorted(SAMPLES.glob("*.jpg"))[:8]:
        shutil.copy2(src, images / src.name)
    ws = Workspace.create(tmp_path / "ws", images)
    opts = SelectOptions(schedule="race", max_size=480, coarse_size=240, min_pairs=3,
                         coarse_rounds=3, max_rounds=7,
                         candidates="original,enhanced,bone,turbo")  # 7 >= 2 x 3
    result = select_colormap(ws, opts, **RUN)
    rounds = result.tournaments[0].rounds
    assert len({r.pair for r in rounds}) == len(rounds) <= 7
    assert all(len(r.scores) == 4 for r in rounds[:3])  # nobody out before 3 pairs
    # the coarse rounds came from smaller images: fewer matches than the same pair at 480 px
    full = PairScorer(ws, opts, EnhanceOptions(), ONE, FIXED).evaluate(rounds[0].pair,
                                                                        ["original"])
    assert rounds[0].scores["original"].matches < full["original"].matches
    assert result.timing.extractions >= 2 * 4
    assert "schedule race" in ws.selection_file("rounds.txt").read_text().splitlines()[0]
