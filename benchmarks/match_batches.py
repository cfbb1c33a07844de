"""How a small set's pairs are best matched: tiles of the pair matrix on the workers, or one
batch in the main process with every thread; every pair, one database of the originals.

    python benchmarks/match_batches.py [--dataset opensfm_lund] [--tiles 8 15]

The originals' features are extracted once; each row then matches every pair of a fresh copy
of that database: as tiles of ``--tiles`` images on a 2-worker pool (each worker one thread,
COLMAP indexing each image once per tile), and as one batch in this process with all threads
(what ``match_database`` does for pairs among at most ``MAX_TILE`` images). The matches must
be the same in every row.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from bench_inputs import images_of

from cmapsfm.core.executor import LocalExecutor
from cmapsfm.core.options import EnhanceOptions, ReconstructOptions
from cmapsfm.image.imageio import scan_images, sequence_order
from cmapsfm.match import matching
from cmapsfm.match.features import extract_variant_features, import_cameras


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="opensfm_lund")
    parser.add_argument("--tiles", type=int, nargs="+", default=[8, 15])
    args = parser.parse_args()
    source = images_of(args.dataset)
    names = sequence_order(scan_images(source).names, None)
    opts = ReconstructOptions()
    pairs = [(a, b) for a in range(1, len(names) + 1) for b in range(a + 1, len(names) + 1)]
    print(f"{args.dataset}: {len(names)} images, {len(pairs)} pairs")
    print(f"{'how':<34}{'batches':>8}{'wall s':>8}{'verified':>10}{'inliers':>10}")
    with tempfile.TemporaryDirectory() as tmp, LocalExecutor() as pool:
        base = Path(tmp) / "base.db"
        import_cameras(base, source, names, opts)
        extract_variant_features(base, source, "original", opts, EnhanceOptions(),
                                 executor=pool)
        runs = [(f"tiles of {t} on {pool.workers} workers", t) for t in args.tiles]
        for label, tile in runs + [(f"one batch here, {pool.threads} threads", None)]:
            database = Path(tmp) / "run.db"
            shutil.copy(base, database)
            saved = matching.MAX_TILE, matching.MIN_TILE
            # A tile below the pairs' images sends them to the workers; None keeps the cut.
            if tile is not None:
                matching.MAX_TILE = matching.MIN_TILE = tile
            try:
                start = time.perf_counter()
                result = matching.match_database(database, opts, executor=pool, pairs=pairs)
                seconds = time.perf_counter() - start
            finally:
                matching.MAX_TILE, matching.MIN_TILE = saved
            batches = len(matching.batches(pairs, tile)) if tile else 1
            print(f"{label:<34}{batches:>8}{seconds:>8.1f}{result.pairs_verified:>10}"
                  f"{result.inlier_matches:>10}", flush=True)


if __name__ == "__main__":
    main()
