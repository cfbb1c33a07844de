
import cv2
import numpy as np
import piexif
import pytest
from conftest import SAMPLES
from PIL import Image

from cmapsfm.core.errors import InputError
from cmapsfm.image.imageio import read_exif, read_image, scan_images, write_image


def _exif(orientation: int = 1) -> bytes:
    tags = {
        "0th": {piexif.ImageIFD.Make: b"DiveCam", piexif.ImageIFD.Model: b"DC-1",
                piexif.ImageIFD.Orientation: orientation},
        "Exif": {piexif.ExifIFD.FocalLength: (35, 10),
                 piexif.ExifIFD.DateTimeOriginal: b"2026:07:01 10:11:12"},
        "GPS": {piexif.GPSIFD.GPSLatitudeRef: b"N",
                piexif.GPSIFD.GPSLatitude: ((36, 1), (30, 1), (0, 1))},
    }
    return piexif.dump(tags)


def _check_exif(path):
    tags = piexif.load(b"Exif\x00\x00" + read_exif(path))
    assert tags["0th"][piexif.ImageIFD.Make] == b"DiveCam"
    num, den = tags["Exif"][piexif.ExifIFD.FocalLength]
    assert num / den == 3.5  # Pillow (TIFF) reduces 35/10 to 7/2
    assert tags["Exif"][piexif.ExifIFD.DateTimeOriginal] == b"2026:07:01 10:11:12"
    assert tags["GPS"][piexif.GPSIFD.GPSLatitude] == ((36, 1), (30, 1), (0, 1))


@pytest.mark.parametrize("suffix", [".jpg", ".png", ".tif"])
def test_exif_round_trip(tmp_path, suffix):
    img = np.random.default_rng(0).integers(0, 256, (40, 60, 3), dtype=np.uint8)
    path = write_image(tmp_path / f"a{suffix}", img, exif=_exif()[6:])
    _check_exif(path)
    if suffix != ".jpg":
        np.testing.assert_array_equal(read_image(path), img)


def test_orientation_is_ignored_like_colmap(tmp_path):
    img = np.zeros((30, 50, 3), np.uint8)
    img[:10, :10] = 255  # a marker in the stored top-left corner
    src = tmp_path / "rot.jpg"
    Image.fromarray(img).save(src, exif=_exif(orientation=6), quality=95)
    pixels = read_image(src)
    assert pixels.shape == (30, 50, 3)  # not rotated to 50x30
    assert pixels[:10, :10].mean() > 200


@pytest.mark.parametrize("mode, shape, dtype", [
    ("L", (20, 30), np.uint8), ("RGBA", (20, 30, 4), np.uint8), ("P", (20, 30, 3), np.uint8),
    ("I;16", (20, 30), np.uint16),
])
def test_reads_gray_rgba_palette_and_16bit(tmp_path, mode, shape, dtype):
    base = Image.fromarray(np.random.default_rng(1).integers(0, 256, (20, 30, 3), np.uint8))
    im = base.convert("L").convert(mode) if mode == "I;16" else base.convert(mode)
    im.save(tmp_path / "x.png")
    out = read_image(tmp_path / "x.png")
    assert out.shape == shape and out.dtype == dtype


def test_16bit_rgb_tiff_round_trip(tmp_path):
    img = np.random.default_rng(2).integers(0, 65536, (16, 24, 3)).astype(np.uint16)
    write_image(tmp_path / "x.tif", img)
    np.testing.assert_array_equal(read_image(tmp_path / "x.tif"), img)


def test_rgb_order(tmp_path):
    img = np.zeros((4, 4, 3), np.uint8)
    img[..., 0] = 255  # red
    cv2.imwrite(str(tmp_path / "r.png"), img[..., ::-1])
    assert read_image(tmp_path / "r.png")[0, 0].tolist() == [255, 0, 0]


@pytest.mark.parametrize("content, message", [
    (b"", "empty file"),
    (b"this is not an image", "not a JPEG, PNG or TIFF"),
    ("truncated", "corrupt or truncated JPEG"),
])
def test_bad_files_named_in_one_line(tmp_path, content, message):
    if content == "truncated":
        content = sorted(SAMPLES.glob("*.jpg"))[0].read_bytes()[:20000]
    path = tmp_path / "bad.jpg"
    path.write_bytes(content)
    with pytest.raises(InputError) as err:
        read_image(path)
    assert message in str(err.value) and str(path) in str(err.value)
    assert "\n" not in str(err.value)


def test_scan_lists_images_recursively_and_rejects_unsupported(tmp_path):
    (tmp_path / "sub").mkdir()
    for name in ("b.jpg", "a.PNG", "sub/c.tiff"):
        (tmp_path / name).write_bytes(b"x")
    (tmp_path / "notes.txt").write_text("x")
    (tmp_path / ".hidden.jpg").write_bytes(b"x")
    (tmp_path / "raw.heic").write_bytes(b"x")
    (tmp_path / "loop.jpg").symlink_to(tmp_path / "loop.jpg")
    (tmp_path / "sub" / "up").symlink_to(tmp_path)  # a folder loop
    scan = scan_images(tmp_path)
    assert scan.names == ["a.PNG", "b.jpg", "sub/c.tiff"]
    assert dict(scan.rejected) == {
        "loop.jpg": "broken or looping symbolic link",
        "raw.heic": "unsupported format .heic (use JPEG, PNG or TIFF)"}


def test_scan_errors(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        scan_images(tmp_path / "missing")
    with pytest.raises(InputError, match="no JPEG, PNG or TIFF images found"):
        scan_images(tmp_path)
    (tmp_path / "A.jpg").write_bytes(b"x")
    (tmp_path / "a.jpg").write_bytes(b"x")
    with pytest.raises(InputError, match="differ only by case"):
        scan_images(tmp_path)


def test_write_is_atomic_on_failure(tmp_path):
    path = tmp_path / "keep.png"
    path.write_bytes(b"old")
    with pytest.raises(Exception):
        write_image(path, np.zeros((4, 4, 2), np.uint8))  # cannot encode 2 channels
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["keep.png"]
