"""``enhance`` as OpenCV does it against one compiled (numba) pass each way, on one thread.

The package's ``enhance_image`` is OpenCV's: the stretch as a lookup, RGB to Lab, CLAHE on L,
Lab to RGB. The compiled alternative folds the stretch into the forward conversion (OpenCV's
own 8-bit fixed-point recipe, so L comes out bit-identical), keeps OpenCV's CLAHE on L, and
converts back in one float32 pass with a linearly interpolated sRGB table. It is here to
answer one question: is a compiled pass faster than OpenCV's vectorised code paths, and does
it match their output within 1 gray level? The package uses it only if both are true.

    python benchmarks/enhance_compiled.py [IMAGES] [--repeat 5]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
from enhance import per_image
from numba import njit

from cmapsfm.image.enhance import enhance_image, stretch_channels
from cmapsfm.image.imageio import read_image, scan_images

ROOT = Path(__file__).resolve().parents[1]

# OpenCV's 8-bit RGB -> Lab: sRGB decoded to 255 * 8 levels, XYZ in 12-bit fixed point over
# the D65 white, cube roots from a table in 15-bit fixed point.
_RGB2XYZ = np.array([[0.412453, 0.357580, 0.180423], [0.212671, 0.715160, 0.072169],
                     [0.019334, 0.119193, 0.950227]])
_XYZ2RGB = np.array([[3.240479, -1.53715, -0.498535], [-0.969256, 1.875991, 0.041556],
                     [0.055648, -0.204043, 1.057311]])
_WHITE = np.array([0.950456, 1.0, 1.088754])


def forward_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    v = np.arange(256) / 255.0
    decoded = np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)
    gamma = np.rint(255 * 8 * decoded).astype(np.int32)
    coeffs = np.rint(4096 * _RGB2XYZ / _WHITE[:, None]).astype(np.int32)
    x = (np.arange(3072, dtype=np.float32) * np.float32(1 / (255 * 8))).astype(np.float64)
    f = np.where(x < 0.008856, x * 7.787 + 16 / 116, np.cbrt(x))
    cbrt = np.minimum(np.rint(32768 * f), 65535).astype(np.int32)
    lshift = -((16 * 255 * 32768 + 50) // 100)
    return gamma, coeffs, cbrt, lshift


def inverse_tables(size: int = 8192) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    lightness = np.arange(256) * 100.0 / 255.0
    small = lightness <= 8.0
    fy = np.where(small, 7.787 * lightness / 903.3 + 16 / 116, (lightness + 16) / 116)
    y = np.where(small, lightness / 903.3, fy ** 3)
    linear = np.arange(size + 1) / size
    encoded = 255 * np.where(linear <= 0.0031308, 12.92 * linear,
                             1.055 * linear ** (1 / 2.4) - 0.055)
    matrix = _XYZ2RGB * _WHITE[None, :]
    return (fy.astype(np.float32), y.astype(np.float32), matrix.astype(np.float32),
            encoded.astype(np.float32))


@njit(cache=True, nogil=True, boundscheck=False)
def stretch_to_lab(px, luts, gamma, c, cbrt, lshift, light, a_out, b_out):
    """Stretch lookup and OpenCV's fixed-point RGB -> Lab in one pass; px is (N, 3) uint8."""
    t0 = np.empty(256, np.int32)
    t1 = np.empty(256, np.int32)
    t2 = np.empty(256, np.int32)
    for v in range(256):
        t0[v] = gamma[luts[0, v]]
        t1[v] = gamma[luts[1, v]]
        t2[v] = gamma[luts[2, v]]
    for i in range(px.shape[0]):
        r = t0[px[i, 0]]
        g = t1[px[i, 1]]
        b = t2[px[i, 2]]
        fx = cbrt[(r * c[0, 0] + g * c[0, 1] + b * c[0, 2] + 2048) >> 12]
        fy = cbrt[(r * c[1, 0] + g * c[1, 1] + b * c[1, 2] + 2048) >> 12]
        fz = cbrt[(r * c[2, 0] + g * c[2, 1] + b * c[2, 2] + 2048) >> 12]
        light[i] = min(max((296 * fy + lshift + 16384) >> 15, 0), 255)
        a_out[i] = min(max((500 * (fx - fy) + 4210688) >> 15, 0), 255)
        b_out[i] = min(max((200 * (fy - fz) + 4210688) >> 15, 0), 255)


@njit(cache=True, nogil=True, boundscheck=False, fastmath=True)
def lab_to_rgb(light, a_in, b_in, fy_of, y_of, matrix, encode, out):
    """8-bit Lab -> RGB in float32, sRGB encoded by linear interpolation in ``encode``."""
    steps = np.float32(encode.shape[0] - 1)
    knee = np.float32(6 / 29)
    a_of = np.empty(256, np.float32)
    b_of = np.empty(256, np.float32)
    for v in range(256):
        a_of[v] = (np.float32(v) - 128) / np.float32(500)
        b_of[v] = (np.float32(v) - 128) / np.float32(200)
    for i in range(light.shape[0]):
        fy = fy_of[light[i]]
        y = y_of[light[i]]
        fx = fy + a_of[a_in[i]]
        fz = fy - b_of[b_in[i]]
        x = fx * fx * fx if fx > knee else (fx - np.float32(16 / 116)) / np.float32(7.787)
        z = fz * fz * fz if fz > knee else (fz - np.float32(16 / 116)) / np.float32(7.787)
        for k in range(3):
            v = matrix[k, 0] * x + matrix[k, 1] * y + matrix[k, 2] * z
            v = min(max(v, np.float32(0)), np.float32(0.99999)) * steps
            j = np.int32(v)
            e = encode[j] + (v - np.float32(j)) * (encode[j + 1] - encode[j])
            out[i, k] = np.uint8(np.int32(e + np.float32(0.5)))


