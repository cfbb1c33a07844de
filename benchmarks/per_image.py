"""Does ``--variant best-per-image`` beat every single variant? ``compare`` on real datasets,
one run.

For each dataset (its first ``--max-images`` images): ``compare`` reconstructs each single
variant and ``best-per-image`` choosing among the same variants, with the same options. A
model is better when it registers more images, then when it has more points. Printed: each
variant's (registered, points3D, models), how best-per-image split the images, and whether it
beat, tied or lost against the best single variant.

    python benchmarks/per_image.py [--datasets samples subvo_pool ...]
        [--variants original enhanced pink] [--max-images 20] [--size 1024]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from bench_inputs import each_dataset

from cmapsfm.compare import compare
from cmapsfm.core.options import CompareOptions, PipelineOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace


def evaluate(name: str, folder: Path, scratch: Path, args) -> dict:
    ws = Workspace.create(scratch / "ws", folder)
    opts = ReconstructOptions(max_image_size=args.size, per_image_candidates=",".join(
        args.variants), matcher=args.matcher)
    start = time.perf_counter()
    variants = ",".join([*args.variants, "best-per-image"])
    result = compare(ws, CompareOptions(variants=variants),
                     stages=PipelineOptions(reconstruct=opts))
    outcome = {r["variant"]: (r.get("registered_images", 0), r.get("points3D", 0),
                              r.get("models", 0)) for r in result.rows}
    choice = json.loads(ws.per_image_choice.read_text())
    split = {c: sum(v == c for v in choice["choice"].values()) for c in choice["candidates"]}
    best_single = max(args.variants, key=lambda v: outcome[v][:2])
    mixed, single = outcome["best-per-image"][:2], outcome[best_single][:2]
    verdict = "beats" if mixed > single else "ties" if mixed == single else "loses to"
    return {"name": name, "outcome": outcome, "split": split, "base": choice["base"],
            "best_single": best_single, "verdict": verdict,
            "seconds": time.perf_counter() - start}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=[
        "samples", "subvo_pool", "strecha_fountain-P11", "opensfm_lund",
        "middlebury_templeRing"])
    parser.add_argument("--variants", nargs="+", default=["original", "enhanced", "pink"])
    parser.add_argument("--max-images", type=int, default=20)
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--matcher", default="exhaustive")
    args = parser.parse_args()
    results = []
    for name, folder, scratch in each_dataset(args.datasets, args.max_images):
        r = evaluate(name, folder, scratch, args)
        results.append(r)
        print(f"\n{name} ({r['seconds']:.0f} s): best-per-image took "
              + ", ".join(f"{n} from {c}" for c, n in r["split"].items())
              + f" (base {r['base']})", flush=True)
        for v, (reg, pts, models) in r["outcome"].items():
            print(f"  {v:<15} registered {reg:>3}  points3D {pts:>6}  models {models}")
        print(f"  best-per-image {r['verdict']} the best single variant ({r['best_single']})")
    print(f"\n| dataset | {' | '.join(args.variants)} | best-per-image | split | verdict |")
    print(f"|---|{'---|' * len(args.variants)}---|---|---|")
    for r in results:
        cells = [f"{r['outcome'][v][0]} / {r['outcome'][v][1]}"
                 for v in [*args.variants, "best-per-image"]]
        split = ", ".join(f"{c} {n}" for c, n in r["split"].items() if n)
        print(f"| {r['name']} | {' | '.join(cells)} | {split} | {r['verdict']} |")
    wins = sum(r["verdict"] == "beats" for r in results)
    print(f"\nbest-per-image beat every single variant on {wins}/{len(results)} datasets "
          f"(cells: registered / points3D at {args.size} px, {args.max_images} images at most)")


if __name__ == "__main__":
    main()
