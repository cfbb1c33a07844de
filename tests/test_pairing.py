"""``--matcher auto``: the pairs it picks, on hand-made name lists and on real frames."""

import shutil

import cv2
import pytest
from conftest import SAMPLES, dataset

from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.options import EnhanceOptions, FeatureOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import read_image, write_image
from cmapsfm.match.matching import tried_pairs
from cmapsfm.match.pairing import (
    REACH_INLIERS,
    base_steps,
    loop_queries,
    ordered_fraction,
    reaching_starts,
    sequence_pairs,
    step_pairs,
    weak_links,
    window_pairs,
)
from cmapsfm.match.viewgraph import read_links
from cmapsfm.sfm.reconstruct import build_model

FIXED = FeatureOptions(min_features=0)


def test_sequence_pairs_are_the_neighbours_and_their_powers_of_two():
    order = [f"f{k}" for k in range(8)]

    def at(pairs):
        return sorted((int(a[1:]), int(b[1:])) if int(a[1:]) < int(b[1:]) else
                      (int(b[1:]), int(a[1:])) for a, b in pairs)

    assert at(sequence_pairs(order, 1, quadratic=False)) == [(k, k + 1) for k in range(7)]
    # overlap 3: +1, +2, +3, and the quadratic +4 (2**2)
    assert at(sequence_pairs(order, 3)) == sorted(
        (i, i + s) for i in range(8) for s in (1, 2, 3, 4) if i + s < 8)
    assert all(a < b for a, b in sequence_pairs(order, 3))
    with pytest.raises(ValueError):
        sequence_pairs(order, 0)


def _at(pairs):
    return sorted(tuple(sorted((int(a[1:]), int(b[1:])))) for a, b in pairs)


def test_steps_wrap_past_the_end_and_start_where_told():
    order = [f"f{k}" for k in range(6)]
    assert _at(step_pairs(order, [1])) == [(k, k + 1) for k in range(5)]
    # across the ends: the last 2 images with the first 2, as in a loop
    assert _at(step_pairs(order, [2], ends=True)) == sorted(
        [(k, k + 2) for k in range(4)] + [(0, 4), (1, 5)])
    assert _at(step_pairs(order, [2, 4], start=[1])) == [(1, 3), (1, 5)]
    assert base_steps(1) == [1] and base_steps(2) == [1, 2] and base_steps(10) == [1, 2, 4]


def test_a_weak_link_is_a_consecutive_pair_far_below_the_median_and_gets_its_window():
    order = [f"f{k}" for k in range(8)]
    links = {(f"f{k}", f"f{k + 1}"): 400 for k in range(7)}
    links[("f2", "f3")] = 99   # under a quarter of the median (400): weak
    links[("f5", "f6")] = 101  # over it: not weak
    del links[("f6", "f7")]    # not verified at all: weak
    assert weak_links(order, links) == [2, 6]
    # every pair at most 2 apart across f2 | f3
    assert _at(window_pairs(order, [2], 2)) == [(1, 3), (2, 3), (2, 4)]
    assert _at(window_pairs(order, [2, 6], 1)) == [(2, 3), (6, 7)]


def test_every_period_th_image_and_those_near_a_weak_link_look_for_loops():
    order = [f"f{k:02d}" for k in range(30)]
    assert loop_queries(order, [], 10, 10) == ["f00", "f10", "f20"]
    # the weak link between f14 and f15: the 5 images each side of it too
    assert loop_queries(order, [14], 10, 10) == ["f00", "f10"] + [f"f{k}" for k in
                                                                    range(10, 20)][1:] + ["f20"]


def test_only_the_images_expected_to_verify_twice_as_far_reach_there():
    order = [f"f{k}" for k in range(8)]
    # f0: 60 inliers at +2 after 120 at +1, so about 30 at +4; f1: 59 after 120, under 30;
    # f3: 500 after 500 (no decay); f4: nothing at +1, so no expectation.
    links = {("f0", "f1"): 120, ("f0", "f2"): 60, ("f1", "f2"): 120, ("f1", "f3"): 59,
             ("f3", "f4"): 500, ("f3", "f5"): 500, ("f4", "f6"): 900}
    assert reaching_starts(order, links, 2) == [0, 3]
    assert reaching_starts(order, {("f0", "f1"): REACH_INLIERS, ("f1", "f2"): 29}, 1) == [0]


def test_ordered_fraction_counts_the_consecutive_pairs_that_verified():
    links = {("a", "b"): 50, ("c", "d"): 20, ("a", "c"): 90}
    assert ordered_fraction(["a", "b", "c", "d"], links) == pytest.approx(2 / 3)
    assert ordered_fraction(["a", "c", "b", "d"], links) == pytest.approx(1 / 3)


def _renamed(frames: list, into, size: int = 640):
    """The frames at ``size`` px, saved as ``f1.png``, ``f2.png``, ... (natural order is not
    the names' lexicographic order past f9)."""
    into.mkdir()
    for k, path in enumerate(frames, 1):
        img = read_image(path)
        scale = size / max(img.shape[:2])
        write_image(into / f"f{k}.png", cv2.resize(img, None, fx=scale, fy=scale,
                                                   interpolation=cv2.INTER_AREA))
    return into


