"""Mapping at survey scale: the incremental mapper in one process against ``--mapper clustered``
on a Dask cluster of 2 workers, on synthetic sequences with known cameras.

    python benchmarks/scale_mapping.py [--views 500 1000 2000] [--cluster-size 200]
                                       [--workers 2] [--noise 0.5]

Each sequence is ``cmapsfm.testing.synthetic_sequence`` (pycolmap's ``synthesize_dataset``:
chained matches, ``--points`` points seen by every view, keypoints with Gaussian noise; no
pixels). Each run is its own process, so its peak memory is its own; the Dask cluster is
started before the clock starts. Prints wall and CPU seconds, peak memory of the driver,
registered views,
models, centre error against the truth (largest over the views, as a fraction of the extent),
and each column's growth exponent (log time ratio / log size ratio) between sizes.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def one(kind: str, views: int, cluster_size: int, workers: int, noise: float,
        points: int) -> dict:
    from cmapsfm.core.colmap import quiet_logs
    from cmapsfm.core.executor import DaskExecutor
    from cmapsfm.core.options import ReconstructOptions
    from cmapsfm.core.workspace import ModelPaths
    from cmapsfm.model.groundtruth import accuracy, model_poses
    from cmapsfm.sfm.mapping import run_mapper
    from cmapsfm.testing import synthetic_sequence

    quiet_logs()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        truth = synthetic_sequence(root / "database.db", views, points=points,
                                   noise_px=noise, seed=1)
        (root / "images").mkdir()
        paths = ModelPaths(root, (root / "images",))
        opts = ReconstructOptions(mapper=kind, cluster_size=cluster_size)
        executor = DaskExecutor("", jobs=workers) if kind == "clustered" else None
        try:
            cpu, wall = time.process_time(), time.perf_counter()
            models = run_mapper(paths, root / "images", opts, workers, views,
                                executor=executor)
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        finally:
            if executor is not None:
                executor.close()
        error = accuracy(models[0], model_poses(truth)) if models else {}
    return {"kind": kind, "views": views, "wall": wall, "cpu": cpu,
            "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "registered": models[0].num_reg_images() if models else 0,
            "models": len(models), "error": error.get("centre_error_max_fraction")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, nargs="+", default=[500, 1000, 2000])
    parser.add_argument("--cluster-size", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--noise", type=float, default=0.5)
    parser.add_argument("--points", type=int, default=200)
    parser.add_argument("--one", nargs=2, metavar=("KIND", "VIEWS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(one(args.one[0], int(args.one[1]), args.cluster_size, args.workers,
                             args.noise, args.points)))
        return
    rows = []
    for views in args.views:
        for kind in ("incremental", "clustered"):
            done = subprocess.run(
                [sys.executable, __file__, "--one", kind, str(views), "--cluster-size",
                 str(args.cluster_size), "--workers", str(args.workers), "--noise",
                 str(args.noise), "--points", str(args.points)], capture_output=True, text=True,
                check=True)
            rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
            print(f"{kind} {views}: {rows[-1]['wall']:.1f} s", flush=True)
    print(f"\nsynthetic chained sequences of {args.points} points, {args.noise} px noise; "
          f"incremental: one process, "
          f"{args.workers} threads; clustered: clusters of {args.cluster_size} on a Dask "
          f"LocalCluster of {args.workers} workers\n")
    print("| views | mapper | wall s | CPU s (driver) | peak MB (driver) | registered | models "
          "| max centre error / extent | clustered / incremental wall |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|---:|")
    by = {(r["kind"], r["views"]): r for r in rows}
    for r in rows:
        base = by[("incremental", r["views"])]
        ratio = f"{r['wall'] / base['wall']:.2f}x" if r["kind"] == "clustered" else ""
        error = f"{r['error']:.5f}" if r["error"] is not None else "-"
        print(f"| {r['views']} | {r['kind']} | {r['wall']:.1f} | {r['cpu']:.1f} | "
              f"{r['peak_mb']:.0f} | {r['registered']}/{r['views']} | {r['models']} | {error} "
              f"| {ratio} |")
    print("\n| mapper | sizes | growth exponent of wall time |")
    print("|---|---|---:|")
    for kind in ("incremental", "clustered"):
        for a, b in zip(args.views, args.views[1:]):
            exponent = math.log(by[(kind, b)]["wall"] / by[(kind, a)]["wall"]) / math.log(b / a)
            print(f"| {kind} | {a} -> {b} | {exponent:.2f} |")


if __name__ == "__main__":
    main()
