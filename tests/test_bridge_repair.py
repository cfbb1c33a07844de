"""The repair of a survey: only the images around a break are mapped again (with relaxed
thresholds), and that bridge joins the models on both sides into one with the true cameras."""

import re
from dataclasses import replace

from cmapsfm.core.options import ReconstructOptions
from cmapsfm.core.workspace import ModelPaths
from cmapsfm.model.groundtruth import accuracy, model_poses
from cmapsfm.sfm.mapping import run_mapper
from cmapsfm.sfm.repair import neighbourhoods, repair
from cmapsfm.sfm.tracks import unscaled
from cmapsfm.testing import weak_stretch_sequence

OPTS = ReconstructOptions(mapper="incremental")


def _split_survey(tmp_path, views: int, tracked: bool = True):
    """A chained sequence whose middle four links keep only 22 matches (``tracked``: of the
    same 22 points): COLMAP's mapper (30 inliers to register an image) leaves the frames there
    out and splits the model."""
    truth, names = weak_stretch_sequence(tmp_path / "database.db", views, 22, tracked=tracked)
    (tmp_path / "images").mkdir()
    paths = ModelPaths(tmp_path, (tmp_path / "images",))
    models = run_mapper(paths, tmp_path / "images", OPTS, 2, views)
    assert len(models) > 1 and models[0].num_reg_images() < views  # the split to repair
    return paths, names, models, truth


def test_a_bridge_maps_only_the_break_and_joins_the_survey(tmp_path):
    paths, names, models, truth = _split_survey(tmp_path, 64)
    repaired, [attempt] = repair(paths, tmp_path / "images", names, models, OPTS, 2,
                                 methods=["bridge"])
    assert attempt.kept, attempt.why
    assert [m.num_reg_images() for m in repaired] == [64]
    mapped = int(re.search(r"mapped (\d+) of 64 images around 1 break", attempt.why)[1])
    assert mapped < 32  # the neighbourhood, not the survey
    error = accuracy(repaired[0], model_poses(truth))
    assert error["evaluated_images"] == 64
    assert error["centre_error_max_fraction"] < 0.01, error
    assert unscaled(repaired[0]) is None  # the 22 points carry the scale through
    assert not list(paths.sparse_dir.glob(".tmp-*"))  # the bridges' staging is gone


def test_no_bridge_where_the_breaks_neighbourhood_is_most_of_the_set(tmp_path):
    paths, names, models, _ = _split_survey(tmp_path, 30)
    kept, [attempt] = repair(paths, tmp_path / "images", names, models, OPTS, 2,
                             methods=["bridge"])
    assert kept is models and not attempt.kept
    assert re.search(r"neighbourhoods hold \d+ of 30 images", attempt.why), attempt.why


def test_a_global_join_whose_scale_nothing_measured_is_rolled_back(tmp_path):
    """Through a stretch of two-view tracks GLOMAP joins every image, each side sound, one of
    them out of place by tens of percent of the extent: the scale rail says so."""
    paths, names, models, truth = _split_survey(tmp_path, 64, tracked=False)
    [joined] = run_mapper(paths, tmp_path / "images", replace(OPTS, mapper="global"), 2, 64)
    # Both sides in one model; at most a frame or two of the weak stretch left out, held by
    # fewer than MIN_HELD_POINTS points (measured: one).
    names_in = {im.name for im in joined.images.values() if im.has_pose}
    assert all(names_in & {im.name for im in m.images.values() if im.has_pose} for m in models)
    assert joined.num_reg_images() >= 62
    assert accuracy(joined, model_poses(truth))["centre_error_max_fraction"] > 0.05  # wrong
    assert "scale does not carry through" in unscaled(joined)
    kept, [attempt] = repair(paths, tmp_path / "images", names, models, OPTS, 2,
                             methods=["global"])
    assert not attempt.kept and "scale does not carry through" in attempt.why, attempt.why
    [size] = attempt.after["models"]  # it did join them: the rail, not the mapper, said no
    assert size >= 62
    assert kept is models


def test_neighbourhoods_are_runs_of_the_capture_order_joined_where_they_touch():
    order = [f"f{k:02d}" for k in range(40)]
    assert neighbourhoods(order, ["f10", "f12"], 3) == [order[7:16]]
    assert neighbourhoods(order, ["f10", "f17"], 3) == [order[7:21]]  # touching: one run
    assert neighbourhoods(order, ["f01", "f30"], 2) == [order[0:4], order[28:33]]
