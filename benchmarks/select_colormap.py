"""Wall time of ``select-colormap`` (22 maps + original + enhanced, drop 1) and where it goes.

    python benchmarks/select_colormap.py [--max-size 1024 [768 ...]] [--jobs 0]
        [--datasets samples subvo]

Each run starts from an empty workspace (no reused pairs). The stage columns are CPU seconds
summed over the worker processes; "wall" is the elapsed time of the whole selection.
Target: wall <= 60 s on 2 cores, whatever the dataset size. (Not named select.py:
that would shadow the standard library's `select` for every script in this folder.)
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from cmapsfm.core.executor import LocalExecutor
from cmapsfm.core.options import SelectOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.select.selection import select_colormap

ROOT = Path(__file__).resolve().parents[1]
DATASETS = {"samples": ROOT / "data/samples/images",
            "subvo": ROOT.parent / "shared/datasets/subvo_pool/images"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-size", type=int, nargs="+", default=[1024])
    parser.add_argument("--jobs", type=int, default=0)
    parser.add_argument("--datasets", nargs="+", default=list(DATASETS), choices=list(DATASETS))
    args = parser.parse_args()
    print(f"{os.cpu_count()} CPUs; stage columns are CPU seconds summed over workers")
    print(f"{'dataset':<9}{'images':>7}{'size':>6}{'prepare':>9}{'extract':>9}{'match':>8}"
          f"{'verify':>8}{'extractions':>12}{'pairs':>7}{'wall s':>8}  winner")
    for name in args.datasets:
        images = DATASETS[name]
        if not images.is_dir():
            print(f"{name:<9} missing: {images}")
            continue
        for size in args.max_size:
            with tempfile.TemporaryDirectory() as tmp:
                ws = Workspace.create(Path(tmp) / "ws", images)
                with LocalExecutor(args.jobs) as executor:
                    r = select_colormap(ws, SelectOptions(max_size=size), executor=executor)
            t = r.timing
            n = len(list(images.iterdir()))
            print(f"{name:<9}{n:>7}{size:>6}{t.prepare:>9.1f}{t.extract:>9.1f}{t.match:>8.1f}"
                  f"{t.verify:>8.1f}{t.extractions:>12}{t.pairs_scored:>7}{r.seconds:>8.1f}"
                  f"  {r.winner}")


if __name__ == "__main__":
    main()
