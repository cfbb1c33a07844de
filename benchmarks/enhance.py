"""Seconds per image for ``enhance`` and for colormap writing, beside the floor.

The floor is what any per-image stage must pay: decode its input and encode its output pixels
(computed beforehand, so the floor encodes exactly the bytes the stage writes: a colormapped image
has far more entropy than a photo and costs about half again as much to encode). JPEG at the
stage's quality; colormapped JPEGs use 4:4:4 chroma, so their floor does too. Everything runs
on one thread (``cv2.setNumThreads(1)``), as each worker of ``--jobs`` does, on the same images,
taking the best of ``--repeat`` passes to damp this machine's noise.

    python benchmarks/enhance.py [IMAGES] [--repeat 5] [--colormap jet]

Targets: enhance <= 1.3x its floor; colormap writing <= 1.2x its floor.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2

from cmapsfm.core.options import EnhanceOptions
from cmapsfm.image.colormaps import colormap_image
from cmapsfm.image.enhance import enhance_image, stretch_channels
from cmapsfm.image.imageio import encode_image, read_exif, read_image, scan_images

ROOT = Path(__file__).resolve().parents[1]


def per_image(paths: list[Path], work, repeat: int) -> float:
    """Best-of-``repeat`` mean seconds per image of ``work(path)``."""
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        for path in paths:
            work(path)
        best = min(best, (time.perf_counter() - start) / len(paths))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("images", nargs="?", type=Path, default=ROOT / "data/samples/images")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--colormap", default="jet")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    paths = [args.images / n for n in scan_images(args.images).names]
    opts = EnhanceOptions()
    q = opts.jpeg_quality
    suffix = paths[0].suffix
    enhanced = {p: enhance_image(read_image(p), opts) for p in paths}

    def floor(p):
        read_image(p)
        encode_image(enhanced[p], suffix, jpeg_quality=q)

    def enhance_one(p):
        encode_image(enhance_image(read_image(p), opts), suffix, jpeg_quality=q,
                     exif=read_exif(p))

    def colormap_one(p):  # reads an enhanced image, as `colormap apply` does
        encode_image(colormap_image(read_image(p), args.colormap), suffix, jpeg_quality=q,
                     exif=read_exif(p), full_chroma=True)

    # Colormap writing reads enhanced images: time it on encoded copies of them.
    tmp = ROOT / "build" / "bench-enhanced"
    tmp.mkdir(parents=True, exist_ok=True)
    enhanced_paths = []
    for p, img in enhanced.items():
        out = tmp / p.name
        out.write_bytes(encode_image(img, suffix, jpeg_quality=q))
        enhanced_paths.append(out)
    colormapped = {p: colormap_image(read_image(p), args.colormap) for p in enhanced_paths}

    def floor_444(p):
        read_image(p)
        encode_image(colormapped[p], suffix, jpeg_quality=q, full_chroma=True)

    h, w = read_image(paths[0]).shape[:2]
    rows = [
        ("enhance", per_image(paths, floor, args.repeat),
         per_image(paths, enhance_one, args.repeat), 1.3),
        (f"colormap {args.colormap}", per_image(enhanced_paths, floor_444, args.repeat),
         per_image(enhanced_paths, colormap_one, args.repeat), 1.2),
    ]
    print(f"{len(paths)} images of {w}x{h} from {args.images}, 1 thread, best of {args.repeat}")
    print(f"{'stage':<16}{'floor ms':>10}{'stage ms':>10}{'ratio':>8}{'target':>8}")
    for name, fl, st, target in rows:
        verdict = "ok" if st / fl <= target else "OVER"
        print(f"{name:<16}{fl * 1e3:>10.1f}{st * 1e3:>10.1f}{st / fl:>8.2f}"
              f"{target:>7.1f}x {verdict}")

    # Where enhance's own time goes (8-bit RGB, default options).
    images = [read_image(p) for p in paths]
    stretched = [stretch_channels(i) for i in images]
    labs = [cv2.cvtColor(i, cv2.COLOR_RGB2LAB) for i in stretched]
    lights = [cv2.extractChannel(lab, 0) for lab in labs]
    equaliser = cv2.createCLAHE(opts.clahe_clip_limit, (opts.clahe_tiles, opts.clahe_tiles))
    parts = {
        "stretch": lambda i: stretch_channels(images[i]),
        "RGB -> Lab": lambda i: cv2.cvtColor(stretched[i], cv2.COLOR_RGB2LAB),
        "CLAHE on L": lambda i: equaliser.apply(lights[i]),
        "Lab -> RGB": lambda i: cv2.cvtColor(labs[i], cv2.COLOR_LAB2RGB),
    }
    print(f"\n{'enhance part':<16}{'ms':>10}")
    for name, work in parts.items():
        print(f"{name:<16}{per_image(list(range(len(paths))), work, args.repeat) * 1e3:>10.1f}")


if __name__ == "__main__":
    main()
