"""What the HTML report costs beside the run it reports on.

    python benchmarks/page.py [--dataset subvo_pool] [--count 50] [--points 1000000]

Runs ``cmapsfm run`` (defaults) on the dataset's first ``--count`` frames, then writes a dense
cloud of ``--points`` points into the workspace (the sparse points, resampled with a jitter of
a few centimetres, as a stand-in for ``dense``: the page's cost grows with the points it reads
and draws, not with how they were made) and times ``report_page``: once on the run as it is,
once with the dense cloud. The ratio is the page's time over the run's own time (selection
and reconstruction, as the report records them), both from this one run.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_inputs import first_images, images_of

from cmapsfm.core.workspace import Workspace
from cmapsfm.model.sparse import read_models
from cmapsfm.page import report_page
from cmapsfm.pipeline import run


def write_cloud(path: Path, xyz: np.ndarray, rgb: np.ndarray) -> None:
    table = np.zeros(len(xyz), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"),
                                      ("green", "u1"), ("blue", "u1")])
    for k, name in enumerate("xyz"):
        table[name] = xyz[:, k]
    for k, name in enumerate(("red", "green", "blue")):
        table[name] = rgb[:, k]
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(table)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(table.tobytes())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="subvo_pool")
    parser.add_argument("--count", type=int, default=50)
    parser.add_argument("--points", type=int, default=1_000_000)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        images = first_images(images_of(args.dataset), args.count, Path(tmp) / "images")
        ws = Workspace.create(Path(tmp) / "ws", images)
        start = time.perf_counter()
        result = run(ws)
        run_seconds = time.perf_counter() - start
        first_page = result.page.seconds
        rec = read_models(ws.models())[0]
        xyz = np.array([p.xyz for p in rec.points3D.values()])
        rgb = np.array([p.color for p in rec.points3D.values()], np.uint8)
        pick = np.random.default_rng(0).integers(0, len(xyz), args.points)
        scale = 0.002 * np.ptp(xyz, axis=0).max()
        write_cloud(ws.dense_paths.fused,
                    xyz[pick] + np.random.default_rng(1).normal(0, scale, (args.points, 3)),
                    rgb[pick])
        page = report_page(ws)
        report = result.reconstruction.report
        print(f"{'workspace':<34}{'images':>7}{'sparse pts':>11}{'dense pts':>11}"
              f"{'page s':>8}{'run s':>8}{'page/run':>9}")
        for label, points, seconds in (("as run (no dense)", 0, first_page),
                                       (f"with a {args.points:,}-point cloud", args.points,
                                        page.seconds)):
            print(f"{args.dataset + ': ' + label:<34}{report.images:>7}{report.points3D:>11,}"
                  f"{points:>11,}{seconds:>8.1f}{run_seconds - first_page:>8.0f}"
                  f"{seconds / (run_seconds - first_page):>9.1%}", flush=True)


if __name__ == "__main__":
    main()
