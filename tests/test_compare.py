"""compare and ground-truth accuracy: loaders checked against each other, errors on known scenes."""

import numpy as np
import pytest
from conftest import DATASETS

from cmapsfm.compare import best_variant_sentence, compare
from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.errors import InputError
from cmapsfm.core.options import (
    CompareOptions,
    FeatureOptions,
    PipelineOptions,
    ReconstructOptions,
)
from cmapsfm.core.workspace import Workspace
from cmapsfm.model.groundtruth import load_ground_truth, similarity
from cmapsfm.sfm.measurements import beats_originals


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


def test_the_verdict_line_uses_auto_s_rule_against_the_best_originals():
    def row(variant: str, registered: int, points: int) -> dict:
        return {"variant": variant, "registered_images": registered, "points3D": points}

    near = [row("original", 12, 762), row("hot", 12, 783)]  # +2.8%: a near tie
    assert best_variant_sentence(near, 0.05) == (
        "The original images do best here: 12 registered images and 762 points; no variant "
        "beat them ('hot' has at most 5% more points, a near tie).")
    assert best_variant_sentence(near, 0.02).startswith("'hot' beats the original images: 12 ")
    more = [row("original", 12, 5000), row("jet", 13, 100)]  # more images beat any points
    assert best_variant_sentence(more, 0.05).startswith("'jet' beats the original images: 13")
    # Two densities: the better originals' row is the one to beat, and it is named.
    dense = [row("original@0", 12, 655), row("original@2000", 12, 762), row("hot@0", 12, 700)]
    assert best_variant_sentence(dense, 0.05).startswith(
        "The original images ('original@2000') do best here: 12 registered images and 762 "
        "points; no variant beat them.")
    assert best_variant_sentence([row("jet", 3, 9)], 0.05).endswith("'original' was not "
                                                                    "compared.")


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
                     stages=PipelineOptions(features=FeatureOptions(min_features=0)))
    assert [r["variant"] for r in result.rows] == ["original", "enhanced"]
    for row in result.rows:
        assert row["registered_images"] == 8 and row["evaluated_images"] == 8
        assert row["centre_error_max_fraction"] < 0.01 and row["rotation_error_max_deg"] < 0.5
    orig, enh = ((r["registered_images"], r["points3D"]) for r in result.rows)
    assert result.verdict.startswith("'enhanced' beats") == beats_originals(enh, orig, 0.05)
    text = result.markdown_path.read_text()
    assert text.splitlines()[0] == result.verdict and "| original |" in text
    assert result.csv_path.read_text().splitlines()[0].startswith("variant,min_features,images,")
    assert (ws.compare_dir / "enhanced" / "sparse" / "0" / "images.bin").exists()
    page = ws.compare_html.read_text()  # one column per variant, each with its model drawn
    assert page.count("<h3>") == 2 and "enhanced: the largest model" in page
    assert page.count('src="data:image/png;base64,') == 4


@pytest.mark.slow
def test_strecha_fountain_accuracy_bound_met_like_plain_pycolmap(tmp_path):
    """Fountain-P11 at 1024 px, features from the enhanced images and cameras from the
    originals: camera centres within 1% of the scene size of the truth.

    Plain pycolmap meets the same bound on the originals (benchmarks/reconstruct.py shows it
    registers all 11); the bound is loose enough for either and tight enough to catch a broken
    camera or a mirrored model.
    """
    root = DATASETS / "strecha_fountain-P11"
    if not root.is_dir():
        pytest.skip(f"dataset not found at {root}")
    ws = Workspace.create(tmp_path / "ws", root / "images")
    result = compare(ws, CompareOptions(variants="enhanced", gt=str(root / "gt")),
                     stages=PipelineOptions(reconstruct=ReconstructOptions(max_image_size=1024)))
    assert [row["variant"] for row in result.rows] == ["enhanced"]
    for row in result.rows:
        assert row["registered_images"] == 11
        assert row["centre_error_max_fraction"] < 0.01, row
        assert row["rotation_error_max_deg"] < 1.0, row
