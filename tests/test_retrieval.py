"""Loop closures by retrieval: a vocabulary tree built from the set's own descriptors finds
the images of the same scene, and ``--matcher auto`` matches a revisit it would otherwise
never pair, with pairs that grow linearly with the images."""

import shutil

import pytest

from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.options import EnhanceOptions, FeatureOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.match.matching import tried_pairs
from cmapsfm.match.retrieval import BASE_WORDS, MAX_WORDS, similar_pairs, words_for
from cmapsfm.match.viewgraph import read_links
from cmapsfm.sfm.reconstruct import build_model
from cmapsfm.testing import make_scene, two_unrelated_scenes

FIXED = FeatureOptions(min_features=0)


def test_the_tree_grows_with_the_set_up_to_its_cap():
    assert words_for(12) == words_for(999) == BASE_WORDS
    assert words_for(1000) == 2 * BASE_WORDS and words_for(2000) == 4 * BASE_WORDS
    assert words_for(10 ** 6) == MAX_WORDS
    with pytest.raises(ValueError):
        words_for(0)


def _names(database):
    with pycolmap.Database.open(str(database)) as db:
        return {im.image_id: im.name for im in db.read_all_images()}


def _assert_each_view_paired_within_its_scene(found, name):
    pairs = [(name[a], name[b]) for a, b in found.pairs]
    assert {n for pair in pairs for n in pair} == set(name.values())  # every view has one
    assert all(a[0] == b[0] for a, b in pairs), pairs  # a0..a4 with a, b0..b4 with b


def test_retrieval_finds_the_views_of_the_same_scene(tmp_path):
    images = two_unrelated_scenes(tmp_path, views=5)
    ws = Workspace.create(tmp_path / "ws", images)
    build_model(ws, "original", ReconstructOptions(max_image_size=640, matcher="sequential",
                                                    sequential_overlap=1, repair="off",
                                                    min_model_size=3),
                enhance_opts=EnhanceOptions(), feature_opts=FIXED)
    paths = ws.models()
    found = similar_pairs(paths.database_path, 1, tree=paths.vocab_tree)
    assert found.built and paths.vocab_tree.stat().st_size > 0
    name = _names(paths.database_path)
    _assert_each_view_paired_within_its_scene(found, name)
    # The user's tree is read, not rebuilt, and pairs the same way (near-tied scores may
    # swap a neighbour between runs, so the pairs are judged, not compared).
    tree_bytes = paths.vocab_tree.read_bytes()
    again = similar_pairs(paths.database_path, 1, tree=paths.vocab_tree, user_tree=True)
    assert not again.built and paths.vocab_tree.read_bytes() == tree_bytes
    _assert_each_view_paired_within_its_scene(again, name)
    # Queries asked of two images only: every pair holds one of them, each its own scene's.
    asked = similar_pairs(paths.database_path, 2, tree=paths.vocab_tree, user_tree=True,
                          queries=["a1.png", "b3.png"])
    pairs = [(name[a], name[b]) for a, b in asked.pairs]
    assert len(pairs) == 4 and all({"a1.png", "b3.png"} & {a, b} for a, b in pairs), pairs
    assert all(a[0] == b[0] for a, b in pairs)


@pytest.mark.slow
def test_auto_closes_a_loop_the_sequence_window_never_pairs(tmp_path):
    """Scene a, then scene b, then a again (copies of a1..a3), then b again: the revisit is 9
    frames from a1, beyond overlap 2 and its quadratic steps. Retrieval pairs it with a."""
    a = make_scene(tmp_path / "a", views=6, seed=1)[0]
    b = make_scene(tmp_path / "b", views=8, seed=2)[0]
    av, bv = sorted(a.iterdir()), sorted(b.iterdir())
    sequence = av + bv[:4] + av[1:4] + bv[4:]
    images = tmp_path / "images"
    images.mkdir()
    for k, src in enumerate(sequence):
        shutil.copy2(src, images / f"s{k:02d}{src.suffix}")
    ws = Workspace.create(tmp_path / "ws", images)
    opts = ReconstructOptions(max_image_size=640, exhaustive_max_images=4, sequential_overlap=2,
                              retrieval_images=3, loop_period=1, repair="off",
                              min_model_size=3)
    report = build_model(ws, "original", opts, enhance_opts=EnhanceOptions(),
                         feature_opts=FIXED).report
    assert "loop-closure pair(s)" in report.pairs, report.pairs
    name = _names(ws.database_path)
    tried = {tuple(sorted((name[i], name[j]))) for i, j in tried_pairs(ws.database_path)}
    links = read_links(ws.database_path)[1]
    for revisit, first in ((10, 1), (11, 2), (12, 3)):  # s10 is a copy of s01, ...
        pair = (f"s{first:02d}.png", f"s{revisit:02d}.png")
        assert pair in tried and pair in links, pair
    n = len(sequence)
    window = 2 + 1  # overlap 2, and the quadratic +2 (2**1) is within it; plus the ends
    assert len(tried) <= n * (window + opts.retrieval_images)
