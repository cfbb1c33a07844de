"""A whole ring around a textureless object: plain pycolmap (COLMAP's fixed SIFT threshold)
against ``cmapsfm run`` with its defaults, over several runs.

    python benchmarks/textureless_ring.py [--views 48] [--contrast 0.04] [--runs 5]
                                          [--images DIR]

The object is rendered by ``cmapsfm.testing.make_ring``: two stacked matte boxes on black, one
light, albedo varying by a few per cent, 48 cameras on a full circle (``--images`` reuses a
folder of renders). Each run starts from an empty workspace; the spread (min / median / max
of registered images and points) shows how much an outcome hangs on the mapper's luck.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from reconstruct import plain_pycolmap

from cmapsfm.core.errors import TooFewMatchesError
from cmapsfm.core.options import ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.pipeline import run
from cmapsfm.testing import make_ring


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=48)
    parser.add_argument("--contrast", type=float, default=0.04)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--images", type=Path, help="renders to reuse (made there if empty)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if args.images and any(args.images.glob("*.png")):
            images = args.images
        else:
            folder = args.images.parent if args.images else Path(tmp)
            images = make_ring(folder, views=args.views, contrast=args.contrast)
        print(f"{'run':<5}{'what':<40}{'registered':>11}{'models':>16}{'points':>8}"
              f"{'seconds':>9}", flush=True)
        spread: dict[str, list[tuple[int, int]]] = {"plain": [], "cmapsfm": []}
        for k in range(args.runs):
            out = Path(tmp) / f"plain{k}"
            out.mkdir()
            seconds, plain = plain_pycolmap(images.resolve(), out, ReconstructOptions())
            spread["plain"].append((plain["registered"], plain["points3D"]))
            print(f"{k:<5}{'plain pycolmap, COLMAP defaults':<40}"
                  f"{plain['registered']:>6}/{args.views:<4}"
                  f"{' + '.join(map(str, plain['models'])) or 'none':>16}"
                  f"{plain['points3D']:>8}{seconds:>9.0f}", flush=True)
            ws = Workspace.create(Path(tmp) / f"ws{k}", images)
            start = time.perf_counter()
            try:
                r = run(ws).reconstruction.report
                row = (r.registered_images, r.points3D,
                       " + ".join(str(m.registered_images) for m in r.models), r.variant)
            except TooFewMatchesError:
                row = (0, 0, "none", "?")
            spread["cmapsfm"].append(row[:2])
            print(f"{k:<5}{'cmapsfm run (defaults; features: ' + row[3] + ')':<40}"
                  f"{row[0]:>6}/{args.views:<4}{row[2]:>16}{row[1]:>8}"
                  f"{time.perf_counter() - start:>9.0f}", flush=True)
        print("\nspread over the runs (min / median / max)")
        for name, rows in spread.items():
            reg, pts = [r[0] for r in rows], [r[1] for r in rows]
            print(f"{name:<9} registered {min(reg)} / {statistics.median(reg):g} / {max(reg)}"
                  f"   points {min(pts)} / {statistics.median(pts):g} / {max(pts)}")


if __name__ == "__main__":
    main()
