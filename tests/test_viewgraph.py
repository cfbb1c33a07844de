"""View-graph health: weakest links, spanning tree, components and the split diagnosis."""

import numpy as np
import pytest

from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.options import EnhanceOptions, FeatureOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.match.viewgraph import maximum_spanning_tree, read_links, view_graph_health
from cmapsfm.sfm.reconstruct import build_model

#: COLMAP's fixed SIFT threshold: the engineered weak links below are weak at that density
#: (adaptation finds more keypoints on these rendered views and strengthens them).
FIXED = FeatureOptions(min_features=0)

LINKS = {(0, 1): 100, (1, 2): 50, (2, 3): 10, (3, 4): 80, (0, 2): 30, (1, 3): 20}


def hand_made_database(path, links, images=6):
    """Images f0..f{images-1} (f5 matches nothing) with exactly ``links`` verified inliers."""
    with pycolmap.Database.open(str(path)) as db:
        cam = db.write_camera(pycolmap.Camera.create_from_model_name(
            1, "SIMPLE_PINHOLE", 100.0, 64, 48))
        ids = [db.write_image(pycolmap.Image(name=f"f{i}.jpg", camera_id=cam))
               for i in range(images)]
        for (a, b), count in links.items():
            g = pycolmap.TwoViewGeometry()
            g.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
            g.inlier_matches = np.stack([np.arange(count)] * 2, axis=1).astype(np.uint32)
            db.write_two_view_geometry(ids[a], ids[b], g)
    return path


def test_links_tree_and_components_have_known_values(tmp_path):
    db = hand_made_database(tmp_path / "db.db", LINKS)
    names, links = read_links(db)
    assert links[("f2.jpg", "f3.jpg")] == 10 and len(links) == len(LINKS)
    health = view_graph_health(db)
    consecutive = health["consecutive"]
    # f0-f1 100, f1-f2 50, f2-f3 10, f3-f4 80, f4-f5 0 (never matched)
    assert consecutive["links"] == 5 and consecutive["median"] == 50
    assert consecutive["p10"] == int(np.percentile([100, 50, 10, 80, 0], 10))
    assert [w["inliers"] for w in consecutive["weakest"]] == [0, 10, 50]
    assert consecutive["weakest"][1]["images"] == ["f2.jpg", "f3.jpg"]
    # Kruskal: 100, 80, 50, then 30 closes a cycle, 20 (f1-f3) joins the two halves.
    tree = health["spanning_tree"]
    assert tree["links"] == 4 and tree["weakest"][0] == {"images": ["f1.jpg", "f3.jpg"],
                                                         "inliers": 20}
    assert health["components"] == 2  # f5 alone


def test_spanning_tree_is_maximum():
    names = [f"n{i}" for i in range(5)]
    rng = np.random.default_rng(0)
    links = {(a, b): int(rng.integers(1, 1000)) for i, a in enumerate(names)
             for b in names[i + 1:]}
    edges, components = maximum_spanning_tree(names, links)
    assert components == 1 and len(edges) == 4
    total = sum(c for _, _, c in edges)
    # Brute force over all 4-edge subsets that connect the 5 nodes.
    from itertools import combinations

    best = 0
    for subset in combinations(links.items(), 4):
        seen = {names[0]}
        for _ in range(4):
            for (a, b), _c in subset:
                if (a in seen) != (b in seen):
                    seen |= {a, b}
        if len(seen) == 5:
            best = max(best, sum(c for _, c in subset))
    assert total == best


@pytest.mark.slow
def test_two_unrelated_scenes_are_reported_as_a_split(tmp_path):
    """Five views of one synthetic scene and five of another, in one folder: two models, and
    the report's first lines name the break and its 0 inliers."""
    from cmapsfm.testing import two_unrelated_scenes

    ws = Workspace.create(tmp_path / "ws", two_unrelated_scenes(tmp_path))
    result = build_model(ws, "original", ReconstructOptions(max_image_size=640),
                         enhance_opts=EnhanceOptions(), feature_opts=FIXED)
    report = result.report
    assert len(report.models) == 2 and report.view_graph["components"] == 2
    assert report.weakest_consecutive_link == 0
    # Only pairs within a scene verify (2 x 10); COLMAP's own count would say all 45.
    assert report.verified_pairs == 20
    first = report.diagnosis
    assert first[0].startswith("The reconstruction split into 2 models")
    assert any("between a4" in line and "b0" in line and ": 0 inlier matches" in line
               for line in first)
    # The repairs were tried, found nothing to join, and were rolled back.
    assert [(a.method, a.kept) for a in report.repair] == [
        ("merge", False), ("bridge", False), ("window", False), ("global", False),
        ("loops", False), ("pooled", False), ("relaxed", False), ("restart", False)]
    assert "no smaller model aligns" in report.repair[0].why
    assert "already matched" in report.repair[2].why
    assert "matched already" in report.repair[4].why
    assert all("every image of its part" in report.repair[k].why for k in (1, 3, 6, 7))
    md = ws.models().report_md.read_text().splitlines()
    assert md[0].startswith("**Features from 'original': ") and "(2 models" in md[0]
    assert any(ln.startswith("**Split:** The reconstruction split into 2 models") for ln in md)
    assert "maximum spanning tree" in ws.models().report_md.read_text()


