"""Wall time of ``select-colormap`` (22 maps + original + enhanced) and where it goes.

    python benchmarks/select_colormap.py [--max-size 1024 [768 ...]] [--jobs 0]
        [--datasets samples subvo crops70 plot70 dive70] [--schedule race paper]

``cropsN`` is N frames of 1500x1500 cut from fountain-P11 (``bench_inputs.fountain_crops``),
the issue's frame size; ``diveN`` the first N of every 3rd frame of subvo_full (a real
underwater sequence, 1280x720); ``plotN`` a simulated survey of N frames of 1500x1500 in
coastal water (``cmapsfm simulate``, its floor cut from fountain-P11's photos): frames that
link as a survey's do, at the wreck's size, which no shared set has. Each run starts from an
empty workspace (no reused pairs). The stage columns are CPU seconds summed over the worker
processes; "wall" is the elapsed time of the whole selection. Each run writes a row to
``results/select_colormap.jsonl``. Target: wall <= 60 s for 70 frames of 1500x1500 on 2
cores, and at most 1.2x from 12 to 200 frames. (Not named select.py: that would shadow the
standard library's `select` for every script in this folder.)
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import results
from bench_inputs import DATASETS as SHARED
from bench_inputs import dive_count, first_images, fountain_crops, sequence_of

from cmapsfm.core.executor import LocalExecutor
from cmapsfm.core.options import SelectOptions, SimulateOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.select.selection import select_colormap

ROOT = Path(__file__).resolve().parents[1]
DATASETS = {"samples": ROOT / "data/samples/images",
            "subvo": ROOT.parent / "shared/datasets/subvo_pool/images"}


def simulated_plot(frames: int, into: Path) -> Path:
    """``frames`` simulated survey frames of 1500x1500 in coastal water (see the module)."""
    from cmapsfm.simulate.stage import simulate

    opts = SimulateOptions(output=str(into), frames=frames, water="coastal", width=1500,
                           height=1500, textures=str(SHARED / "strecha_fountain-P11/images"))
    with LocalExecutor() as executor:
        simulate(into, opts, executor=executor)
    return into / "images"


def inputs(name: str, scratch: Path) -> Path | None:
    """The images of dataset ``name`` (see the module), or ``None`` when it is not here."""
    if name.startswith("crops"):
        return fountain_crops(int(name[5:]), scratch / name)
    if name.startswith("plot"):
        return simulated_plot(int(name[4:]), scratch / name)
    if dive_count(name):
        return first_images(sequence_of(name, scratch / name), dive_count(name),
                            scratch / name / "images")
    return DATASETS[name] if name in DATASETS and DATASETS[name].is_dir() else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-size", type=int, nargs="+", default=[1024])
    parser.add_argument("--jobs", type=int, default=0)
    parser.add_argument("--datasets", nargs="+", default=list(DATASETS),
                        help="samples, subvo, cropsN (N frames of 1500x1500), diveN or plotN")
    parser.add_argument("--schedule", nargs="+", default=["race"], choices=["race", "paper"])
    parser.add_argument("--rows", type=Path, default=results.path_of("select_colormap"))
    args = parser.parse_args()
    print(f"{os.cpu_count()} CPUs; stage columns are CPU seconds summed over workers")
    print(f"{'dataset':<9}{'images':>7}{'size':>6}{'prepare':>9}{'extract':>9}{'match':>8}"
          f"{'verify':>8}{'extractions':>12}{'pairs':>7}{'schedule':>9}{'wall s':>8}  winner")
    with tempfile.TemporaryDirectory() as scratch:
        for name in args.datasets:
            images = inputs(name, Path(scratch))
            if images is None:
                print(f"{name:<9} missing")
                continue
            for size in args.max_size:
                for schedule in args.schedule:
                    with tempfile.TemporaryDirectory() as tmp:
                        ws = Workspace.create(Path(tmp) / "ws", images)
                        with LocalExecutor(args.jobs) as executor:
                            r = select_colormap(ws, SelectOptions(max_size=size,
                                                                  schedule=schedule),
                                                executor=executor)
                    t = r.timing
                    n = len(list(images.iterdir()))
                    print(f"{name:<9}{n:>7}{size:>6}{t.prepare:>9.1f}{t.extract:>9.1f}"
                          f"{t.match:>8.1f}{t.verify:>8.1f}{t.extractions:>12}"
                          f"{t.pairs_scored:>7}{schedule:>9}{r.seconds:>8.1f}  {r.winner}",
                          flush=True)
                    results.append(args.rows, {
                        "dataset": name, "images": n, "max_size": size, "schedule": schedule,
                        "wall_s": round(r.seconds, 1), "winner": r.winner,
                        "tie": list(r.tournaments[0].tie), **t.to_dict()})


if __name__ == "__main__":
    main()
