"""`--matcher auto` against exhaustive matching: pairs, matching time, registered images, points.

    python benchmarks/matcher.py [--datasets subvo_pool middlebury_templeRing crops70
                                  subvo_full:4 ...] [--matchers exhaustive auto]
                                 [--variant original] [--exhaustive-max-images 40]
                                 [--max-image-size 3200]

Each set is reconstructed with the first of ``--matchers``, then again from the same features
(the workspace copied, so extraction is not repeated) with each of the others. ``cropsN`` is
``bench_inputs.fountain_crops(N)``; ``NAME:K`` is every K-th image of a dataset
(``subvo_full:4`` is 55 frames, ``:2`` 110, ``:1`` all 220). The defaults of
``reconstruct`` otherwise, so a set of at most ``--exhaustive-max-images`` images is matched
exhaustively by ``auto`` too: pass a smaller value to see what its sequential path does on a
small set.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

from bench_inputs import every_nth, fountain_crops, images_of

from cmapsfm.core.options import EnhanceOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.match.matching import tried_pairs
from cmapsfm.sfm.reconstruct import build_model


def run(ws: Workspace, variant: str, opts: ReconstructOptions) -> tuple:
    report = build_model(ws, variant, opts, enhance_opts=EnhanceOptions()).report
    matching = report.stages["matching"]
    return (len(tried_pairs(ws.database_path)), matching["seconds"], matching["cpu_seconds"],
            report.registered_images, report.images, len(report.models), report.points3D,
            report.pairs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+",
                        default=["subvo_pool", "middlebury_templeRing", "crops70"])
    parser.add_argument("--matchers", nargs="+", default=["exhaustive", "auto"])
    parser.add_argument("--variant", default="original")
    parser.add_argument("--exhaustive-max-images", type=int,
                        default=ReconstructOptions().exhaustive_max_images)
    parser.add_argument("--max-image-size", type=int,
                        default=ReconstructOptions().max_image_size)
    args = parser.parse_args()
    size = args.max_image_size
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.datasets:
            scratch = Path(tmp) / name.replace(":", "_")
            dataset, _, step = name.partition(":")
            if name.startswith("crops"):
                images = fountain_crops(int(name[5:]), scratch / "images")
            elif not images_of(dataset).is_dir():
                print(f"{name}: not found, skipped")
                continue
            else:
                images = every_nth(images_of(dataset), int(step or 1), scratch / "images")
            results = []
            for k, matcher in enumerate(args.matchers):
                if k:
                    shutil.copytree(scratch / args.matchers[0], scratch / matcher,
                                    symlinks=True)
                ws = (Workspace.open if k else Workspace.create)(scratch / matcher, *(
                    () if k else (images,)))
                result = run(ws, args.variant, ReconstructOptions(
                    matcher=matcher, exhaustive_max_images=args.exhaustive_max_images,
                    max_image_size=size))
                results.append((matcher, result))
                print(f"{name}: {matcher} matched {result[0]} pairs ({result[7]})", flush=True)
            rows.append((name, results))
    print(f"\nvariant {args.variant}, {size} px; auto with --exhaustive-max-images "
          f"{args.exhaustive_max_images}\n")
    print(f"| set | matcher | pairs | matching wall s | matching CPU s | registered | models "
          f"| points | points vs {args.matchers[0]} |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, results in rows:
        first = results[0][1]
        for label, r in results:
            share = f"{100 * (r[6] / first[6] - 1):+.1f}%" if first[6] else "-"
            print(f"| {name} | {label} | {r[0]} | {r[1]:.1f} | {r[2]:.1f} | {r[3]}/{r[4]} "
                  f"| {r[5]} | {r[6]:,} | {share} |")


if __name__ == "__main__":
    main()