def weak_link_sequence(root, band=0.02):
    """Ten views on an arc, where views 4 and 5 share only a 2% strip (the rest blacked out):
    sequential matching links them with ~28 inliers, below the 30 the mapper needs."""
    from cmapsfm.image.imageio import read_image, write_image
    from cmapsfm.testing import make_scene

    images, _, views = make_scene(root, width=640, height=480, views=10, seed=3)
    for i, (lo, hi) in ((4, (0.0, 0.5 + band / 2)), (5, (0.5 - band / 2, 1.0))):
        path = images / f"view{i:02d}.png"
        img = read_image(path).copy()
        img[:, :int(lo * 640)] = 0
        img[:, int(hi * 640):] = 0
        write_image(path, img)
    return images, views


@pytest.fixture(scope="module")
def weak_link(tmp_path_factory):
    return weak_link_sequence(tmp_path_factory.mktemp("weak"))


SEQUENTIAL = dict(max_image_size=640, matcher="sequential", sequential_overlap=1)


@pytest.mark.slow
@pytest.mark.parametrize(("method", "joined_by", "largest_error"), [
    ("auto", "merge", 0.03),   # the first repair tried; measured 1.9% of the extent
    ("window", "window", 0.01),
    ("loops", "loops", 0.01),
])
def test_a_weak_link_splits_and_the_repair_joins_it(weak_link, tmp_path, method, joined_by,
                                                    largest_error):
    from cmapsfm.model.sparse import read_models

    images, views = weak_link
    ws = Workspace.create(tmp_path / "off", images)
    split = build_model(ws, "original", ReconstructOptions(**SEQUENTIAL, repair="off"),
                        enhance_opts=EnhanceOptions(), feature_opts=FIXED).report
    assert split.models[0].registered_images == 5 and len(split.models) == 2
    assert "view04.png (model" in " ".join(split.diagnosis) and split.repair == []

    ws = Workspace.create(tmp_path / method, images)
    report = build_model(ws, "original",
                         ReconstructOptions(**SEQUENTIAL, repair=method),
                         enhance_opts=EnhanceOptions(), feature_opts=FIXED).report
    assert [m.registered_images for m in report.models] == [10]
    assert report.diagnosis == []
    kept = [a for a in report.repair if a.kept]
    assert len(kept) == 1 and kept[0].method == joined_by
    assert kept[0].before["models"] == [5, 5] and kept[0].after["models"] == [10]
    assert "view04.png" in kept[0].where and "view05.png" in kept[0].where
    assert "## Repairs tried" in ws.models().report_md.read_text()
    from cmapsfm.page import report_page

    page = report_page(ws)  # the page lists every attempt, the rolled back ones too
    assert "repairs" in page.sections
    html = ws.report_html.read_text()
    assert html.count("rolled back") == len(report.repair) - 1 and ">kept<" in html
    # The joined model's cameras are where the scene's true cameras are.
    assert _centre_error(read_models(ws.models())[0], views) < largest_error


