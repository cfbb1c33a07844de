"""Whether a model is possible, weighed before any build: the evidence check on every shared
set, its murky variants and a clip of unrelated frames, one run each.

    python benchmarks/evidence.py [--datasets samples opensfm_lund ...] [--max-images 60]

For each set: the check the race asks for when its first run of pairs links under no
candidate (``cmapsfm.select.evidence.weigh``: the originals and the enhanced images at the
race's coarse size, every pair of up to 150 images), asked here of every set, so that a real
set it would call hopeless shows up. A row is a false no when a set plain COLMAP
reconstructs has a largest linked part below what a model needs.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from bench_inputs import each_dataset
from hopeless import unrelated_frames
from turbid import LEVELS, make_turbid

from cmapsfm.core.executor import LocalExecutor
from cmapsfm.core.options import EnhanceOptions, FeatureOptions, ReconstructOptions, SelectOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import scan_images, sequence_order
from cmapsfm.select.evidence import weigh
from cmapsfm.select.scorer import PairScorer
from cmapsfm.select.selection import coarse_density
from cmapsfm.sfm.usable import min_model_size

DEFAULT = ["samples", "strecha_fountain-P11", "opensfm_lund", "middlebury_templeRing",
           "middlebury_dinoSparseRing", "subvo_pool"]


def row(label: str, images: Path, scratch: Path, pool: LocalExecutor) -> None:
    ws = Workspace.create(scratch / f"ws-{label}", images)
    names = sequence_order(scan_images(images).names, None)
    select = SelectOptions()
    size = select.coarse_size
    opts = replace(select, max_size=size)
    density = coarse_density(FeatureOptions(), size / select.max_size)
    needed = min_model_size(ReconstructOptions().min_model_size, len(names))
    start = time.perf_counter()
    with PairScorer(ws, opts, EnhanceOptions(), pool, density) as scorer:
        found = weigh(scorer, names, ["original", "enhanced"], needed)
    seconds = time.perf_counter() - start
    print(f"{label:<28}{found.images:>7}{found.pairs:>7}{found.linked_pairs:>8}"
          f"{found.largest_part:>9}{found.needed:>8}{seconds:>8.1f}  "
          f"{'possible' if found.possible else 'NO MODEL'}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=DEFAULT)
    parser.add_argument("--max-images", type=int, default=60)
    parser.add_argument("--murk", nargs="*", default=["severe"], choices=list(LEVELS))
    args = parser.parse_args()
    print(f"{'set':<28}{'images':>7}{'pairs':>7}{'linked':>8}{'largest':>9}{'needed':>8}"
          f"{'wall s':>8}  verdict", flush=True)
    with LocalExecutor() as pool, tempfile.TemporaryDirectory() as tmp:
        row("unrelated frames (clip)", unrelated_frames(Path(tmp) / "clip"), Path(tmp), pool)
        for name, images, scratch in each_dataset(args.datasets, args.max_images):
            row(name, images, scratch, pool)
            for level in args.murk:
                murky = make_turbid(images, scratch / f"murky-{level}", LEVELS[level])
                row(f"{name} ({level} murk)", murky, scratch, pool)


if __name__ == "__main__":
    main()
