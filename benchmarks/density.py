"""Adaptive detector density: keypoints and extraction time at COLMAP's fixed SIFT threshold
against `--min-features` adaptation, on sample frames faded to lower and lower contrast.

    python benchmarks/density.py [--size 1024] [--min-features 2000]

One thread, first octave -1 (the reconstruction's default). The time ratio is adaptive over
fixed for the same image: 1.00 where the first detection already found enough.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from cmapsfm.core.executor import limit_threads
from cmapsfm.core.options import FeatureOptions
from cmapsfm.image.colormaps import colmap_gray
from cmapsfm.image.imageio import read_image
from cmapsfm.image.sift import extract_dense_enough, extractor, resize_long_side

ROOT = Path(__file__).resolve().parents[1]


def faded(gray: np.ndarray, contrast: float, seed: int) -> np.ndarray:
    out = 128 + (gray.astype(np.float32) - 128) * contrast
    out += np.random.default_rng(seed).normal(0, 1.0, gray.shape)  # sensor noise, 1 level
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--min-features", type=int, default=FeatureOptions().min_features)
    parser.add_argument("--images", type=int, default=3)
    args = parser.parse_args()
    limit_threads(1)
    d = FeatureOptions(min_features=args.min_features)
    frames = sorted((ROOT / "data/samples/images").iterdir())[:args.images]
    grays = [resize_long_side(colmap_gray(read_image(p)), args.size) for p in frames]
    print(f"{args.images} sample frames at {args.size} px, min_features {d.min_features}, "
          f"threshold {d.peak_threshold:.5f} .. {d.min_peak_threshold:.5f}")
    print(f"{'contrast':>8}{'fixed kp':>10}{'adaptive kp':>13}{'threshold':>11}"
          f"{'fixed s':>9}{'adaptive s':>12}{'ratio':>7}")
    extractor(8192, -1).extract(grays[0][:64, :64])  # make the extractor before timing
    for contrast in (1.0, 0.3, 0.1, 0.05, 0.03):
        fixed_kp = adaptive_kp = 0
        fixed_s = adaptive_s = 0.0
        thresholds = []
        for i, gray in enumerate(grays):
            image = faded(gray, contrast, i) if contrast < 1 else gray
            start = time.perf_counter()
            fixed_kp += len(extractor(8192, -1).extract(image))
            fixed_s += time.perf_counter() - start
            start = time.perf_counter()
            feats, threshold = extract_dense_enough(
                image, max_num_features=8192, first_octave=-1, min_features=d.min_features,
                peak_threshold=d.peak_threshold, min_peak_threshold=d.min_peak_threshold)
            adaptive_s += time.perf_counter() - start
            adaptive_kp += len(feats)
            thresholds.append(threshold)
        n = len(grays)
        print(f"{contrast:>8.2f}{fixed_kp / n:>10.0f}{adaptive_kp / n:>13.0f}"
              f"{min(thresholds):>11.5f}{fixed_s / n:>9.2f}{adaptive_s / n:>12.2f}"
              f"{adaptive_s / fixed_s:>7.2f}")


if __name__ == "__main__":
    main()
