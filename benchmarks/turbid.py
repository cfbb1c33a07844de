"""Murky water with ground truth: the shared sets that have true cameras, made turbid with the
underwater image-formation model, reconstructed every way the tool offers.

    python benchmarks/turbid.py [--datasets strecha_fountain-P11,middlebury_templeRing]
                                [--levels mild,moderate,severe] [--size 1024] [--count 30]
                                [--runs 1] [--auto-only]

Each colour channel keeps ``t_c`` of the scene and gains ``(1 - t_c)`` of a blue-green veiling
light ``B``: ``I_c = J_c t_c + B_c (1 - t_c)``, red lost first, then green; then sensor noise
and JPEG compression. For each level the table has the originals and the enhanced images at
COLMAP's fixed SIFT threshold (``min_features 0``) and with adaptive density (2000), the
tournament's best colormap at both, and ``--variant auto``: registered images, models, points,
mean track length and the median camera-centre error against the ground truth.

``--runs N`` runs ``--variant auto`` N times, each in a fresh workspace (its own tournament
and models: COLMAP's multi-threaded matching and mapping are not repeatable), and ends each
level with the spread: min / median / max of registered images, points and centre error.
``--auto-only`` leaves out the other rows.
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from bench_inputs import DATASETS, first_images, spread

from cmapsfm.compare import compare
from cmapsfm.core.errors import TooFewMatchesError
from cmapsfm.core.options import CompareOptions, PipelineOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import decode_image, encode_image, read_image, write_image
from cmapsfm.model.groundtruth import accuracy, load_ground_truth
from cmapsfm.model.sparse import read_models
from cmapsfm.pipeline import reconstruct


@dataclass(frozen=True)
class Turbidity:
    """Per-channel transmission (R, G, B), veiling light (R, G, B in 0..1), noise (gray levels,
    standard deviation) and JPEG quality."""

    transmission: tuple[float, float, float]
    veil: tuple[float, float, float]
    noise: float
    jpeg_quality: int


LEVELS = {
    "mild": Turbidity((0.55, 0.75, 0.85), (0.05, 0.35, 0.45), 1.0, 92),
    "moderate": Turbidity((0.25, 0.45, 0.6), (0.05, 0.35, 0.45), 2.0, 88),
    "severe": Turbidity((0.06, 0.18, 0.3), (0.05, 0.35, 0.45), 3.0, 85),
}


def murk(img: np.ndarray, level: Turbidity, seed: int) -> np.ndarray:
    """``img`` (H, W, 3) RGB uint8 as seen through ``level``'s water."""
    rgb = img.astype(np.float32) / 255.0
    t = np.array(level.transmission, np.float32)
    out = rgb * t + np.array(level.veil, np.float32) * (1 - t)
    out = out * 255.0 + np.random.default_rng(seed).normal(0, level.noise, out.shape)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def make_turbid(images: Path, into: Path, level: Turbidity) -> Path:
    into.mkdir(parents=True)
    for i, path in enumerate(sorted(images.iterdir())):
        img = read_image(path)
        img = img[..., :3] if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
        # JPEG artefacts whatever the format, names kept (the ground truth is by name)
        compressed = decode_image(encode_image(murk(img, level, i), ".jpg",
                                               jpeg_quality=level.jpeg_quality), path)
        write_image(into / path.name, compressed)
    return into


def _gt(dataset: Path) -> Path | None:
    gt = dataset / "gt"
    if not gt.is_dir():
        return None
    par = sorted(gt.glob("*_par.txt"))
    return par[0] if par else gt


def _auto_row(ws: Workspace, opts: ReconstructOptions, truth) -> dict:
    try:
        auto = reconstruct(ws, PipelineOptions(reconstruct=opts)).report
    except TooFewMatchesError:
        return {"variant": "auto", "registered_images": 0}
    err = accuracy(read_models(ws.models())[0], truth).get("centre_error_median")
    return {"variant": f"auto ({auto.variant})", "registered_images": auto.registered_images,
            "models": len(auto.models), "points3D": auto.points3D,
            "mean_track_length": auto.mean_track_length, "centre_error_median": err}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", default="strecha_fountain-P11,middlebury_templeRing")
    parser.add_argument("--levels", default="clean,mild,moderate,severe",
                        help="clean: the originals as they are, the baseline for the error")
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--count", type=int, default=30)
    parser.add_argument("--runs", type=int, default=1, help="runs of --variant auto")
    parser.add_argument("--auto-only", action="store_true")
    args = parser.parse_args()
    print(f"{'dataset':<24}{'level':<10}{'features from':<20}{'registered':>11}{'models':>7}"
          f"{'points':>8}{'track':>7}{'centre err':>11}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.datasets.split(","):
            dataset = DATASETS / name
            if not (dataset / "images").is_dir():
                print(f"{name}: not found, skipped")
                continue
            truth = load_ground_truth(_gt(dataset))
            clean = first_images(dataset / "images", args.count, Path(tmp) / name / "clean")
            opts = ReconstructOptions(max_image_size=args.size)
            for level_name in args.levels.split(","):
                baseline = level_name == "clean"
                folder = clean if baseline else make_turbid(
                    clean, Path(tmp) / name / level_name / "images", LEVELS[level_name])
                ws = Workspace.create(Path(tmp) / name / f"ws-{level_name}", folder)
                variants, densities = ("original", "0") if baseline else (
                    "original,enhanced,top1", "0,2000")
                rows = [] if args.auto_only and not baseline else \
                    _compare_rows(ws, variants, densities, dataset, opts)
                autos = [] if baseline else [
                    _auto_row(ws if k == 0 else Workspace.create(
                        Path(tmp) / name / f"ws-{level_name}-{k}", folder), opts, truth)
                    for k in range(args.runs)]
                for row in rows + autos:
                    err = row.get("centre_error_median")
                    print(f"{name:<24}{level_name:<10}{row['variant']:<20}"
                          f"{row.get('registered_images', 0):>6}/{len(list(folder.iterdir())):<4}"
                          f"{row.get('models', 0):>7}{row.get('points3D', 0):>8}"
                          f"{row.get('mean_track_length', 0):>7.2f}"
                          f"{'' if err is None else f'{err:.4f}':>11}", flush=True)
                if len(autos) > 1:
                    print(f"{name:<24}{level_name:<10}auto over {len(autos)} runs, min / median "
                          f"/ max: registered {_spread(autos, 'registered_images', 0)}; points "
                          f"{_spread(autos, 'points3D', 0)}; centre error "
                          f"{_spread(autos, 'centre_error_median', 4)}", flush=True)


def _compare_rows(ws: Workspace, variants: str, densities: str, dataset: Path,
                  opts: ReconstructOptions) -> list[dict]:
    try:
        return compare(ws, CompareOptions(variants=variants, densities=densities,
                                          gt=str(_gt(dataset))),
                       stages=PipelineOptions(reconstruct=opts)).rows
    except TooFewMatchesError as err:  # every row failed
        return [{"variant": ln.split(":")[0].strip(), "registered_images": 0}
                for ln in str(err).splitlines()[1:]]


def _spread(rows: list[dict], key: str, digits: int) -> str:
    return spread([r[key] for r in rows if r.get(key) is not None], digits)


if __name__ == "__main__":
    main()
