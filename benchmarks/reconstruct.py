"""Wall time of ``cmapsfm reconstruct`` against plain pycolmap on the same images, one run.

Plain pycolmap: ``import_images`` (cameras grouped as cmapsfm groups them) +
``extract_features`` on the original files, exhaustive
matching, incremental mapping, with the same options (threads, SIFT, seeds). cmapsfm: the same
images through ``reconstruct`` with ``--variant original`` (pure overhead: in-memory extraction,
resume bookkeeping, reports) and with a colormap (adds enhancement and the tone curve).

    python benchmarks/reconstruct.py [IMAGES] [--variants original bone] [--max-image-size 3200]

Target: cmapsfm / plain <= 1.15 for the same variant of pixels (original).
"""

from __future__ import annotations

import argparse
import sqlite3
import tempfile
import time
from pathlib import Path

from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.executor import resolve_jobs
from cmapsfm.core.options import EnhanceOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.match.features import camera_groups
from cmapsfm.match.matching import verification_options
from cmapsfm.sfm.reconstruct import build_model

ROOT = Path(__file__).resolve().parents[1]


def pairs_tried(database: Path) -> int:
    """Pairs with a row in the database: every pair cmapsfm tried (it writes an empty one for a
    pair without matches; COLMAP's own matchers leave none)."""
    con = sqlite3.connect(f"file:{database}?mode=ro", uri=True)
    try:
        return con.execute("SELECT COUNT(*) FROM (SELECT pair_id FROM matches UNION "
                           "SELECT pair_id FROM two_view_geometries)").fetchone()[0]
    finally:
        con.close()


def _stage_clock():
    """A function giving ``{"seconds", "cpu_seconds"}`` since its last call (threads count)."""
    last = [time.perf_counter(), time.process_time()]

    def lap() -> dict:
        now = [time.perf_counter(), time.process_time()]
        spent = {"seconds": now[0] - last[0], "cpu_seconds": now[1] - last[1]}
        last[:] = now
        return spent
    return lap


def plain_pycolmap(images: Path, out: Path, opts: ReconstructOptions,
                   loop_tree: Path | None = None) -> tuple[float, dict]:
    """Plain pycolmap on ``images``: ``(seconds, {"registered", "points3D", "models",
    "pairs", "stages"})``, the stages' wall and CPU seconds as ``{"features": {...}, ...}``.
    ``loop_tree``: with sequential matching, COLMAP's loop detection by this vocabulary
    tree as well. The database is left in ``out``."""
    threads = resolve_jobs(0)
    n = len(list(images.iterdir()))
    start = time.perf_counter()
    lap = _stage_clock()
    db = out / "database.db"
    pycolmap.Database.open(str(db)).close()
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = opts.camera_model
    # The cameras cmapsfm's --camera-mode auto makes: one per group of the same size and EXIF
    # camera (COLMAP's AUTO gives each video frame its own).
    for group in camera_groups(images, sorted(p.name for p in images.iterdir())).values():
        pycolmap.import_images(db, images, pycolmap.CameraMode.SINGLE, image_names=group,
                               options=reader)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = threads
    extraction.max_image_size = opts.max_image_size
    extraction.sift.max_num_features = opts.max_features
    extraction.sift.first_octave = opts.first_octave
    pycolmap.extract_features(db, images, reader_options=reader, extraction_options=extraction,
                              device=pycolmap.Device.cpu)
    stages = {"features": lap()}
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = threads
    common = dict(matching_options=matching, verification_options=verification_options(opts),
                  device=pycolmap.Device.cpu)
    if opts.matcher == "sequential":  # only when asked: the baseline is exhaustive
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = opts.sequential_overlap
        if loop_tree is not None:
            pairing.loop_detection = True
            pairing.vocab_tree_path = str(loop_tree)
        pycolmap.match_sequential(db, pairing_options=pairing, **common)
        with pycolmap.Database.open(str(db)) as opened:  # loop pairs: those with a row
            pairs = pairs_tried(db) if loop_tree else len(
                {tuple(sorted(p)) for p in
                 pycolmap.SequentialPairGenerator(pairing, opened).all_pairs()})
    else:
        pycolmap.match_exhaustive(db, **common)
        pairs = n * (n - 1) // 2
    stages["matching"] = lap()
    mapping = pycolmap.IncrementalPipelineOptions()
    mapping.num_threads = threads
    mapping.random_seed = opts.seed
    mapping.min_model_size = max(2, min(opts.min_model_size, n // 2))
    (out / "sparse").mkdir()
    models = pycolmap.incremental_mapping(db, images, out / "sparse", mapping)
    stages["mapping"] = lap()
    seconds = time.perf_counter() - start
    best = max(models.values(), key=lambda r: r.num_reg_images()) if models else None
    return seconds, {"registered": best.num_reg_images() if best else 0,
                     "points3D": best.num_points3D() if best else 0,
                     "models": sorted((m.num_reg_images() for m in models.values()),
                                      reverse=True),
                     "pairs": pairs, "stages": stages}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("images", nargs="?", type=Path, default=ROOT / "data/samples/images")
    parser.add_argument("--variants", nargs="+", default=["original", "bone"])
    parser.add_argument("--max-image-size", type=int, default=3200)
    args = parser.parse_args()
    opts = ReconstructOptions(max_image_size=args.max_image_size)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        plain_dir = Path(tmp) / "plain"
        plain_dir.mkdir()
        base, stats = plain_pycolmap(args.images.resolve(), plain_dir, opts)
        rows.append(("plain pycolmap", base, stats["registered"], stats["points3D"]))
        for variant in args.variants:
            ws = Workspace.create(Path(tmp) / f"ws-{variant}", args.images)
            start = time.perf_counter()
            result = build_model(ws, variant, opts, enhance_opts=EnhanceOptions())
            rows.append((f"cmapsfm {variant}", time.perf_counter() - start,
                         result.report.registered_images, result.report.points3D))
    print(f"{args.images}, max image size {args.max_image_size}, {resolve_jobs(0)} threads")
    print(f"{'pipeline':<22}{'wall s':>9}{'ratio':>8}{'registered':>12}{'points3D':>10}")
    for name, seconds, reg, pts in rows:
        print(f"{name:<22}{seconds:>9.1f}{seconds / base:>8.2f}{reg:>12}{pts:>10}")


if __name__ == "__main__":
    main()
