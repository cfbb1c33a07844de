"""Speed, memory and accuracy of ``dense`` on the ray-cast scene with known geometry, one run.

The scene (:mod:`cmapsfm.testing`) is rendered at about 1 MP (1152 x 864 by default) with its
exact sparse model; ``dense`` runs with each setting on a fresh workspace. Accuracy,
completeness and F1 (ETH3D-style) of the fused cloud against the true surface at 2 cm (and
F1 at 1 cm), and at 2% of the median scene depth.

    python benchmarks/dense.py [--width 1152 --height 864 --views 6] [--jobs 2]
        [--murk 0.08 0.0015] [--texture-noise 0 1]

``--murk C S`` renders murky water instead: each image ``0.35 + C x`` the render, plus Gaussian
noise of standard deviation ``S`` (of 1), then 8 bits; ``--texture-noise`` runs each setting at
each of these ``dense.texture_noise`` values (0: the fixed contrast floor).

Targets, on 2 cores at 1 MP with 4 sources: fast <= 6 s and F1@2cm >= 0.92;
quality <= 20 s and F1@2cm >= 0.94 (seconds per reference image).
"""

from __future__ import annotations

import argparse
import itertools
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from cmapsfm.core.executor import LocalExecutor, resolve_jobs
from cmapsfm.core.options import DenseOptions
from cmapsfm.core.ply import read_vertices
from cmapsfm.core.workspace import Workspace
from cmapsfm.dense.stage import dense
from cmapsfm.image.imageio import read_image, write_image
from cmapsfm.testing import cloud_scores, make_scene, surface_samples

SETTINGS = [("fast", 2), ("fast", 4), ("quality", 4)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1152)
    parser.add_argument("--height", type=int, default=864)
    parser.add_argument("--views", type=int, default=6)
    parser.add_argument("--jobs", type=int, default=0, help="0: one per core")
    parser.add_argument("--murk", type=float, nargs=2, metavar=("CONTRAST", "NOISE"))
    parser.add_argument("--texture-noise", type=float, nargs="+",
                        default=[DenseOptions().texture_noise])
    args = parser.parse_args()
    jobs = resolve_jobs(args.jobs)
    megapixels = args.width * args.height / 1e6
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        images, model, views = make_scene(Path(tmp) / "scene", width=args.width,
                                          height=args.height, views=args.views)
        truth = surface_samples(views)
        if args.murk:
            _murky(images, *args.murk)
        tau = 0.02 * float(np.median(np.concatenate([v.depth[v.depth > 0] for v in views])))
        for (quality, sources), noise in itertools.product(SETTINGS, args.texture_noise):
            ws = Workspace.create(Path(tmp) / f"ws-{quality}-{sources}-{noise}", images)
            shutil.copytree(model, ws.sparse_model_dir(0))
            opts = DenseOptions(quality=quality, num_sources=sources, texture_noise=noise,
                                max_image_size=max(args.width, args.height))
            start = time.perf_counter()
            with LocalExecutor(jobs) as executor:
                result = dense(ws, opts, executor=executor)
            wall = time.perf_counter() - start
            v = read_vertices(result.fused_path)
            points = np.stack([v["x"], v["y"], v["z"]], axis=1)
            depth = result.stages["depth maps"]
            per_image = depth["seconds"] / result.depth_maps
            rows.append({
                "setting": f"{quality}, {sources} src, tn {noise:g}", "s/image": per_image,
                "cpu s/image": depth["cpu_seconds"] / result.depth_maps,
                "s/MP": per_image / megapixels, "s/src": per_image / sources,
                "fusion s": result.stages["fusion"]["seconds"], "total s": wall,
                "peak MB": max(s["peak_memory_mb"] for s in result.stages.values()),
                "points": result.dense_points,
                "F1@1cm": cloud_scores(points, truth, 0.01),
                "F1@2cm": cloud_scores(points, truth, 0.02),
                "F1@2%": cloud_scores(points, truth, tau)})
    murk = f", murky (contrast {args.murk[0]:g}, noise {args.murk[1]:g})" if args.murk else ""
    print(f"scene {args.width}x{args.height} ({megapixels:.2f} MP){murk}, {args.views} views, "
          f"{jobs} workers; s/image = depth-map stage wall / images; 2% depth = {tau:.3f} m")
    head = (f"{'setting':<26}{'s/image':>8}{'cpu s/im':>9}{'s/MP':>7}{'s/src':>7}{'fusion':>8}"
            f"{'total s':>8}{'peak MB':>8}{'points':>9}{'acc@2cm':>8}{'comp@2cm':>9}"
            f"{'F1@2cm':>7}{'F1@1cm':>7}{'F1@2%':>7}")
    print(head)
    for r in rows:
        a, b = r["F1@2cm"], r["F1@2%"]
        print(f"{r['setting']:<26}{r['s/image']:>8.2f}{r['cpu s/image']:>9.2f}{r['s/MP']:>7.2f}"
              f"{r['s/src']:>7.2f}{r['fusion s']:>8.1f}{r['total s']:>8.1f}{r['peak MB']:>8.0f}"
              f"{r['points']:>9}{a['accuracy']:>8.3f}{a['completeness']:>9.3f}{a['f1']:>7.3f}"
              f"{r['F1@1cm']['f1']:>7.3f}{b['f1']:>7.3f}")


def _murky(images: Path, contrast: float, noise: float) -> None:
    """Each render as murky water sees it: faint, over a veil, under noise (seeded)."""
    rng = np.random.default_rng(0)
    for path in sorted(images.iterdir()):
        render = read_image(path) / 255
        murky = 0.35 + contrast * render + rng.normal(0, noise, render.shape)
        write_image(path, np.clip(np.round(255 * murky), 0, 255).astype(np.uint8))


if __name__ == "__main__":
    main()
