"""The whole ``cmapsfm run`` (defaults) against plain pycolmap on the originals, one run each,
back to back on the same images.

    python benchmarks/run_vs_colmap.py [--datasets samples strecha_fountain-P11 ...]
                                       [--max-images 50] [--gap 0] [--overlap 0]
                                       [--plain-overlap 0] [--rows results/run_vs_colmap.jsonl]

Plain pycolmap: cameras grouped as cmapsfm groups them, SIFT on the original files, exhaustive
matching, incremental mapping, at the same size (``reconstruct.py``'s ``plain_pycolmap``).
cmapsfm: ``run`` with its defaults (enhance, select-colormap, reconstruct with adaptive density
and repairs, the report page). Wall and CPU seconds per stage as the report records them;
``--gap N`` leaves N images out after the first half (``benchmarks/repair.py``'s split);
``--overlap K`` has both pipelines match sequentially with K neighbours (COLMAP's sequential
matcher; ``--matcher sequential --sequential-overlap K``) instead of exhaustively, so that the
gap splits the model as it does in ``benchmarks/repair.py``. ``--plain-overlap K`` has plain
pycolmap alone match sequentially (K neighbours, quadratic), cmapsfm with its defaults: the
baseline for a survey, where exhaustive matching is out of reach.
Targets (issue 40): at most 1.3x plain's wall time on sets of 11 to 110 frames, 1.0x from 200
frames up, never fewer registered images or points.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import results
from bench_inputs import each_dataset
from reconstruct import plain_pycolmap

from cmapsfm.core.options import ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.pipeline import PipelineOptions, run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=["samples", "strecha_fountain-P11"])
    parser.add_argument("--max-images", type=int, default=50)
    parser.add_argument("--gap", type=int, default=0)
    parser.add_argument("--overlap", type=int, default=0,
                        help="match sequentially with this many neighbours (0: exhaustive)")
    parser.add_argument("--plain-overlap", type=int, default=0,
                        help="plain pycolmap alone matches sequentially with this many")
    parser.add_argument("--rows", type=Path, default=results.path_of("run_vs_colmap"))
    args = parser.parse_args()
    print(f"{'dataset':<26}{'pipeline':<10}{'wall s':>8}{'ratio':>7}{'registered':>12}"
          f"{'models':>8}{'points':>8}  stages (wall s / CPU s)", flush=True)
    reconstruct_opts = (ReconstructOptions(matcher="sequential", sequential_overlap=args.overlap)
                        if args.overlap else ReconstructOptions())
    for name, images, scratch in each_dataset(args.datasets, args.max_images, args.gap):
        count = len(list(images.iterdir()))
        label = (f"{name} ({count}{f', gap {args.gap}' if args.gap else ''}"
                 f"{f', overlap {args.overlap}' if args.overlap else ''})")
        out = scratch / "plain"
        out.mkdir()
        plain_opts = (ReconstructOptions(matcher="sequential",
                                         sequential_overlap=args.plain_overlap)
                      if args.plain_overlap else reconstruct_opts)
        plain_s, plain = plain_pycolmap(images.resolve(), out, plain_opts)
        print(f"{label:<26}{'plain':<10}{plain_s:>8.0f}{1:>7.2f}"
              f"{plain['registered']:>7}/{count:<4}{len(plain['models']):>8}"
              f"{plain['points3D']:>8}  {_stages_text(plain['stages'])}", flush=True)
        ws = Workspace.create(scratch / "ws", images)
        start = time.perf_counter()
        result = run(ws, PipelineOptions(reconstruct=reconstruct_opts))
        seconds = time.perf_counter() - start
        r = result.reconstruction.report
        stages = {"enhance": {"seconds": result.enhanced.seconds, "cpu_seconds": None},
                  "select": {"seconds": result.selection.seconds, "cpu_seconds": None},
                  **(r.spent or r.stages),
                  "page": {"seconds": result.page.seconds, "cpu_seconds": None}}
        shown = _stages_text(stages)
        repaired = [a.method for a in r.repair if a.kept]
        print(f"{'':<26}{'cmapsfm':<10}{seconds:>8.0f}{seconds / plain_s:>7.2f}"
              f"{r.registered_images:>7}/{count:<4}{len(r.models):>8}{r.points3D:>8}  "
              f"{shown}; variant {r.variant}"
              + (f"; repaired by {', '.join(repaired)}" if repaired else ""), flush=True)
        results.append(args.rows, {
            "dataset": name, "frames": count, "gap": args.gap, "overlap": args.overlap,
            "plain_overlap": args.plain_overlap, "plain_s": round(plain_s, 1),
            "plain_registered": plain["registered"], "plain_models": len(plain["models"]),
            "plain_points": plain["points3D"], "cmapsfm_s": round(seconds, 1),
            "ratio": round(seconds / plain_s, 3), "registered": r.registered_images,
            "models": len(r.models), "points": r.points3D, "variant": r.variant,
            "repaired": repaired})


def _stages_text(stages: dict) -> str:
    """``features 13/25, matching 15/28``: each stage's wall (and CPU) seconds."""
    return ", ".join(f"{k} {v['seconds']:.0f}" + (f"/{v['cpu_seconds']:.0f}"
                                                if v.get("cpu_seconds") else "")
                     for k, v in stages.items())


if __name__ == "__main__":
    main()
