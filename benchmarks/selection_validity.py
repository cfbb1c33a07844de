"""Which tournament score predicts the reconstruction? Evidence on real datasets, one run.

For each dataset: every variant (original, enhanced, colormaps) is scored on ALL consecutive
pairs at the selection's resolution, the same pairs for every variant, and each score's total
is computed from those per-pair counts (``cmapsfm.select.tournament.total_of``); then ``compare``
reconstructs every variant. The outcome ranks variants by registered images, then points3D.
Printed per dataset: each score's Spearman rank correlation with the outcome and whether its
best variant is the outcome's best; then the means over the datasets.

    python benchmarks/selection_validity.py [--datasets samples opensfm_lund ...]
        [--variants original enhanced pink bone jet hsv] [--max-images 20]
        [--select-size 640] [--reconstruct-size 1024]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from bench_inputs import each_dataset
from scipy.stats import spearmanr

from cmapsfm.compare import compare
from cmapsfm.core.options import (
    CompareOptions,
    EnhanceOptions,
    PipelineOptions,
    ReconstructOptions,
    SelectOptions,
)
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import scan_images, sequence_order
from cmapsfm.select.scorer import PairScorer
from cmapsfm.select.tournament import SCORES, total_of


def evaluate(name: str, folder: Path, scratch: Path, args) -> dict:
    ws = Workspace.create(scratch / "ws", folder)
    names = sequence_order(scan_images(folder).names, None)
    opts = SelectOptions(max_size=args.select_size, candidates=",".join(args.variants))
    counts = {v: {"inliers": [], "matches": []} for v in args.variants}
    start = time.perf_counter()
    with PairScorer(ws, opts, EnhanceOptions()) as scorer:
        for pair in zip(names, names[1:]):
            for v, s in scorer.evaluate(pair, list(args.variants)).items():
                counts[v]["inliers"].append(s.inliers)
                counts[v]["matches"].append(s.matches)
    scoring_s = time.perf_counter() - start
    totals = {score: {v: total_of(counts[v]["matches" if score == "matches" else "inliers"],
                                  score) for v in args.variants} for score in SCORES}
    result = compare(ws, CompareOptions(variants=",".join(args.variants)),
                     stages=PipelineOptions(reconstruct=ReconstructOptions(
                         max_image_size=args.reconstruct_size)))
    outcome = {r["variant"]: (r.get("registered_images", 0), r.get("points3D", 0))
               for r in result.rows}
    order = sorted(args.variants, key=lambda v: outcome[v])
    outcome_rank = {v: order.index(v) for v in args.variants}
    best = max(args.variants, key=lambda v: outcome[v])
    per_score = {}
    for score in SCORES:
        xs = [totals[score][v] for v in args.variants]
        ys = [outcome_rank[v] for v in args.variants]
        rho = spearmanr(xs, ys).statistic if len(set(xs)) > 1 else float("nan")
        top = max(args.variants, key=lambda v: totals[score][v])
        per_score[score] = {"rho": float(rho), "hit": outcome[top] == outcome[best],
                            "top": top}
    return {"name": name, "images": len(names), "outcome": outcome, "best": best,
            "scores": per_score, "totals": totals, "scoring_s": scoring_s,
            "weakest": {v: min(counts[v]["inliers"]) for v in args.variants}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=[
        "samples", "strecha_fountain-P11", "opensfm_lund", "middlebury_templeRing",
        "subvo_pool"])
    parser.add_argument("--variants", nargs="+",
                        default=["original", "enhanced", "pink", "bone", "jet", "hsv"])
    parser.add_argument("--max-images", type=int, default=20)
    parser.add_argument("--select-size", type=int, default=640)
    parser.add_argument("--reconstruct-size", type=int, default=1024)
    args = parser.parse_args()
    results = []
    for name, folder, scratch in each_dataset(args.datasets, args.max_images):
        r = evaluate(name, folder, scratch, args)
        results.append(r)
        print(f"\n{name}: {r['images']} images; outcome (registered, points3D) and "
              f"weakest consecutive link at {args.select_size} px")
        for v in args.variants:
            print(f"  {v:<10} {str(r['outcome'][v]):>14}  weakest {r['weakest'][v]:>5}")
        print(f"  {'score':<12}{'rho':>6}  top variant  best?")
        for score, s in r["scores"].items():
            hit = "yes" if s["hit"] else "no"
            print(f"  {score:<12}{s['rho']:>6.2f}  {s['top']:<11}  {hit}")
    print(f"\nover {len(results)} datasets ({args.max_images} images at most, variants "
          f"{', '.join(args.variants)}; features {args.select_size} px for scores, "
          f"{args.reconstruct_size} px for models):")
    print(f"{'score':<12}{'mean rho':>9}{'best found':>12}")
    for score in SCORES:
        rhos = [r["scores"][score]["rho"] for r in results]
        hits = sum(r["scores"][score]["hit"] for r in results)
        print(f"{score:<12}{np.nanmean(rhos):>9.2f}{hits:>8}/{len(results)}")


if __name__ == "__main__":
    main()
