"""After a tie in the race: does the rule that settles it pick the best model?

For each dataset the race runs with its defaults (or a wider ``--tolerance``, so that more sets
tie); where it ties, every tied candidate is reconstructed with the build's defaults
(``compare``) and each rule's pick is set beside the best model (most registered images, then
points): the fixed order (the originals, the enhanced images, the colormap that changes the
fewest gray levels) and the tracks on the race's runs of frames, which take the tie from the
fixed order's pick only by more than ``--tie-margin`` (the default rule). Target (issue 40):
after a tie, the model within 2% of the best tied candidate's points on every set where the race
ties. Each set writes a row to ``results/ties.jsonl``.

    python benchmarks/ties.py [--datasets samples strecha_fountain-P11 ...] [--max-images 30]
        [--tolerance 0.02] [--tie-margin 0.02] [--reconstruct-size 3200]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import results
from bench_inputs import each_dataset

from cmapsfm.compare import compare
from cmapsfm.core.options import (
    CompareOptions,
    PipelineOptions,
    ReconstructOptions,
    SelectOptions,
)
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import scan_images
from cmapsfm.select.selection import select_colormap


def one_set(name: str, folder: Path, scratch: Path, args) -> dict:
    ws = Workspace.create(scratch / "ws", folder)
    opts = SelectOptions(tolerance=args.tolerance, tie_margin=args.tie_margin)
    selection = select_colormap(ws, opts)
    row = {"dataset": name, "images": len(scan_images(folder).names),
           "tolerance": args.tolerance, "tie_margin": args.tie_margin,
           "race_s": round(selection.seconds, 1), "winner": selection.winner,
           "tie": list(selection.tournaments[0].tie)}
    if not row["tie"]:
        return row
    settled = selection.settlement
    if settled:
        row.update(fixed=settled.fixed, tracks_counts=settled.tracks, runs=settled.runs,
                   settle_s=settled.seconds)
    else:  # not put to the tracks: the tie is in the fixed order, its pick first
        row.update(fixed=row["tie"][0], tracks_counts={}, runs=[])
    row["tracks"] = selection.winner
    built = compare(ws, CompareOptions(variants=",".join(row["tie"])),
                    stages=PipelineOptions(reconstruct=ReconstructOptions(
                        max_image_size=args.reconstruct_size)))
    outcome = {r["variant"]: (r.get("registered_images", 0), r.get("points3D", 0))
               for r in built.rows}
    best = max(row["tie"], key=lambda c: outcome[c])
    row.update(outcome={c: list(v) for c, v in outcome.items()}, best=best)
    for rule in ("fixed", "tracks"):
        pick = outcome[row[rule]]
        row[f"{rule}_gap"] = round(100 * (1 - pick[1] / max(outcome[best][1], 1)), 2) \
            if pick[0] == outcome[best][0] else 100.0
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=[
        "samples", "strecha_fountain-P11", "opensfm_lund", "middlebury_templeRing",
        "subvo_pool", "dive70"])
    parser.add_argument("--max-images", type=int, default=30)
    parser.add_argument("--tolerance", type=float, default=0.02)
    parser.add_argument("--tie-margin", type=float, default=0.02)
    parser.add_argument("--reconstruct-size", type=int, default=3200)
    parser.add_argument("--rows", type=Path, default=results.path_of("ties"))
    args = parser.parse_args()
    print(f"{'dataset':<24}{'race s':>7}  {'tie':<32}{'fixed':>10}{'gap %':>7}"
          f"{'tracks':>10}{'gap %':>7}  best (registered, points)")
    for name, folder, scratch in each_dataset(args.datasets, args.max_images):
        row = results.append(args.rows, one_set(name, folder, scratch, args))
        if not row["tie"]:
            print(f"{name:<24}{row['race_s']:>7.1f}  no tie: {row['winner']}")
            continue
        print(f"{name:<24}{row['race_s']:>7.1f}  {', '.join(row['tie']):<32}"
              f"{row['fixed']:>10}{row['fixed_gap']:>7.1f}{row['tracks']:>10}"
              f"{row['tracks_gap']:>7.1f}  {row['best']} {tuple(row['outcome'][row['best']])}")


if __name__ == "__main__":
    main()
