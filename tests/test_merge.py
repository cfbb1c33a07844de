"""Merging split models: alignments with known answers, and a real split joined."""

import numpy as np
import pytest
from test_viewgraph import SEQUENTIAL, _centre_error, weak_link  # noqa: F401  (fixture)

from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.options import EnhanceOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.model.sparse import read_models
from cmapsfm.sfm.mapping import MIN_HELD_POINTS, _ordered_and_coloured
from cmapsfm.sfm.merge import align, common_points, merge_models, registered
from cmapsfm.sfm.reconstruct import build_model

#: A known similarity (scale 2.5, 40 degrees about a tilted axis, a shift) applied to one half.
KNOWN = pycolmap.Sim3d(2.5, pycolmap.Rotation3d(np.array([0.3, -0.5, 0.6]) * 0.7 /
                                                np.linalg.norm([0.3, -0.5, 0.6])),
                       np.array([4.0, -1.0, 7.0]))


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """One model of ten synthetic views, mapped from a real database."""
    from cmapsfm.testing import make_scene

    root = tmp_path_factory.mktemp("whole")
    images, _, _ = make_scene(root / "scene", width=640, height=480, views=10, seed=4)
    ws = Workspace.create(root / "ws", images)
    build_model(ws, "original", ReconstructOptions(**SEQUENTIAL, repair="off"),
                enhance_opts=EnhanceOptions())
    (model,) = read_models(ws.models())
    assert model.num_reg_images() == 10
    return model, ws.models().database_path, images


def _part(model, keep: list[str], moved=None):
    """A copy of ``model`` with only the ``keep`` images registered, optionally moved."""
    part = pycolmap.Reconstruction(model)
    for image in model.images.values():
        if image.name not in keep:
            part.deregister_frame(image.frame_id)
    if moved is not None:
        part.transform(moved)
    return part


def _names(k: range) -> list[str]:
    return [f"view{i:02d}.png" for i in k]


def _assert_inverse_of_known(sim) -> None:
    undone = sim * KNOWN  # should be the identity
    assert abs(sim.scale * KNOWN.scale - 1) < 1e-3
    assert np.abs(undone.matrix() - np.eye(4)[:3]).max() < 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("first, second, via, support", [
    # 3 shared images: pycolmap's alignment through them.
    (range(0, 7), range(4, 10), "shared images", range(3, 4)),
    # No shared image: the cross matches' common points.
    (range(0, 5), range(5, 10), "common points", range(100, 10**9)),
    # One shared image, too few for pycolmap: its keypoints triangulated in both models (and
    # the cross matches) still give the similarity.
    (range(0, 6), range(5, 10), "common points", range(100, 10**9)),
], ids=["three-shared-images", "cross-matches", "one-shared-image"])
def test_parts_align_to_the_known_similarity(whole, first, second, via, support):
    model, database, _ = whole
    found = align(_part(model, _names(first)), _part(model, _names(second), KNOWN), database)
    assert found.via == via and found.support in support
    _assert_inverse_of_known(found.tgt_from_src)


@pytest.mark.slow
def test_merged_halves_give_back_the_whole_model(whole, tmp_path):
    model, database, images = whole
    halves = [_part(model, _names(range(0, 5))), _part(model, _names(range(5, 10)), KNOWN)]
    merged, notes = merge_models(halves, database, images, tmp_path, threads=2)
    assert len(merged) == 1 and len(notes) == 1 and "agreeing common points" in notes[0]
    assert {model.image(i).name for i in registered(merged[0])} == set(_names(range(10)))
    # The cameras sit where the single model put them, up to a similarity.
    truth = {im.name: np.asarray(im.projection_center()) for im in model.images.values()}
    views = [type("V", (), {"R": np.eye(3), "t": -truth[n]}) for n in _names(range(10))]
    assert _centre_error(merged[0], views) < 1e-3
    assert merged[0].compute_mean_reprojection_error() < 0.5


@pytest.mark.slow
def test_unrelated_models_are_not_merged(whole, tmp_path):
    """The second model is the first half again, moved so that no cross match agrees: a
    stand-in for another scene. Nothing aligns and the input comes back as it was."""
    model, database, images = whole
    first = _part(model, _names(range(0, 5)))
    stranger = _part(model, _names(range(5, 10)))
    # Scramble the stranger's points: its cross matches now disagree with any similarity.
    rng = np.random.default_rng(0)
    for point in stranger.points3D.values():
        point.xyz = point.xyz + rng.normal(0, 5, 3)
    assert len(common_points(first, stranger, database)) >= 100  # matches there, disagreeing
    assert align(first, stranger, database) is None
    merged, notes = merge_models([first, stranger], database, images, tmp_path, threads=2)
    assert notes == [] and merged[1] is stranger


@pytest.mark.slow
@pytest.mark.parametrize("camera_mode", ["auto", "per-image"])
def test_merge_alone_joins_the_weak_link(weak_link, tmp_path, camera_mode):  # noqa: F811
    """The 2% strip between views 4 and 5 splits the mapper's model; merging aligns the halves
    through the strip's cross matches and adjusts them together. With a camera per image it
    joins soundly where relaxed registration bends the model (test_viewgraph)."""
    images, views = weak_link
    ws = Workspace.create(tmp_path / "ws", images)
    report = build_model(ws, "original",
                         ReconstructOptions(**SEQUENTIAL, repair="merge",
                                            camera_mode=camera_mode),
                         enhance_opts=EnhanceOptions()).report
    (attempt,) = report.repair
    assert attempt.kept, attempt.why
    assert attempt.before["models"] == [5, 5] and attempt.after["models"] == [10]
    assert "agreeing common points" in attempt.why
    assert report.diagnosis == []
    # Measured 1.9% of the extent both ways: the 2% strip holds the halves loosely.
    assert _centre_error(read_models(ws.models())[0], views) < 0.03


@pytest.mark.parametrize(("held", "kept"), [(MIN_HELD_POINTS - 1, False), (MIN_HELD_POINTS, True)])
def test_an_image_its_model_barely_holds_is_left_out(whole, held, kept):
    """The mapper can leave a pose its model no longer holds (every 4th frame of subvo_full:
    9 points, far from its neighbours); such an image is not counted as registered."""
    model, _, images = whole
    rec = pycolmap.Reconstruction(model)
    image = next(im for im in rec.images.values() if im.name == "view05.png")
    observed = [k for k, p in enumerate(image.points2D) if p.has_point3D()]
    assert len(observed) > held
    for k in observed[held:]:
        rec.delete_observation(image.image_id, k)
    points = rec.num_points3D()

    (out,) = _ordered_and_coloured([rec], images)
    assert out.image(image.image_id).has_pose is kept
    assert out.num_reg_images() == 9 + kept
    assert all(p.track.length() >= 2 for p in out.points3D.values())
    # Only its own points can go: those no other two images see.
    assert points - (0 if kept else held) <= out.num_points3D() <= points
