"""Adaptive detector density: an image with too few keypoints is detected again with a lower
SIFT peak threshold, and the threshold it ended with is recorded."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SAMPLES

from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.errors import TooFewMatchesError
from cmapsfm.core.options import EnhanceOptions, FeatureOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.colormaps import colmap_gray
from cmapsfm.image.imageio import read_image, write_image
from cmapsfm.image.sift import extract_dense_enough, extractor, resize_long_side
from cmapsfm.sfm.reconstruct import build_model

DEFAULT = FeatureOptions()


def _faded(gray: np.ndarray, contrast: float) -> np.ndarray:
    """``gray`` with its contrast scaled about mid-gray (murk), plus 1 level of sensor noise."""
    out = 128 + (gray.astype(np.float32) - 128) * contrast
    out += np.random.default_rng(0).normal(0, 1.0, gray.shape)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _dense(gray: np.ndarray, density: FeatureOptions):
    return extract_dense_enough(gray, max_num_features=8192, first_octave=0,
                                min_features=density.min_features,
                                peak_threshold=density.peak_threshold,
                                min_peak_threshold=density.min_peak_threshold)


def test_a_faded_image_gets_enough_keypoints_at_a_recorded_lower_threshold():
    gray = resize_long_side(colmap_gray(read_image(sorted(SAMPLES.iterdir())[0])), 640)
    faded = _faded(gray, 0.1)
    wanted = FeatureOptions(min_features=600)
    plain = extractor(8192, 0).extract(faded)
    assert len(plain) < wanted.min_features  # COLMAP's fixed threshold starves here
    features, threshold = _dense(faded, wanted)
    assert len(features) >= wanted.min_features
    assert DEFAULT.min_peak_threshold <= threshold < DEFAULT.peak_threshold
    # halving steps from COLMAP's threshold
    steps = np.log2(DEFAULT.peak_threshold / threshold)
    assert abs(steps - round(steps)) < 1e-9 or threshold == DEFAULT.min_peak_threshold
    # an image that already has enough costs nothing extra: the first threshold is kept
    clear, at = _dense(gray, FeatureOptions(min_features=200))
    assert at == DEFAULT.peak_threshold and len(clear) == len(extractor(8192, 0).extract(gray))
    # the floor is a floor: a flat image gets what there is at min_peak_threshold
    flat = np.full((240, 320), 128, np.uint8)
    assert _dense(flat, DEFAULT)[1] == DEFAULT.min_peak_threshold


@pytest.fixture
def faded_frames(tmp_path):
    folder = tmp_path / "faded"
    folder.mkdir()
    for src in sorted(SAMPLES.iterdir())[:4]:
        img = read_image(src)
        write_image(folder / (src.stem + ".png"), np.dstack([_faded(img[..., c], 0.08)
                                                             for c in range(3)]))
    return folder


def test_density_is_part_of_the_features_recipe_and_thresholds_are_reported(faded_frames,
                                                                           tmp_path):
    ws = Workspace.create(tmp_path / "ws", faded_frames)
    opts = ReconstructOptions(max_image_size=640, first_octave=0, repair="off",
                              min_model_size=2)
    adaptive = build_model(ws, "original", opts, enhance_opts=EnhanceOptions())
    thresholds = adaptive.report.peak_thresholds
    assert sorted(thresholds) == sorted(p.name for p in faded_frames.iterdir())
    assert all(t < DEFAULT.peak_threshold for t in thresholds.values())
    assert "images detected again with a lower SIFT threshold | 4 (lowest" in \
        ws.models().report_md.read_text()
    # COLMAP's fixed threshold on the same murk: extraction is redone, and starves
    with pytest.raises(TooFewMatchesError, match="no image pair has enough verified matches"):
        build_model(ws, "original", opts, enhance_opts=EnhanceOptions(),
                    feature_opts=FeatureOptions(min_features=0))
    with pycolmap.Database.open(str(ws.database_path)) as db:
        assert db.num_keypoints() < adaptive.report.features / 3
