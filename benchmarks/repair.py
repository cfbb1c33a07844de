"""Split models before and after ``--repair auto`` on real datasets.

Each dataset is reconstructed from the original images with sequential matching (where
splits happen: only neighbours in capture order are matched) at each image size; the repair
attempts record the state before and after. Printed: models (registered images each) and
registered images before and after repair, what was kept, and the repair's wall time.

    python benchmarks/repair.py [--datasets samples subvo_pool ...] [--sizes 1024 3200]
        [--overlap 5] [--max-images 50] [--gap 0] [--repair auto|merge|window|...]
        [--restarts 3 ...] [--runs 1]

``--gap K`` leaves out the K images after the first half of each dataset's selection: a
skipped stretch, so the link across it is weak and the model may split there. ``--runs N``
reconstructs each set N times from scratch with the same options and seed (COLMAP's
multi-threaded matching and mapping are not repeatable) and ends with the spread: min / median
/ max of the registered images, points and repair seconds. ``--restarts K ...`` repeats
everything for each number of restart seeds; ``--overlap 0`` matches exhaustively.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from bench_inputs import each_dataset, spread

from cmapsfm.core import atomic
from cmapsfm.core.errors import TooFewMatchesError
from cmapsfm.core.options import EnhanceOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.sfm.reconstruct import build_model
from cmapsfm.sfm.repair import AUTO


@dataclass
class Row:
    """One reconstruction: models before and after the repairs, and what they cost."""

    dataset: str
    size: int
    restarts: int
    images: int
    before: str
    after: str
    kept: str
    seconds: float = 0.0
    registered: int = 0
    points: int = 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=[
        "samples", "subvo_pool", "opensfm_lund", "middlebury_templeRing",
        "strecha_fountain-P11"])
    parser.add_argument("--sizes", nargs="+", type=int, default=[1024, 3200])
    parser.add_argument("--overlap", type=int, default=5,
                        help="sequential matching with this many neighbours (0: exhaustive)")
    parser.add_argument("--max-images", type=int, default=50)
    parser.add_argument("--gap", type=int, default=0)
    parser.add_argument("--repair", default="auto",
                        choices=["auto", *AUTO, "global"])
    parser.add_argument("--restarts", nargs="+", type=int,
                        default=[ReconstructOptions().restarts])
    parser.add_argument("--runs", type=int, default=1)
    args = parser.parse_args()
    rows: list[Row] = []
    matching = dict(matcher="sequential", sequential_overlap=args.overlap) if args.overlap \
        else dict(matcher="exhaustive")
    for name, folder, scratch in each_dataset(args.datasets, args.max_images, args.gap):
        for size, restarts, run in ((size, r, k) for size in args.sizes
                                    for r in args.restarts for k in range(args.runs)):
            ws = Workspace.create(scratch / f"ws{size}-{restarts}-{run}", folder)
            opts = ReconstructOptions(max_image_size=size, repair=args.repair,
                                      restarts=restarts, **matching)
            try:
                report = build_model(ws, "original", opts,
                                     enhance_opts=EnhanceOptions()).report
            except TooFewMatchesError as err:
                rows.append(Row(name, size, restarts, len(list(folder.iterdir())), "no model",
                                "no model", str(err).split("features ")[-1]))
                for a in atomic.read_json(ws.models().state_file).get("repair", []):
                    print(f"{name} {size} px, {a['method']}: {a['why']} ({a['seconds']} s)",
                          flush=True)
                continue
            attempts = report.repair
            after = [m.registered_images for m in report.models]
            before = attempts[0].before["models"] if attempts else after
            rows.append(Row(name, size, restarts, report.images, str(before), str(after),
                            ", ".join(a.method for a in attempts if a.kept) or "-",
                            report.stages.get("repair", {}).get("seconds", 0.0),
                            report.registered_images, report.points3D))
            for a in attempts:
                print(f"{name} {size} px, {a.method}: {a.why} ({a.seconds} s)", flush=True)
    gap = f", {args.gap} images left out mid-sequence" if args.gap else ""
    pairs = f"sequential matching, overlap {args.overlap}" if args.overlap else \
        "exhaustive matching"
    print(f"{pairs}, --repair {args.repair}{gap}; models as registered images each")
    print(f"{'dataset':<24}{'px':>6}{'restarts':>9}{'images':>8}  {'before':<18}{'after':<18}"
          f"{'kept':<16}{'repair s':>9}")
    for r in rows:
        print(f"{r.dataset:<24}{r.size:>6}{r.restarts:>9}{r.images:>8}  {r.before:<18}"
              f"{r.after:<18}{r.kept:<16}{r.seconds:>9.1f}")
    if args.runs > 1:
        print(f"spread over {args.runs} runs (min / median / max)")
        print(f"{'dataset':<24}{'px':>6}{'restarts':>9}  {'registered':<16}{'points':<28}"
              f"{'repair s':<20}")
        for key in dict.fromkeys((r.dataset, r.size, r.restarts) for r in rows):
            runs = [r for r in rows if (r.dataset, r.size, r.restarts) == key]
            print(f"{key[0]:<24}{key[1]:>6}{key[2]:>9}  "
                  f"{spread([r.registered for r in runs], 0):<16}"
                  f"{spread([r.points for r in runs], 0):<28}"
                  f"{spread([r.seconds for r in runs], 1):<20}")


if __name__ == "__main__":
    main()
