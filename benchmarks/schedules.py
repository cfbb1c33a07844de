"""Which selection schedule finds the best candidate for the least work? The paper's drop-one
tournament against the race, replayed on real score tables.

    python benchmarks/schedules.py [--datasets samples subvo_pool opensfm_lund]
                                   [--max-images 30] [--seeds 20] [--select-size 1024]

For each dataset every candidate (the 22 maps, enhanced, original) is scored once on every
consecutive pair at the selection's size. The reference ranking is by each candidate's total
over all pairs, the most evidence the selection could have. Each schedule then runs with
``--seeds`` seeds against that table (the same counts a real selection would get) and is
judged by Spearman's rho of its ranking against the reference, how often its winner is the
reference's winner (or within 2% of its total), where it ranks ``original``, and the
candidate-pair evaluations it needed (what costs time). The race's coarse first rounds are not
replayed here (they need a second table); the real timing is in docs/performance.md.
"""

from __future__ import annotations

import argparse
import statistics

from bench_inputs import each_dataset
from scipy.stats import spearmanr

from cmapsfm.core.options import EnhanceOptions, SelectOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import scan_images, sequence_order
from cmapsfm.select.scorer import PairScorer
from cmapsfm.select.selection import parse_candidates
from cmapsfm.select.tournament import run_race, run_tournament, total_of


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+",
                        default=["samples", "subvo_pool", "opensfm_lund"])
    parser.add_argument("--max-images", type=int, default=30)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--select-size", type=int, default=1024)
    args = parser.parse_args()
    candidates = parse_candidates("all")
    print(f"{'dataset':<22}{'schedule':<9}{'rho':>6}{'winner found':>14}{'original place':>16}"
          f"{'evaluations':>13}", flush=True)
    for name, folder, scratch in each_dataset(args.datasets, args.max_images):
        ws = Workspace.create(scratch / "ws", folder)
        names = sequence_order(scan_images(folder).names, None)
        opts = SelectOptions(max_size=args.select_size)
        with PairScorer(ws, opts, EnhanceOptions()) as scorer:
            cells = {pair: scorer.evaluate(pair, candidates) for pair in zip(names, names[1:])}
        reference = {c: total_of([s[c].inliers for s in cells.values()], "inliers")
                     for c in candidates}
        best = max(reference.values())
        good = {c for c, v in reference.items() if v >= 0.98 * best}
        ref_order = sorted(candidates, key=lambda c: -reference[c])
        ref_place = ref_order.index("original") + 1

        def evaluate(pair, remaining, log):
            log.append(len(remaining))
            return {c: cells[pair][c] for c in remaining}

        for label, schedule in (("paper", run_tournament), ("race", run_race)):
            rhos, found, places, work = [], 0, [], []
            for seed in range(args.seeds):
                log: list[int] = []
                t = schedule(names, candidates, lambda p, r, log=log: evaluate(p, r, log),
                             seed=seed)
                ranked = [s.name for s in t.ranking]
                rhos.append(spearmanr([ranked.index(c) for c in candidates],
                                      [ref_order.index(c) for c in candidates]).statistic)
                found += t.winner in good
                places.append(ranked.index("original") + 1)
                work.append(sum(log))
            print(f"{name + f' ({len(names)})':<22}{label:<9}{statistics.mean(rhos):>6.2f}"
                  f"{f'{found}/{args.seeds}':>14}"
                  f"{f'{statistics.median(places):g} (ref {ref_place})':>16}"
                  f"{statistics.mean(work):>13.0f}", flush=True)


if __name__ == "__main__":
    main()