def stretch_tables(img: np.ndarray) -> np.ndarray:
    """The per-channel stretch lookups of ``stretch_channels`` (min-max, 8-bit)."""
    levels = np.arange(256, dtype=np.float64)
    luts = np.empty((3, 256), np.int32)
    for c in range(3):
        low, high = (float(v) for v in cv2.minMaxLoc(np.ascontiguousarray(img[..., c]))[:2])
        luts[c] = levels if high <= low else np.clip(
            np.floor((levels - low) * 255 / (high - low) + 0.5), 0, 255)
    return luts


class Compiled:
    def __init__(self) -> None:
        self.forward = forward_tables()
        self.inverse = inverse_tables()
        self.clahe = cv2.createCLAHE(2.0, (4, 4))

    def lab(self, img: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = img.shape[0] * img.shape[1]
        light, a, b = (np.empty(n, np.uint8) for _ in range(3))
        stretch_to_lab(img.reshape(-1, 3), stretch_tables(img), *self.forward, light, a, b)
        return light, a, b

    def back(self, light, a, b, shape) -> np.ndarray:
        out = np.empty((light.shape[0], 3), np.uint8)
        lab_to_rgb(light, a, b, *self.inverse, out)
        return out.reshape(shape)

    def enhance(self, img: np.ndarray) -> np.ndarray:
        light, a, b = self.lab(img)
        light = self.clahe.apply(light.reshape(img.shape[:2])).ravel()
        return self.back(light, a, b, img.shape)


def best_ms(work, items, repeat: int) -> float:
    """Best-of-``repeat`` mean milliseconds per item (``enhance.per_image``)."""
    return per_image(items, work, repeat) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("images", nargs="?", type=Path, default=ROOT / "data/samples/images")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    images = [read_image(args.images / n) for n in scan_images(args.images).names]
    images = [i for i in images if i.ndim == 3 and i.shape[2] == 3 and i.dtype == np.uint8]
    compiled = Compiled()
    compiled.enhance(images[0])  # compile (or load the cache) before timing

    colours = np.arange(1 << 24, dtype=np.uint32)
    cube = np.stack([colours >> 16, (colours >> 8) & 255, colours & 255], -1).astype(np.uint8)
    cube = cube.reshape(4096, 4096, 3)
    theirs = cv2.cvtColor(cube, cv2.COLOR_RGB2LAB)
    mine = np.stack(compiled.lab(cube), -1).reshape(theirs.shape)
    lab_diff = np.abs(mine.astype(np.int16) - theirs)

    labs = [cv2.cvtColor(stretch_channels(i), cv2.COLOR_RGB2LAB) for i in images]
    flat = [compiled.lab(i) for i in images]
    rows = [
        ("enhance (stretch, Lab, CLAHE, back)", best_ms(enhance_image, images, args.repeat),
         best_ms(compiled.enhance, images, args.repeat)),
        ("stretch + RGB -> Lab", best_ms(lambda i: cv2.cvtColor(stretch_channels(i),
                                                                 cv2.COLOR_RGB2LAB),
                                         images, args.repeat),
         best_ms(compiled.lab, images, args.repeat)),
        ("Lab -> RGB", best_ms(lambda lab: cv2.cvtColor(lab, cv2.COLOR_LAB2RGB), labs,
                               args.repeat),
         best_ms(lambda f: compiled.back(*f, images[0].shape), flat, args.repeat)),
    ]
    h, w = images[0].shape[:2]
    print(f"{len(images)} images of {w}x{h} from {args.images}, 1 thread, best of {args.repeat}")
    print(f"{'part':<38}{'OpenCV ms':>10}{'numba ms':>10}{'numba / OpenCV':>16}")
    for name, ref, alt in rows:
        print(f"{name:<38}{ref:>10.1f}{alt:>10.1f}{alt / ref:>16.2f}")

    diffs = np.concatenate([np.abs(compiled.enhance(i).astype(np.int16) - enhance_image(i)).ravel()
                            for i in images])
    print(f"\nRGB -> Lab on all {1 << 24:,} colours: L differs from OpenCV's in "
          f"{np.count_nonzero(lab_diff[..., 0]):,}, a or b in "
          f"{np.count_nonzero(lab_diff[..., 1:]):,} (at most {int(lab_diff.max())} level)")
    print(f"enhanced pixels against OpenCV's: max difference {int(diffs.max())} levels; "
          f"{np.mean(diffs > 1):.5%} of channel values differ by more than 1, "
          f"{np.mean(diffs != 0):.3%} differ at all")


if __name__ == "__main__":
    main()