@pytest.mark.slow
def test_repairs_continue_from_the_models_built(weak_link, tmp_path):
    """A deferred repair, or a changed ``--repair``, repairs the models already built instead
    of mapping again; ``off`` after a repair maps again (the mapper's own models)."""
    images, _ = weak_link
    ws = Workspace.create(tmp_path / "ws", images)

    def build(repair, **kw):
        return build_model(ws, "original", ReconstructOptions(**SEQUENTIAL, repair=repair),
                           enhance_opts=EnhanceOptions(), feature_opts=FIXED, **kw).report

    deferred = build("window", defer_later_repairs=True)
    assert [m.registered_images for m in deferred.models] == [5, 5]
    assert deferred.repair == [] and deferred.repairs_waiting == ["window"]
    assert "Not tried yet: window." in ws.models().report_md.read_text()
    joined = build("window")
    assert [m.registered_images for m in joined.models] == [10]
    assert "mapping" not in joined.stages and "repair" in joined.stages
    assert [(a.method, a.kept) for a in joined.repair] == [("window", True)]
    assert joined.repairs_waiting == []
    same = build("auto")  # window was tried, the model is whole: nothing to do
    assert "mapping" not in same.stages and "repair" not in same.stages
    assert [m.registered_images for m in same.models] == [10]
    plain = build("off")  # maps again, on the database as window left it (matches kept)
    assert "mapping" in plain.stages and plain.repair == []
    assert [m.registered_images for m in plain.models] == [10]
    # What the build spent counts every call's share of the work that stands: the features
    # and matching of the first call, and the mapping of the last, which started it over.
    calls = (deferred, joined, same, plain)
    for stage in ("features", "matching"):
        assert plain.spent[stage]["seconds"] == pytest.approx(
            sum(r.stages[stage]["seconds"] for r in calls if stage in r.stages), abs=0.01)
    assert plain.spent["mapping"] == plain.stages["mapping"]
    assert plain.spent.get("repair") == plain.stages.get("repair")
    assert joined.spent["repair"]["seconds"] == pytest.approx(sum(
        r.stages["repair"]["seconds"] for r in (deferred, joined) if "repair" in r.stages),
        abs=0.01)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["global", "restart"])
def test_global_and_restart_repairs_keep_only_a_sound_join(weak_link, tmp_path, method):
    from cmapsfm.model.sparse import read_models

    images, views = weak_link
    ws = Workspace.create(tmp_path / "ws", images)
    report = build_model(ws, "original", ReconstructOptions(**SEQUENTIAL, repair=method),
                         enhance_opts=EnhanceOptions(), feature_opts=FIXED).report
    (attempt,) = report.repair
    assert attempt.method == method and attempt.before["models"] == [5, 5]
    models = read_models(ws.models())
    if method == "global":  # solved all at once, ~28 inliers are enough (incremental: 30)
        assert attempt.kept and [m.num_reg_images() for m in models] == [10]
        assert _centre_error(models[0], views) < 0.04  # measured 2.9%, as relaxed's 2.4%
    else:  # the link is below the threshold from every seed: each named, none kept
        assert [f"seed {k}: 5 + 5" in attempt.why for k in (1, 2, 3)] == [True] * 3
        assert not attempt.kept and [m.num_reg_images() for m in models] == [5, 5]


def _centre_error(model, views) -> float:
    """Largest camera-centre error after a similarity alignment, as a share of the extent."""
    from cmapsfm.model.groundtruth import similarity

    est = {im.name: np.asarray(im.projection_center()) for im in model.images.values()}
    truth = {f"view{i:02d}.png": -v.R.T @ v.t for i, v in enumerate(views)}
    names = sorted(truth)
    src = np.array([est[n] for n in names])
    dst = np.array([truth[n] for n in names])
    scale, R, t = similarity(src, dst)
    error = np.linalg.norm(scale * src @ R.T + t - dst, axis=1)
    return float(error.max() / np.ptp(dst, axis=0).max())


@pytest.mark.slow
def test_relaxed_alone_joins_it_soundly_with_one_shared_camera(weak_link, tmp_path):
    from cmapsfm.model.sparse import read_models

    images, views = weak_link
    ws = Workspace.create(tmp_path / "ws", images)
    report = build_model(ws, "original",
                         ReconstructOptions(**SEQUENTIAL, repair="relaxed"),
                         enhance_opts=EnhanceOptions(), feature_opts=FIXED).report
    (attempt,) = report.repair
    assert attempt.kept and attempt.after["models"] == [10]
    # Looser than window's joint (< 1%): measured 2.4% of the extent.
    assert _centre_error(read_models(ws.models())[0], views) < 0.04


@pytest.mark.slow
def test_a_join_that_bends_the_model_is_rolled_back(weak_link, tmp_path):
    """With a camera per image, relaxed registration alone bridges this weak link with a bad
    pose: one side's cameras shrink out of shape. The repair rail sees it, the split models stay,
    the report says why. (With the one shared camera of --camera-mode auto the same join is
    kept, see the next test.)"""
    from cmapsfm.model.sparse import read_models

    images, _ = weak_link
    ws = Workspace.create(tmp_path / "ws", images)
    report = build_model(ws, "original",
                         ReconstructOptions(**SEQUENTIAL, repair="relaxed",
                                            camera_mode="per-image"),
                         enhance_opts=EnhanceOptions(), feature_opts=FIXED).report
    (attempt,) = report.repair
    assert attempt.method == "relaxed" and not attempt.kept
    assert attempt.after["models"] == [10] and "moved by" in attempt.why
    assert [m.num_reg_images() for m in read_models(ws.models())] == [5, 5]
    assert report.diagnosis[0].startswith("The reconstruction split into 2 models")


