import numpy as np
import pytest
from conftest import SAMPLES

from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.errors import OptionsError
from cmapsfm.image.colormaps import (
    COLORMAPS,
    apply_colormap,
    apply_tone_curve,
    check_name,
    colmap_gray,
    colormap_image,
    describe,
    fold_depth,
    tone_curve,
)
from cmapsfm.image.imageio import read_image

PAPER_ORDER = ["autumn", "bone", "jet", "winter", "rainbow", "ocean", "summer", "spring", "cool",
               "hsv", "pink", "hot", "parula", "magma", "inferno", "plasma", "viridis", "cividis",
               "twilight", "twilight_shifted", "turbo", "deepgreen"]


def test_the_22_maps_of_the_paper():
    assert list(COLORMAPS) == PAPER_ORDER


def test_colmap_gray_is_pycolmaps_conversion_exactly():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (300, 400, 3), dtype=np.uint8)
    ours = colmap_gray(rgb)
    theirs = pycolmap.Bitmap.from_array(rgb).clone_as_grey().to_array()
    np.testing.assert_array_equal(ours, theirs.reshape(ours.shape))


def test_colmap_gray_matches_pycolmap_reading_a_file(tmp_path):
    # The extractor reads files as gray: the tone curve must predict exactly what it sees.
    from cmapsfm.image.imageio import write_image

    gray = colmap_gray(read_image(sorted(SAMPLES.glob("*.jpg"))[0]))
    rgb = apply_colormap(gray, "jet")
    write_image(tmp_path / "jet.png", rgb)
    seen = pycolmap.Bitmap.read(str(tmp_path / "jet.png"), False).to_array()
    np.testing.assert_array_equal(seen.reshape(gray.shape),
                                  apply_tone_curve(gray, tone_curve("jet")))


@pytest.mark.parametrize("name", PAPER_ORDER)
def test_tone_curve_equals_colormap_then_gray(name):
    gray = colmap_gray(read_image(sorted(SAMPLES.glob("*.jpg"))[1]))
    via_image = colmap_gray(apply_colormap(gray, name))
    np.testing.assert_array_equal(apply_tone_curve(gray, tone_curve(name)), via_image)


def test_folding_maps_are_the_ones_the_method_names():
    folds = {row["name"] for row in describe() if row["folds"]}
    # method.md: jet, rainbow, hsv, twilight and turbo fold the intensity range; the others
    # rise (or, like cool, fall) monotonically.
    assert folds == {"jet", "rainbow", "hsv", "twilight", "twilight_shifted", "turbo"}
    assert fold_depth("bone") == 0 and fold_depth("cool") == 0 and fold_depth("jet") > 100


def test_colormap_image_keeps_alpha_and_handles_16bit():
    rng = np.random.default_rng(1)
    rgba = rng.integers(0, 65536, (20, 30, 4)).astype(np.uint16)
    out = colormap_image(rgba, "bone")
    assert out.shape == (20, 30, 4) and out.dtype == np.uint8
    np.testing.assert_array_equal(out[..., 3], (rgba[..., 3] // 257).astype(np.uint8))


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_colormap_image_is_the_map_of_colmap_gray(dtype):
    # The one-pass kernel must equal the two-step definition C(gray(img)) on real pixels.
    img = read_image(SAMPLES / "frame_00_00_21.000.jpg")
    if dtype == np.uint16:
        low_bits = np.random.default_rng(2).integers(0, 256, img.shape)
        img = (img.astype(np.uint16) * 256 + low_bits).astype(np.uint16)
    for name in ("jet", "bone", "deepgreen"):
        np.testing.assert_array_equal(colormap_image(img, name),
                                      apply_colormap(colmap_gray(img), name))


def test_unknown_names_and_bad_arrays():
    with pytest.raises(OptionsError, match="unknown colormap 'jett'"):
        check_name("jett")
    with pytest.raises(ValueError, match="uint8 gray"):
        apply_colormap(np.zeros((4, 4, 3), np.uint8), "jet")
    with pytest.raises(ValueError, match="curve"):
        apply_tone_curve(np.zeros((4, 4), np.uint8), np.arange(10, dtype=np.uint8))
