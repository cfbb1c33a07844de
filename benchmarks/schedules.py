"""Which selection schedule finds the best candidate for the least work? The paper's drop-one
tournament against the race, replayed on real score tables.

    python benchmarks/schedules.py [--datasets samples subvo_pool opensfm_lund]
                                   [--max-images 30] [--seeds 20] [--select-size 1024]
                                   [--gap N]

For each dataset every candidate (the 22 maps, enhanced, original) is scored once on every
consecutive pair at the selection's size, and once at the race's coarse size. The reference
ranking is by each candidate's total over all pairs at the selection's size, the most evidence
the selection could have. Each schedule then runs with ``--seeds`` seeds against those tables
(the same counts a real selection would get) and is judged by Spearman's rho of its ranking
against the reference, how often its winner is the reference's winner (or within 2% of its
total), where it ranks ``original``, the candidate-pair evaluations it needed, and the
feature extractions those need (each image once per candidate and size: what costs most).
The race rows vary the settings the real race uses (coarse rounds, their confidence and margin, the
early cut, runs of pairs, the tolerance, the evidence floor); ``race`` is the default. A
full-size extraction costs about four coarse ones: "cost" is full-size + coarse / 4.
``--gap N`` leaves N images out after the first half (``bench_inputs.first_images``): one
consecutive pair then shows views that do not overlap, as where a diver's camera skipped a
stretch.
"""

from __future__ import annotations

import argparse
import statistics
from dataclasses import replace
from functools import partial
from pathlib import Path

from bench_inputs import each_dataset
from scipy.stats import spearmanr

from cmapsfm.core.options import EnhanceOptions, FeatureOptions, SelectOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import scan_images, sequence_order
from cmapsfm.select.scorer import PairScorer
from cmapsfm.select.selection import coarse_density, parse_candidates
from cmapsfm.select.tournament import run_race, run_tournament, total_of


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+",
                        default=["samples", "subvo_pool", "opensfm_lund"])
    parser.add_argument("--max-images", type=int, default=30)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--select-size", type=int, default=1024)
    parser.add_argument("--gap", type=int, default=0)
    parser.add_argument("--keep", type=Path, default=None,
                        help="keep the workspaces here: a second run reuses their scores")
    args = parser.parse_args()
    candidates = parse_candidates("all")
    print(f"{'dataset':<22}{'schedule':<44}{'rho':>6}{'winner found':>14}"
          f"{'original place':>16}{'evaluations':>13}{'full-size':>11}{'coarse':>8}",
          flush=True)
    for name, folder, scratch in each_dataset(args.datasets, args.max_images, args.gap,
                                              into=args.keep):
        ws = Workspace.create(scratch / "ws", folder)
        names = sequence_order(scan_images(folder).names, None)
        opts = SelectOptions(max_size=args.select_size)
        pairs = list(zip(names, names[1:]))
        with PairScorer(ws, opts, EnhanceOptions()) as scorer:
            cells = dict(zip(pairs, scorer.evaluate_many([(p, candidates) for p in pairs])))
        coarse_opts = replace(opts, max_size=opts.coarse_size)
        with PairScorer(ws, coarse_opts, EnhanceOptions(),
                        density=coarse_density(FeatureOptions(),
                                               opts.coarse_size / opts.max_size)) as scorer:
            coarse_cells = dict(zip(pairs, scorer.evaluate_many([(p, candidates)
                                                                 for p in pairs])))
        reference = {c: total_of([s[c].inliers for s in cells.values()], "inliers")
                     for c in candidates}
        best = max(reference.values())
        good = {c for c, v in reference.items() if v >= 0.98 * best}
        ref_order = sorted(candidates, key=lambda c: -reference[c])
        ref_place = ref_order.index("original") + 1

        def evaluate(table, size, pair, remaining, log, seen):
            log.append(len(remaining))
            seen.update((n, c, size) for n in pair for c in remaining)
            return {c: table[pair][c] for c in remaining}

        schedules = _schedules()
        for label, schedule in schedules.items():
            rhos, found, places, work, full, coarse = [], 0, [], [], [], []
            for seed in range(args.seeds):
                log: list[int] = []
                seen: set = set()
                at_full = partial(evaluate, cells, "full", log=log, seen=seen)
                kw = {"coarse": partial(evaluate, coarse_cells, "coarse", log=log, seen=seen)} \
                    if "coarse_rounds" in getattr(schedule, "keywords", {}) else {}
                t = schedule(names, candidates, at_full, seed=seed, **kw)
                ranked = [s.name for s in t.ranking]
                rhos.append(spearmanr([ranked.index(c) for c in candidates],
                                      [ref_order.index(c) for c in candidates]).statistic)
                found += t.winner in good
                places.append(ranked.index("original") + 1)
                work.append(sum(log))
                full.append(sum(size == "full" for _, _, size in seen))
                coarse.append(len(seen) - full[-1])
            print(f"{name + f' ({len(names)})':<22}{label:<44}{statistics.mean(rhos):>6.2f}"
                  f"{f'{found}/{args.seeds}':>14}"
                  f"{f'{statistics.median(places):g} (ref {ref_place})':>16}"
                  f"{statistics.mean(work):>13.0f}{statistics.mean(full):>11.0f}"
                  f"{statistics.mean(coarse):>8.0f}"
                  f"{statistics.mean(full) + statistics.mean(coarse) / 4:>7.0f}", flush=True)


def _schedules() -> dict:
    """The schedules compared, by label: the paper's, the race's variants, the default (as
    ``select.selection`` calls it)."""
    d = SelectOptions()
    race = partial(run_race, min_pairs=d.min_pairs, max_rounds=d.max_rounds,
                   z=d.confidence)
    default = partial(race, run=d.run_length, tolerance=d.tolerance,
                      coarse_rounds=d.coarse_rounds, coarse_z=d.coarse_confidence,
                      coarse_margin=d.coarse_margin, far_behind=d.far_behind,
                      full_size_only=["original"], floor=d.evidence_floor)
    return {
        "paper": run_tournament,
        "race, each pair at random, no tolerance": race,
        "race, all at full size": partial(race, run=d.run_length, tolerance=d.tolerance),
        "race, coarse rounds may drop original": partial(default, full_size_only=[]),
        "race, runs of 2": partial(default, run=2),
        "race, tolerance 0.05": partial(default, tolerance=0.05),
        "race, no evidence floor": partial(default, floor=0),
        "race, at most 16 rounds": partial(default, max_rounds=16),
        "race, coarse drops at z 2.5, no early cut": partial(default, coarse_z=None,
                                                             far_behind=0.0),
        "race, no early cut": partial(default, far_behind=0.0),
        "race, drops at z 2.0": partial(default, z=2.0),
        "race, coarse until 12 rounds linked": partial(default, coarse_rounds=12),
        "race, coarse drops with no margin": partial(default, coarse_margin=0.0),
        "race, coarse margin 0.08": partial(default, coarse_margin=0.08),
        "race (the default)": default,
    }


if __name__ == "__main__":
    main()
