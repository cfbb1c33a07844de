"""compare and ground-truth accuracy: loaders checked against each other, errors on known scenes."""

import numpy as np
import pytest
from conftest import DATASETS

from cmapsfm.compare import compare
from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.errors import InputError
from cmapsfm.core.options import CompareOptions, FeatureOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.sfm.groundtruth import load_ground_truth, similarity


def test_similarity_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(12, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rot = q * np.sign(np.linalg.det(q))
    s, r, t = similarity(pts, 2.5 * pts @ rot.T + [1, -2, 3])
    assert s == pytest.approx(2.5) and np.allclose(r, rot) and np.allclose(t, [1, -2, 3])


@pytest.mark.parametrize("dataset,native", [
    ("strecha_fountain-P11", "gt"), ("middlebury_templeRing", "gt/templeR_par.txt")])
def test_native_ground_truth_formats_agree_with_their_colmap_copies(dataset, native):
    root = DATASETS / dataset
    if not root.is_dir():
        pytest.skip(f"dataset {dataset} not found at {root}")
    ours = load_ground_truth(root / native)
    theirs = load_ground_truth(root / "gt" / "colmap_text")
    assert set(ours) == set(theirs) and len(ours) >= 11
    for name, pose in ours.items():
        np.testing.assert_allclose(pose.C, theirs[name].C, atol=1e-4 * max(1, abs(pose.C).max()))
        np.testing.assert_allclose(pose.R, theirs[name].R, atol=1e-4)


def test_bad_ground_truth_is_a_clear_error(tmp_path):
    with pytest.raises(InputError, match="not a ground truth"):
        load_ground_truth(tmp_path)


def test_compare_on_a_synthetic_scene_with_its_true_cameras(tmp_path):
    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs, options.num_cameras_per_rig, options.num_frames_per_rig = 1, 1, 8
    truth = pycolmap.synthesize_dataset(options)
    images = tmp_path / "images"
    images.mkdir()
    pycolmap.synthesize_images(pycolmap.SyntheticImageOptions(), truth, images)
    gt = tmp_path / "gt"
    gt.mkdir()
    truth.write(str(gt))
    ws = Workspace.create(tmp_path / "ws", images)
    # COLMAP's fixed threshold: rendered views have few keypoints, and adaptation triples the
    # time here (tests/test_density.py tests it)
    result = compare(ws, CompareOptions(variants="original,enhanced", gt=str(gt)),
                     feature_opts=FeatureOptions(min_features=0))
    assert [r["variant"] for r in result.rows] == ["original", "enhanced"]
    for row in result.rows:
        assert row["registered_images"] == 8 and row["evaluated_images"] == 8
        assert row["centre_error_max_fraction"] < 0.01 and row["rotation_error_max_deg"] < 0.5
    text = result.markdown_path.read_text()
    assert text.splitlines()[0] == result.verdict and "| original |" in text
    assert result.csv_path.read_text().splitlines()[0].startswith("variant,min_features,images,")
    assert (ws.compare_dir / "enhanced" / "sparse" / "0" / "images.bin").exists()
    page = ws.compare_html.read_text()  # one column per variant, each with its model drawn
    assert page.count("<h3>") == 2 and "enhanced: the largest model" in page
    assert page.count('src="data:image/png;base64,') == 4


@pytest.mark.slow
def test_strecha_fountain_accuracy_bound_met_like_plain_pycolmap(tmp_path):
    """Fountain-P11 at 1024 px: camera centres within 1% of the scene size of the truth.

    Plain pycolmap meets the same bound on these images (benchmarks/reconstruct.py shows it
    registers all 11); the bound is loose enough for either and tight enough to catch a broken
    camera or a mirrored model.
    """
    root = DATASETS / "strecha_fountain-P11"
    if not root.is_dir():
        pytest.skip(f"dataset not found at {root}")
    ws = Workspace.create(tmp_path / "ws", root / "images")
    result = compare(ws, CompareOptions(variants="original,enhanced", gt=str(root / "gt")),
                     reconstruct_opts=ReconstructOptions(max_image_size=1024))
    for row in result.rows:
        assert row["registered_images"] == 11
        assert row["centre_error_max_fraction"] < 0.01, row
        assert row["rotation_error_max_deg"] < 1.0, row