def test_auto_matches_ordered_frames_in_natural_name_order(tmp_path):
    """12 video frames named f1..f12, sets of at most 4 matched exhaustively: ``auto`` takes
    the sequential path, and every pair it tried is one its rule names from the links found:
    +1, +2, +4 (and across the ends), +8 only from an image whose +4 verified, the window
    across a weak link, or a loop closure further along than the window; every frame
    registers. ``sequential`` pairs in natural order (f9 with f10), where COLMAP's name sort
    would pair f1 with f10."""
    images = _renamed(sorted(SAMPLES.glob("*.jpg")), tmp_path / "images")
    ws = Workspace.create(tmp_path / "ws", images)
    opts = ReconstructOptions(max_image_size=640, exhaustive_max_images=4, sequential_overlap=4,
                              retrieval_images=2, loop_period=5)
    report = build_model(ws, "original", opts, enhance_opts=EnhanceOptions(),
                         feature_opts=FIXED).report
    assert "12 images; 100% of consecutive names verify" in report.pairs
    assert "loop-closure pair(s) from the 2 most similar" in report.pairs
    assert "of every 5th image and those near a weak link" in report.pairs
    order = [f"f{k}.png" for k in range(1, 13)]
    links = read_links(ws.database_path)[1]
    with pycolmap.Database.open(str(ws.database_path)) as db:
        name = {im.image_id: im.name for im in db.read_all_images()}
    tried = {tuple(sorted((name[a], name[b]))) for a, b in tried_pairs(ws.database_path)}
    at = {n: i for i, n in enumerate(order)}
    ruled = (set(step_pairs(order, [1, 2, 4], ends=True))
             | set(step_pairs(order, [8], start=reaching_starts(order, links, 4)))
             | set(window_pairs(order, weak_links(order, links), 4)))
    assert ruled <= tried
    loops = tried - ruled
    assert all(abs(at[a] - at[b]) > 4 for a, b in loops)
    queries = loop_queries(order, weak_links(order, links), 5, 4)
    assert set(order[::5]) <= set(queries)
    assert len(loops) <= 2 * len(queries)
    assert all(tuple(sorted(p)) in links for p in zip(order, order[1:]))
    assert report.registered_images == 12
    sequential = Workspace.create(tmp_path / "sequential", images)
    build_model(sequential, "original", ReconstructOptions(
        max_image_size=640, matcher="sequential", sequential_overlap=1, repair="off"),
        enhance_opts=EnhanceOptions(), feature_opts=FIXED)
    with pycolmap.Database.open(str(sequential.database_path)) as db:
        name = {im.image_id: im.name for im in db.read_all_images()}
    assert {tuple(sorted((name[a], name[b]))) for a, b in tried_pairs(
        sequential.database_path)} == {tuple(sorted((f"f{k}.png", f"f{k + 1}.png")))
                                       for k in range(1, 12)}  # f9-f10, never f1-f10


def test_auto_matches_every_pair_when_the_names_do_not_follow_the_views(tmp_path):
    """Pool frames and fountain views named alternately: no consecutive pair shares a view, so
    ``auto`` matches every pair, and says why."""
    pool = sorted(SAMPLES.glob("*.jpg"))[:5]
    fountain = sorted(dataset("strecha_fountain-P11").glob("*.jpg"))[:5]
    frames = [f for pair in zip(pool, fountain) for f in pair]
    images = _renamed(frames, tmp_path / "images", size=480)
    ws = Workspace.create(tmp_path / "ws", images)
    opts = ReconstructOptions(max_image_size=480, exhaustive_max_images=4, sequential_overlap=1,
                              min_model_size=3, repair="off")
    report = build_model(ws, "original", opts, enhance_opts=EnhanceOptions(),
                         feature_opts=FIXED).report
    assert "the names are not the capture order" in report.pairs
    assert len(tried_pairs(ws.database_path)) == 10 * 9 // 2


def test_a_finished_matching_is_not_paired_again_on_a_rerun(tmp_path):
    """A rerun with the same options reads the matches; it does not pair again from the
    links the first run (or a repair) left."""
    images = tmp_path / "images"
    images.mkdir()
    for path in sorted(SAMPLES.glob("*.jpg"))[:6]:
        shutil.copy2(path, images / path.name)
    ws = Workspace.create(tmp_path / "ws", images)
    opts = ReconstructOptions(max_image_size=480, exhaustive_max_images=2, sequential_overlap=1)
    first = build_model(ws, "original", opts, enhance_opts=EnhanceOptions(), feature_opts=FIXED)
    again = build_model(ws, "original", opts, enhance_opts=EnhanceOptions(), feature_opts=FIXED)
    assert "matching" in first.report.stages and "matching" not in again.report.stages
    assert again.report.pairs == first.report.pairs
