"""Repairs at survey scale: each repair alone on a synthetic sequence split by a weak stretch,
at sizes where mapping every image again is what costs.

    python benchmarks/repair_scale.py [--views 250 1000] [--keep 22]

Each sequence is ``cmapsfm.testing.weak_stretch_sequence`` (``synthetic_sequence``: chained
matches, 500 points seen by every view, 0.5 px of keypoint noise, no pixels; its middle four
links keep the matches of only ``--keep`` points): COLMAP's incremental mapper splits there. Each
repair then runs alone, on its own copy of the database, from the same split models; one
process, 2 threads. Prints wall seconds, registered views, models, and the largest centre
error against the truth as a share of the extent.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

METHODS = ("bridge", "window", "global", "relaxed")


def measure(views: int, keep: int) -> list[dict]:
    from cmapsfm.core.colmap import quiet_logs
    from cmapsfm.core.options import ReconstructOptions
    from cmapsfm.core.workspace import ModelPaths
    from cmapsfm.model.groundtruth import accuracy, model_poses
    from cmapsfm.sfm.mapping import run_mapper
    from cmapsfm.sfm.repair import repair
    from cmapsfm.testing import weak_stretch_sequence

    quiet_logs()
    opts = ReconstructOptions(mapper="incremental")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        split_db = root / "split.db"
        truth, names = weak_stretch_sequence(split_db, views, keep)

        def fresh(label: str) -> ModelPaths:
            folder = root / label
            (folder / "images").mkdir(parents=True)
            shutil.copy(split_db, folder / "database.db")
            return ModelPaths(folder, (folder / "images",))

        paths = fresh("split")
        start = time.perf_counter()
        models = run_mapper(paths, paths.root / "images", opts, 2, views)
        rows.append({"views": views, "step": "mapping (splits)",
                     "wall": time.perf_counter() - start,
                     "models": [m.num_reg_images() for m in models], "error": None})
        for method in METHODS:
            paths = fresh(method)
            start = time.perf_counter()
            out, [attempt] = repair(paths, paths.root / "images", names, models, opts, 2,
                                    methods=[method])
            wall = time.perf_counter() - start
            whole = attempt.kept and out[0].num_reg_images() == views
            error = (accuracy(out[0], model_poses(truth))["centre_error_max_fraction"]
                     if attempt.kept else None)
            rows.append({"views": views, "step": method, "wall": wall, "kept": attempt.kept,
                         "whole": whole, "models": [m.num_reg_images() for m in out],
                         "error": error, "why": attempt.why})
            print(f"{views} {method}: {wall:.1f} s, {rows[-1]['models'][:4]}", flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, nargs="+", default=[250, 1000])
    parser.add_argument("--keep", type=int, default=22)
    args = parser.parse_args()
    rows = [row for views in args.views for row in measure(views, args.keep)]
    print(f"\nsynthetic chained sequences, the middle four links tracking {args.keep} points\n")
    print("| views | step | wall s | kept | models (registered each) | largest centre error "
          "/ extent | why |")
    print("|---:|---|---:|---|---|---:|---|")
    for r in rows:
        kept = "" if "kept" not in r else "yes" if r["kept"] else "no"
        error = f"{r['error']:.2%}" if r["error"] is not None else "-"
        sizes = ", ".join(map(str, r["models"][:4])) + (" ..." if len(r["models"]) > 4 else "")
        print(f"| {r['views']} | {r['step']} | {r['wall']:.1f} | {kept} | {sizes} | {error} | "
              f"{r.get('why', '')[:160]} |")


if __name__ == "__main__":
    main()
