"""Frames that hold no depth, found by the race on its first pairs: the early check asked of
every shared set, its murky variants, a diver's video at its full frame rate, a simulated
lawnmower survey and the clips that link without depth, one run each.

    python benchmarks/depth.py [--datasets samples subvo_full ...] [--max-images 220]
        [--murk severe] [--survey-frames 120] [--rows results/depth.jsonl]

For each set, at the race's coarse size under the originals (``cmapsfm.select.depth``):
"first runs turn": of the runs of 3 consecutive pairs the race may play first, those whose
every pair verifies and is a rotation (the race then samples the set); "sampled": the
pairs of 10 frames spread along the set, as the race would score them, asked of every set
whatever its first pairs, so that a set it would wrongly call a no shows up. A false no: a
set plain COLMAP reconstructs whose sample says no depth. Target: the clips that only turn or
stand still a no, every other set possible.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import results
from bench_inputs import DATASETS, each_dataset
from hopeless import clip
from turbid import LEVELS, make_turbid

from cmapsfm.core.executor import LocalExecutor
from cmapsfm.core.options import EnhanceOptions, FeatureOptions, SelectOptions, SimulateOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import scan_images, sequence_order
from cmapsfm.select.depth import DepthQuestion
from cmapsfm.select.scorer import PairScorer
from cmapsfm.select.selection import coarse_density
from cmapsfm.simulate.stage import simulate

DEFAULT = ["samples", "strecha_fountain-P11", "opensfm_lund", "middlebury_templeRing",
           "middlebury_dinoSparseRing", "subvo_pool", "subvo_full"]
#: Sets expected to hold no depth.
NO_DEPTH = ("still clip", "turning clip")


def row(label: str, images: Path, scratch: Path, pool: LocalExecutor, rows: Path) -> None:
    ws = Workspace.create(scratch / f"ws-{label}", images)
    names = sequence_order(scan_images(images).names, None)
    select = SelectOptions()
    opts = replace(select, max_size=select.coarse_size)
    density = coarse_density(FeatureOptions(), select.coarse_size / select.max_size)
    start = time.perf_counter()
    with PairScorer(ws, opts, EnhanceOptions(), pool, density) as scorer:
        question = DepthQuestion(scorer, names, ["original"])
        runs = [list(zip(names[i:i + 3], names[i + 1:i + 4])) for i in range(len(names) - 3)]
        turning = sum(question.first_pairs_turn(r) for r in runs)
        found = question.sampled()
    seconds = time.perf_counter() - start
    possible = found is None or found.possible
    expected = not any(label.startswith(n) for n in NO_DEPTH)
    verdict = ("possible" if possible else "NO DEPTH") + ("" if possible == expected else
                                                          "  (NOT AS EXPECTED)")
    sampled = f"{found.rotations}/{found.pairs}" if found else "none verify"
    largest = f"{found.largest}/{found.sampled}" if found else "-"
    print(f"{label:<34}{len(names):>7}{turning:>6}/{len(runs):<6}{sampled:>12}{largest:>9}"
          f"{seconds:>8.1f}  {verdict}", flush=True)
    results.append(rows, {"set": label, "images": len(names), "first_runs": len(runs),
                          "first_runs_turning": turning,
                          "sampled": found.to_dict() if found else None,
                          "possible": possible, "as_expected": possible == expected,
                          "seconds": round(seconds, 1)})


def survey(into: Path, frames: int) -> Path:
    """A clear-water lawnmower survey of ``frames`` frames at 1280 x 720 (``cmapsfm
    simulate``, textured from fountain-P11, as ``reef_plot.py``)."""
    opts = SimulateOptions(output=str(into), frames=frames, water="clear",
                           textures=str(DATASETS / "strecha_fountain-P11" / "images"))
    with LocalExecutor() as pool:
        simulate(into, opts, executor=pool)
    return into / "images"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=DEFAULT)
    parser.add_argument("--max-images", type=int, default=220)
    parser.add_argument("--murk", nargs="*", default=["severe"], choices=list(LEVELS))
    parser.add_argument("--survey-frames", type=int, default=120)
    parser.add_argument("--rows", type=Path, default=results.path_of("depth"))
    args = parser.parse_args()
    print(f"{'set':<34}{'images':>7}{'first runs turn':>16}{'sampled':>9}{'moved':>9}"
          f"{'wall s':>8}  verdict", flush=True)
    with LocalExecutor() as pool, tempfile.TemporaryDirectory() as tmp:
        for kind in ("still", "turning", "moving", "tiles"):
            row(f"{kind} clip", clip(kind, Path(tmp) / kind / "images"), Path(tmp), pool,
                args.rows)
        if args.survey_frames:
            row(f"simulated survey ({args.survey_frames})",
                survey(Path(tmp) / "survey", args.survey_frames), Path(tmp), pool, args.rows)
        for name, images, scratch in each_dataset(args.datasets, args.max_images):
            row(name, images, scratch, pool, args.rows)
            for level in args.murk:
                murky = make_turbid(images, scratch / f"murky-{level}", LEVELS[level])
                row(f"{name} ({level} murk)", murky, scratch, pool, args.rows)


if __name__ == "__main__":
    main()
