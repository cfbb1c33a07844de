"""Scale-out: enhance, feature extraction and matching on 1 and 2 local workers and on a Dask
LocalCluster of 2 workers, as ratios within one run; and Dask's overhead per task.

Each executor is started and warmed up before it is timed (a pool's start is paid once per
command, not per image). Every stage runs in a fresh workspace, and the outputs of all
executors are checked to be identical.

    python benchmarks/executors.py [IMAGES] [--max-image-size 1600] [--tasks 400]

Prints a Markdown table (seconds, speed-up over one worker, Dask against the local pool).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.executor import DaskExecutor, LocalExecutor
from cmapsfm.core.options import EnhanceOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.stages import enhance
from cmapsfm.match.features import extract_variant_features, import_cameras
from cmapsfm.match.matching import match_database, pair_counts

ROOT = Path(__file__).resolve().parents[1]


class _Nothing:
    def __call__(self, x: int) -> int:
        return x


def _digest(folder: Path) -> dict:
    import hashlib

    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def _keypoints(database: Path) -> dict:
    with pycolmap.Database.open(str(database)) as db:
        return {im.name: db.read_keypoints(im.image_id).tobytes() for im in db.read_all_images()}


def run_stages(images: Path, executor, opts: ReconstructOptions, tmp: Path, label: str) -> dict:
    ws = Workspace.create(tmp / label, images)
    t0 = time.perf_counter()
    enhance(ws, EnhanceOptions(), executor=executor)
    t1 = time.perf_counter()
    names = sorted(p.name for p in images.iterdir())
    import_cameras(ws.database_path, images, names, opts)
    t2 = time.perf_counter()
    extract_variant_features(ws.database_path, images, "enhanced", opts, EnhanceOptions(),
                             executor=executor)
    t3 = time.perf_counter()
    match_database(ws.database_path, opts, executor)
    t4 = time.perf_counter()
    return {"enhance": t1 - t0, "features": t3 - t2, "matching": t4 - t3,
            "outputs": (_digest(ws.enhanced_dir), _keypoints(ws.database_path),
                        pair_counts(ws.database_path))}


def overhead(executor, tasks: int) -> float:
    """Seconds per task of a task that does nothing."""
    start = time.perf_counter()
    for _ in executor.map(_Nothing(), range(tasks)):
        pass
    return (time.perf_counter() - start) / tasks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("images", nargs="?", type=Path, default=ROOT / "data/samples/images")
    parser.add_argument("--max-image-size", type=int, default=1600)
    parser.add_argument("--tasks", type=int, default=400)
    args = parser.parse_args()
    opts = ReconstructOptions(max_image_size=args.max_image_size, matcher="exhaustive")
    images = sorted(args.images.iterdir())
    print(f"{len(images)} images from {args.images}, features at {args.max_image_size} px, "
          f"exhaustive matching")
    rows, per_task = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, make in (("local, 1 worker", lambda: LocalExecutor(1)),
                            ("local, 2 workers", lambda: LocalExecutor(2)),
                            ("dask, 2 workers", lambda: DaskExecutor("", jobs=2))):
            with make() as executor:
                per_task[label] = overhead(executor, args.tasks)  # also warms the workers up
                rows[label] = run_stages(args.images, executor, opts, Path(tmp), label)
    reference = rows["local, 1 worker"]["outputs"]
    same = all(r["outputs"] == reference for r in rows.values())
    one, two, dask = (rows[k] for k in rows)
    print("\n| stage | local, 1 worker s | local, 2 workers s | dask, 2 workers s | "
          "local 2 / local 1 speed-up | dask 2 / local 2 time |")
    print("|---|---:|---:|---:|---:|---:|")
    for stage in ("enhance", "features", "matching"):
        print(f"| {stage} | {one[stage]:.2f} | {two[stage]:.2f} | {dask[stage]:.2f} | "
              f"{one[stage] / two[stage]:.2f}x | {dask[stage] / two[stage]:.2f}x |")
    print("\n| executor | overhead per task ms |")
    print("|---|---:|")
    for label, seconds in per_task.items():
        print(f"| {label} | {seconds * 1000:.2f} |")
    print(f"\nidentical outputs (enhanced files, keypoints, pair counts) on all three: {same}")


if __name__ == "__main__":
    main()