def _features_and_links(database):
    with pycolmap.Database.open(str(database)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        keypoints = {n: db.read_keypoints(i) for n, i in ids.items()}
        descriptors = {n: np.asarray(db.read_descriptors(i).data) for n, i in ids.items()}
    return keypoints, descriptors, read_links(database)[1]


@pytest.mark.slow
def test_pooled_features_append_dedupe_and_roll_back_exactly(weak_link, tmp_path):
    """Known answer: the second variant's keypoints are a copy of the image's own (all
    duplicates), plus the same moved 10,000 px away (all new). The new ones are appended after
    the old ones; undo restores the features and links byte for byte."""
    from cmapsfm.sfm.repair import _pool_features

    images, _ = weak_link
    ws = Workspace.create(tmp_path / "ws", images)
    opts = ReconstructOptions(**SEQUENTIAL, repair="off")
    build_model(ws, "original", opts, enhance_opts=EnhanceOptions(), feature_opts=FIXED)
    database = ws.models().database_path
    kp_before, desc_before, links_before = _features_and_links(database)
    where = ["view04.png", "view05.png"]

    def second(name):
        kp, desc = kp_before[name], desc_before[name]
        shifted = kp.copy()
        shifted[:, 0] += 10_000.0
        return np.vstack([kp, shifted]), np.vstack([desc, desc[::-1]])

    names = sorted(kp_before)
    undo = _pool_features(database, names, where,
                          ReconstructOptions(**SEQUENTIAL, repair="off", repair_window=1),
                          None, second)
    kp_pooled, desc_pooled, links_pooled = _features_and_links(database)
    for n in where:
        old = len(kp_before[n])
        assert len(kp_pooled[n]) == len(desc_pooled[n]) == 2 * old  # the copies were dropped
        np.testing.assert_array_equal(kp_pooled[n][:old], kp_before[n])  # old indices hold
        np.testing.assert_array_equal(desc_pooled[n][old:], desc_before[n][::-1])
    np.testing.assert_array_equal(kp_pooled["view03.png"], kp_before["view03.png"])
    # The pair at the break was matched again on the pooled keypoints (the copied descriptors
    # defeat the ratio test there, so its link is gone until the undo).
    assert ("view04.png", "view05.png") in links_before
    assert ("view04.png", "view05.png") not in links_pooled
    undo()
    kp_after, desc_after, links_after = _features_and_links(database)
    for n in names:
        np.testing.assert_array_equal(kp_after[n], kp_before[n])
        np.testing.assert_array_equal(desc_after[n], desc_before[n])
    assert links_after == links_before


@pytest.mark.slow
def test_pooled_repair_without_a_gain_is_rolled_back(weak_link, tmp_path):
    """With a window of 1 (only pairs the matcher tried), pooling the enhanced keypoints does
    not bridge this 2% strip: the attempt is recorded and rolled back."""
    images, _ = weak_link
    ws = Workspace.create(tmp_path / "ws", images)
    report = build_model(ws, "original",
                         ReconstructOptions(**SEQUENTIAL, repair="pooled", repair_window=1),
                         enhance_opts=EnhanceOptions(), feature_opts=FIXED).report
    (attempt,) = report.repair
    assert attempt.method == "pooled" and not attempt.kept
    assert attempt.where == ["view04.png", "view05.png"] and "no gain" in attempt.why
    with pycolmap.Database.open(str(ws.models().database_path)) as db:
        counts = [len(db.read_keypoints(im.image_id)) for im in db.read_all_images()
                  if im.name in attempt.where]
    reference = Workspace.create(tmp_path / "ref", images)
    build_model(reference, "original", ReconstructOptions(**SEQUENTIAL, repair="off"),
                enhance_opts=EnhanceOptions(), feature_opts=FIXED)
    with pycolmap.Database.open(str(reference.models().database_path)) as db:
        expected = [len(db.read_keypoints(im.image_id)) for im in db.read_all_images()
                    if im.name in attempt.where]
    assert counts == expected


def test_transitive_pairs_reach_past_the_window_through_common_neighbours():
    from cmapsfm.match.pairing import transitive_pairs

    links = {("a", "b"): 300, ("b", "c"): 50, ("b", "d"): 400, ("d", "e"): 900,
             ("a", "x"): 100, ("x", "c"): 200}
    # a reaches c through b (min 50) and through x (min 100); d through b (300).
    assert transitive_pairs(links, ["a"], most=20) == [("a", "c"), ("a", "d")]
    assert transitive_pairs(links, ["a"], most=1) == [("a", "d")]  # the strongest path
    assert transitive_pairs(links, ["e"], most=20) == [("b", "e")]
    assert transitive_pairs(links, ["zzz"], most=20) == []
