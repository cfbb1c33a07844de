import cv2
import numpy as np
import pytest
from conftest import SAMPLES
from skimage.exposure import rescale_intensity

from cmapsfm.core.options import EnhanceOptions
from cmapsfm.image.enhance import clahe, enhance_image, stretch_channels
from cmapsfm.image.imageio import read_image


def test_stretch_golden_values_eq1():
    # Channel R spans 50..150, G 0..255 (already full), B 100..110.
    img = np.zeros((2, 3, 3), np.uint8)
    img[..., 0] = [[50, 100, 150], [75, 125, 50]]
    img[..., 1] = [[0, 255, 128], [64, 0, 255]]
    img[..., 2] = [[100, 105, 110], [101, 109, 100]]
    out = stretch_channels(img)
    # out = (in - Lmin) * 255 / (Lmax - Lmin), rounded
    np.testing.assert_array_equal(out[..., 0], [[0, 128, 255], [64, 191, 0]])
    np.testing.assert_array_equal(out[..., 1], img[..., 1])
    np.testing.assert_array_equal(out[..., 2], [[0, 128, 255], [26, 230, 0]])
    assert out.dtype == np.uint8 and out.shape == img.shape


def test_stretch_agrees_with_skimage_rescale_intensity():
    rng = np.random.default_rng(1)
    img = rng.integers(40, 200, (64, 80, 3), dtype=np.uint8)
    out = stretch_channels(img)
    for c in range(3):
        ref = rescale_intensity(img[..., c].astype(float), in_range="image", out_range=(0, 255))
        np.testing.assert_array_equal(out[..., c], np.rint(ref).astype(np.uint8))


def test_stretch_percentile_clips_outliers():
    img = np.full((10, 10), 100, np.uint8)
    img[:, :5] = 120
    img[0, 0] = 0      # outliers a min/max stretch would honour
    img[9, 9] = 255
    plain = stretch_channels(img)
    assert plain.min() == 0 and plain.max() == 255 and plain[5, 5] == 100  # outliers pin it
    clipped = stretch_channels(img, 2, 98)
    assert clipped[5, 7] == 0 and clipped[5, 2] == 255


def test_stretch_flat_channel_unchanged_and_16bit_full_range():
    flat = np.full((4, 4, 3), 77, np.uint8)
    np.testing.assert_array_equal(stretch_channels(flat), flat)
    img16 = np.array([[1000, 2000], [3000, 1500]], np.uint16)
    out = stretch_channels(img16)
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, [[0, 32768], [65535, 16384]])


def test_alpha_is_kept_untouched():
    rng = np.random.default_rng(2)
    img = rng.integers(30, 90, (32, 32, 4), dtype=np.uint8)
    out = enhance_image(img)
    assert out.shape == img.shape
    np.testing.assert_array_equal(out[..., 3], img[..., 3])


def test_clahe_lab_is_opencv_clahe_4x4_clip2_on_lightness():
    img = read_image(sorted(SAMPLES.glob("*.jpg"))[0])
    out = clahe(img)
    lab = cv2.cvtColor(img, cv2.COLOR_RGB2LAB)
    lab[..., 0] = cv2.createCLAHE(2.0, (4, 4)).apply(np.ascontiguousarray(lab[..., 0]))
    np.testing.assert_array_equal(out, cv2.cvtColor(lab, cv2.COLOR_LAB2RGB))


def test_clahe_channels_mode_equalises_each_channel():
    img = read_image(sorted(SAMPLES.glob("*.jpg"))[0])
    out = clahe(img, space="channels")
    op = cv2.createCLAHE(2.0, (4, 4))
    for c in range(3):
        np.testing.assert_array_equal(out[..., c], op.apply(np.ascontiguousarray(img[..., c])))


def test_enhance_is_stretch_then_clahe_and_raises_contrast():
    img = read_image(sorted(SAMPLES.glob("*.jpg"))[0])
    out = enhance_image(img)
    np.testing.assert_array_equal(out, clahe(stretch_channels(img)))
    gray_in = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    gray_out = cv2.cvtColor(out, cv2.COLOR_RGB2GRAY)
    assert gray_out.std() > 1.2 * gray_in.std()  # murky pool frames gain contrast


@pytest.mark.parametrize("shape", [(40, 50), (40, 50, 3), (40, 50, 4)])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_shapes_and_dtypes_preserved(shape, dtype):
    rng = np.random.default_rng(3)
    hi = np.iinfo(dtype).max // 2
    img = rng.integers(hi // 4, hi, shape).astype(dtype)
    for space in ("lab", "channels"):
        out = enhance_image(img, EnhanceOptions(clahe_space=space))
        assert out.shape == img.shape and out.dtype == img.dtype
        assert out.max() > img.max()  # stretched towards the full range


def test_16bit_lab_close_to_8bit_result():
    # A real 16-bit image fills the levels between the 8-bit ones: dither them in, since
    # OpenCV's 16-bit CLAHE uses 65536 bins and its clip limit is per bin.
    img8 = read_image(sorted(SAMPLES.glob("*.jpg"))[0])
    rng = np.random.default_rng(4)
    img16 = (img8.astype(np.uint32) * 257 + rng.integers(0, 257, img8.shape)).astype(np.uint16)
    out8 = enhance_image(img8).astype(float)
    out16 = enhance_image(img16).astype(float) / 257
    assert np.abs(out8 - out16).mean() < 5.0  # in 8-bit gray levels


@pytest.mark.parametrize("bad, message", [
    (np.zeros((4, 4), np.float32), "uint8 or uint16"),
    (np.zeros((4, 4, 2), np.uint8), "shape"),
    (np.zeros((0, 4), np.uint8), "empty"),
    ([[1, 2]], "numpy array"),
])
def test_bad_arrays_raise_value_error(bad, message):
    with pytest.raises(ValueError, match=message):
        enhance_image(bad)


def test_bad_parameters_raise_value_error():
    img = np.zeros((8, 8), np.uint8)
    with pytest.raises(ValueError, match="percentile"):
        stretch_channels(img, 60, 40)
    with pytest.raises(ValueError, match="clip_limit"):
        clahe(img, clip_limit=0)
    with pytest.raises(ValueError, match="space"):
        clahe(img, space="hsv")


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_percentile_limits_match_numpy(dtype):
    from cmapsfm.image.enhance import _percentiles

    rng = np.random.default_rng(5)
    top = np.iinfo(dtype).max
    plane = rng.integers(0, top // 3, (97, 131)).astype(dtype)
    plane[:3, :3] = top  # a few outliers the percentile clip should ignore
    for low, high in [(0.5, 99.5), (0.0, 100.0), (2.0, 98.0), (10.0, 90.0)]:
        np.testing.assert_allclose(_percentiles(plane, low, high),
                                   np.percentile(plane, (low, high)), rtol=0, atol=1e-9)
