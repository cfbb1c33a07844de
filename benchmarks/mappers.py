"""The incremental mapper (COLMAP) against the global one (GLOMAP) and the clustered one on the
same matches.

    python benchmarks/mappers.py [--datasets samples strecha_fountain-P11 subvo_full:2 ...]
                                 [--mappers incremental global clustered] [--cluster-size 200]
                                 [--variant original] [--max-image-size 1024] [--repair off]

Each set's features and matches are made once (``reconstruct``'s defaults otherwise); the
workspace is copied and only the mapping is redone with each other mapper. ``NAME:K`` is every
K-th image of a dataset. Repairs are off
unless ``--repair`` says otherwise, so the rows compare the mappers alone. Where the set has
true cameras, the centre error (median, as a fraction of the scene's extent) and the median
rotation error are against them, after a similarity alignment.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

from bench_inputs import DATASETS, every_nth, images_of
from turbid import _gt

from cmapsfm.core.errors import TooFewMatchesError
from cmapsfm.core.options import EnhanceOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.model.groundtruth import accuracy, load_ground_truth
from cmapsfm.model.sparse import read_models
from cmapsfm.sfm.reconstruct import build_model


def row(ws: Workspace, variant: str, opts: ReconstructOptions, truth) -> dict:
    try:
        report = build_model(ws, variant, opts, enhance_opts=EnhanceOptions()).report
    except TooFewMatchesError as err:
        return {"error": str(err).split(": ", 1)[-1].split(";")[0]}
    out = {"seconds": report.stages["mapping"]["seconds"],
           "registered": f"{report.registered_images}/{report.images}",
           "models": len(report.models), "points": report.points3D,
           "track": report.mean_track_length}
    if truth:
        acc = accuracy(read_models(ws.models())[0], truth)
        out["centre"] = acc.get("centre_error_median_fraction")
        out["rotation"] = acc.get("rotation_error_median_deg")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=[
        "samples", "strecha_fountain-P11", "middlebury_templeRing", "middlebury_dinoSparseRing",
        "opensfm_lund", "subvo_pool"])
    parser.add_argument("--variant", default="original")
    parser.add_argument("--max-image-size", type=int, default=1024)
    parser.add_argument("--repair", default="off")
    parser.add_argument("--mappers", nargs="+", default=["incremental", "global"])
    parser.add_argument("--cluster-size", type=int, default=ReconstructOptions().cluster_size)
    args = parser.parse_args()
    table = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.datasets:
            dataset, _, step = name.partition(":")
            if not images_of(dataset).is_dir():
                print(f"{name}: not found, skipped")
                continue
            scratch = Path(tmp) / name.replace(":", "_")
            images = every_nth(images_of(dataset), int(step), scratch / "images") if step \
                else images_of(dataset)
            gt = _gt(DATASETS / dataset) if dataset != "samples" else None
            truth = load_ground_truth(gt) if gt and dataset not in (
                "opensfm_lund", "subvo_full", "subvo_pool") else None
            for k, mapper in enumerate(args.mappers):
                ws_dir = scratch / mapper
                if k:  # the same features and matches
                    shutil.copytree(scratch / args.mappers[0], ws_dir, symlinks=True)
                ws = Workspace.create(ws_dir, images)
                opts = ReconstructOptions(mapper=mapper, repair=args.repair,
                                          max_image_size=args.max_image_size,
                                          cluster_size=args.cluster_size)
                table.append((name, mapper, row(ws, args.variant, opts, truth)))
                print(name, mapper, table[-1][2], flush=True)
    print(f"\nvariant {args.variant}, {args.max_image_size} px, repair {args.repair}\n")
    print("| set | mapper | mapping s | registered | models | points | track | centre error "
          "(of extent) | rotation error (deg) |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, mapper, r in table:
        if "error" in r:
            print(f"| {name} | {mapper} | | {r['error']} | | | | | |")
            continue
        centre = f"{100 * r['centre']:.2f}%" if r.get("centre") is not None else "-"
        rotation = f"{r['rotation']:.2f}" if r.get("rotation") is not None else "-"
        print(f"| {name} | {mapper} | {r['seconds']:.1f} | {r['registered']} | {r['models']} "
              f"| {r['points']:,} | {r['track']:.2f} | {centre} | {rotation} |")


if __name__ == "__main__":
    main()
