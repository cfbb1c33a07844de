"""Split models before and after ``--repair auto`` on real datasets.

Each dataset is reconstructed from the original images with sequential matching (where
splits happen: only neighbours in capture order are matched) at each image size; the repair
attempts record the state before and after. Printed: models (registered images each) and
registered images before and after repair, what was kept, and the repair's wall time.

    python benchmarks/repair.py [--datasets samples subvo_pool ...] [--sizes 1024 3200]
        [--overlap 5] [--max-images 50] [--gap 0] [--repair auto|window|pooled|relaxed|merge]
        [--runs 1]

``--gap K`` leaves out the K images after the first half of each dataset's selection: a
skipped stretch, so the link across it is weak and the model may split there. ``--runs N``
reconstructs each set N times from scratch with the same options and seed (COLMAP's
multi-threaded matching and mapping are not repeatable) and ends with the spread: min / median
/ max of the registered images, points and repair seconds.
"""

from __future__ import annotations

import argparse
import statistics

from bench_inputs import each_dataset

from cmapsfm.core.errors import TooFewMatchesError
from cmapsfm.core.options import EnhanceOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.sfm.reconstruct import build_model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=[
        "samples", "subvo_pool", "opensfm_lund", "middlebury_templeRing",
        "strecha_fountain-P11"])
    parser.add_argument("--sizes", nargs="+", type=int, default=[1024, 3200])
    parser.add_argument("--overlap", type=int, default=5)
    parser.add_argument("--max-images", type=int, default=50)
    parser.add_argument("--gap", type=int, default=0)
    parser.add_argument("--repair", default="auto",
                        choices=["auto", "window", "pooled", "relaxed", "merge"])
    parser.add_argument("--runs", type=int, default=1)
    args = parser.parse_args()
    rows = []
    for name, folder, scratch in each_dataset(args.datasets, args.max_images, args.gap):
        for size, run in ((size, k) for size in args.sizes for k in range(args.runs)):
            ws = Workspace.create(scratch / f"ws{size}-{run}", folder)
            opts = ReconstructOptions(max_image_size=size, matcher="sequential",
                                      sequential_overlap=args.overlap, repair=args.repair)
            try:
                report = build_model(ws, "original", opts,
                                     enhance_opts=EnhanceOptions()).report
            except TooFewMatchesError as err:
                rows.append((name, size, len(list(folder.iterdir())), "no model",
                             "no model", str(err).split("features ")[-1], 0.0, 0, 0))
                continue
            attempts = report.repair
            after = [m.registered_images for m in report.models]
            before = attempts[0].before["models"] if attempts else after
            kept = ", ".join(a.method for a in attempts if a.kept) or "-"
            seconds = report.stages.get("repair", {}).get("seconds", 0.0)
            rows.append((name, size, report.images, before, after, kept, seconds,
                         report.registered_images, report.points3D))
            for a in attempts:
                print(f"{name} {size} px, {a.method}: {a.why} ({a.seconds} s)", flush=True)
    gap = f", {args.gap} images left out mid-sequence" if args.gap else ""
    print(f"sequential matching, overlap {args.overlap}, --repair {args.repair}{gap}; models "
          "as registered images each")
    print(f"{'dataset':<24}{'px':>6}{'images':>8}  {'before':<18}{'after':<18}{'kept':<16}"
          f"{'repair s':>9}")
    for name, size, n, before, after, kept, seconds, _, _ in rows:
        print(f"{name:<24}{size:>6}{n:>8}  {str(before):<18}{str(after):<18}{kept:<16}"
              f"{seconds:>9.1f}")
    if args.runs > 1:
        print(f"spread over {args.runs} runs (min / median / max)")
        print(f"{'dataset':<24}{'px':>6}  {'registered':<16}{'points':<28}{'repair s':<20}")
        for key in dict.fromkeys((r[0], r[1]) for r in rows):
            runs = [r for r in rows if (r[0], r[1]) == key]
            spread = [" / ".join(f"{f(v):,.{digits}f}" for f in (min, statistics.median, max))
                      for v, digits in (([r[7] for r in runs], 0), ([r[8] for r in runs], 0),
                                        ([r[6] for r in runs], 1))]
            print(f"{key[0]:<24}{key[1]:>6}  {spread[0]:<16}{spread[1]:<28}{spread[2]:<20}")


if __name__ == "__main__":
    main()
