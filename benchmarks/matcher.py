"""`--matcher auto` against exhaustive matching: pairs, matching time, registered images, points.

    python benchmarks/matcher.py [--datasets subvo_pool middlebury_templeRing crops70 ...]
                                 [--variant original] [--exhaustive-max-images 40]
                                 [--max-image-size 3200]

Each set is reconstructed once with every pair matched, then again from the same features
(the workspace copied, so extraction is not repeated) with ``--matcher auto``. ``cropsN`` is
``bench_inputs.fountain_crops(N)``. The defaults of ``reconstruct`` otherwise, so a set of at
most ``--exhaustive-max-images`` images is matched exhaustively by ``auto`` too: pass a
smaller value to see what its sequential path does on a small set.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

from bench_inputs import fountain_crops, images_of

from cmapsfm.core.options import EnhanceOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.sfm.matching import tried_pairs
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
            scratch = Path(tmp) / name
            if name.startswith("crops"):
                images = fountain_crops(int(name[5:]), scratch / "images")
            else:
                images = images_of(name)
                if not images.is_dir():
                    print(f"{name}: not found, skipped")
                    continue
            ws = Workspace.create(scratch / "exhaustive", images)
            full = run(ws, args.variant,
                       ReconstructOptions(matcher="exhaustive", max_image_size=size))
            shutil.copytree(scratch / "exhaustive", scratch / "auto", symlinks=True)
            auto = run(Workspace.open(scratch / "auto"), args.variant, ReconstructOptions(
                matcher="auto", exhaustive_max_images=args.exhaustive_max_images,
                max_image_size=size))
            rows.append((name, full, auto))
            print(f"{name}: auto chose {auto[7]}", flush=True)
    print(f"\nvariant {args.variant}, {size} px; auto with --exhaustive-max-images "
          f"{args.exhaustive_max_images}\n")
    print("| set | matcher | pairs | matching wall s | matching CPU s | registered | models "
          "| points | points vs exhaustive |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, full, auto in rows:
        for label, r in (("exhaustive", full), ("auto", auto)):
            share = f"{100 * (r[6] / full[6] - 1):+.1f}%" if full[6] else "-"
            print(f"| {name} | {label} | {r[0]} | {r[1]:.1f} | {r[2]:.1f} | {r[3]}/{r[4]} "
                  f"| {r[5]} | {r[6]:,} | {share} |")


if __name__ == "__main__":
    main()
