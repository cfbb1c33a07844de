"""Sparse mapping with pycolmap (incremental COLMAP or global GLOMAP); models written largest first.

The mapper reads pixels only to colour the points, and it reads them from the ORIGINAL images.
Models are built in a temporary folder and moved into ``sparse/<k>`` only when complete.
"""

from __future__ import annotations

import logging
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..core import progress
from ..core.colmap import pycolmap
from ..core.executor import Executor
from ..core.options import ReconstructOptions
from ..core.workspace import ModelPaths
from ..match.viewgraph import capture_order, read_links
from ..model.sparse import write_models
from .clusters import map_clusters, partition
from .merge import merge_clusters
from .registration import RELAXED, relax
from .usable import min_model_size

log = logging.getLogger(__name__)


@dataclass
class MappingResult:
    models: list = field(default_factory=list)  # pycolmap.Reconstruction, largest first
    seconds: float = 0.0


#: ``--mapper auto`` maps clustered past this many clusters' worth of images. At 1,000 frames
#: of a simulated reef plot (``benchmarks/reef_plot.py``) clusters took 0.70x the incremental
#: mapper's time on 2 workers but 9.3 GB against 7.1; past that, the incremental mapper's
#: growth (exponent 1.87 from 500 to 1,000 frames) rules it out.
AUTO_CLUSTERS = 5


#: ``--global-ba-points auto`` leaves redundant points out of global bundle adjustment from
#: this many images: at 1,000 frames of the reef plot the mapping took 0.71x the time, peaked at
#: 5.4 GB against 7.1 and came 0.0065% of the diagonal from the true cameras against 0.0142%
#: (``benchmarks/reef_plot.py --pipelines incremental covering``); smaller sets are not
#: measured, and keep COLMAP's default.
COVERING_FROM = 1000


def global_ba_points_for(opts: ReconstructOptions, images: int) -> str:
    """What ``opts.global_ba_points`` means for a set of ``images`` images."""
    if opts.global_ba_points != "auto":
        return opts.global_ba_points
    return "covering" if images >= COVERING_FROM else "all"


def mapper_for(opts: ReconstructOptions, images: int) -> str:
    """The mapper ``opts.mapper`` means for a set of ``images`` images."""
    if opts.mapper != "auto":
        return opts.mapper
    return "clustered" if images > AUTO_CLUSTERS * opts.cluster_size else "incremental"


def map_sparse(paths: ModelPaths, source: Path, opts: ReconstructOptions, threads: int,
               num_images: int, executor: Executor | None = None) -> MappingResult:
    """Run the mapper on ``paths.database_path``; write every model to ``paths.model_dir(k)``.

    ``executor`` runs the clusters of ``--mapper clustered``."""
    start = time.perf_counter()
    ordered = run_mapper(paths, source, opts, threads, num_images, executor=executor)
    write_models(paths, ordered)
    return MappingResult(models=ordered, seconds=time.perf_counter() - start)


def run_mapper(paths: ModelPaths, source: Path, opts: ReconstructOptions, threads: int,
               num_images: int, relaxed: bool = False, start_from=None,
               executor: Executor | None = None) -> list:
    """The mapper's models, largest first, coloured from the originals; nothing is written.

    ``relaxed`` lowers the registration thresholds (:data:`.registration.RELAXED`) for a
    repair.
    ``start_from``: a model of this database the incremental mapper continues (registering
    the images it lacks, then making models of what is left) instead of starting over.
    """
    min_size = min_model_size(opts.min_model_size, num_images)
    if opts.mapper == "clustered" and start_from is None and not relaxed:
        models = _map_clustered(paths, source, opts, threads, min_size, executor)
        if models is not None:
            return _ordered_and_coloured(models, source)
        opts = replace(opts, mapper="incremental")  # one cluster: the mapper itself
    for stale in paths.stale_staging_dirs():  # left by a killed run; never a finished model
        shutil.rmtree(stale, ignore_errors=True)
    tmp = paths.new_staging_dir("mapping")
    start = ""
    try:
        (tmp / "models").mkdir()
        if start_from is not None:
            start = str(tmp / "start")
            Path(start).mkdir()
            start_from.write(start)
        if opts.mapper == "incremental":
            options = pycolmap.IncrementalPipelineOptions()
            options.num_threads = threads
            options.min_model_size = min_size
            options.random_seed = opts.seed
            options.mapper.ba_global_ignore_redundant_points3D = (
                global_ba_points_for(opts, num_images) == "covering")
            if relaxed:
                relax(options)
            with progress.bar("mapping (registered images)", num_images) as advance:
                models = pycolmap.incremental_mapping(
                    paths.database_path, source, tmp / "models", options, input_path=start,
                    next_image_callback=lambda: advance(1))
        else:
            options = pycolmap.GlobalPipelineOptions()
            options.num_threads = threads
            options.min_model_size = min_size
            options.random_seed = opts.seed
            models = pycolmap.global_mapping(paths.database_path, source, tmp / "models",
                                             options)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return _ordered_and_coloured(list(models.values()), source)


#: A registered image that observes fewer 3D points than this is left out of its model: fewer
#: than any registration here accepts (:data:`.registration.RELAXED`), a pose the model no
#: longer holds after its points were filtered. Every 4th frame of subvo_full: a frame held by
#: 9 points, far from its neighbours, in the model it did not belong to, while the next model
#: held it by 339; its wrong pose kept the two from being merged and made the repair rails
#: reject a join that moved only it.
MIN_HELD_POINTS = RELAXED["abs_pose_min_num_inliers"]


def _ordered_and_coloured(models: list, source: Path) -> list:
    for rec in models:
        _without_unheld_images(rec)
    ordered = sorted((r for r in models if r.num_reg_images()),
                     key=lambda r: (-r.num_reg_images(), -r.num_points3D()))
    ordered = _without_redundant(ordered)
    for rec in ordered:
        rec.extract_colors_for_all_images(str(source))  # colours from the originals, always
    return ordered


def _map_clustered(paths: ModelPaths, source: Path, opts: ReconstructOptions, threads: int,
                   min_size: int, executor: Executor | None) -> list | None:
    """The clusters' models joined (:mod:`.clusters`), or ``None`` when the view graph is one
    cluster."""
    names, links = read_links(paths.database_path)
    clusters = partition(capture_order(names), links, opts.cluster_size, opts.cluster_overlap)
    if len(clusters) < 2:
        return None
    log.info("mapping %d clusters of %d-%d images", len(clusters),
             min(map(len, clusters)), max(map(len, clusters)))
    folders = [paths.cluster_dir(k) for k in range(len(clusters))]
    results = map_clusters(paths.database_path, source, clusters, folders,
                           min_model_size=min(min_size, opts.cluster_size // 2),
                           seed=opts.seed, executor=executor)
    models = [pycolmap.Reconstruction(str(r.folder)) for r in results if r.folder is not None]
    if not models:
        return []
    joined, notes = merge_clusters(models, paths.database_path, source, paths.sparse_dir,
                                   threads)
    log.info("joined %d of %d cluster models", len(notes) + 1, len(models))
    return joined


def _without_unheld_images(rec) -> None:
    """Deregister the images ``rec`` holds by fewer than :data:`MIN_HELD_POINTS` points (their
    points seen by two images or fewer go with them)."""
    unheld = sorted((im.name, im.frame_id) for im in rec.images.values()
                    if im.has_pose and im.num_points3D < MIN_HELD_POINTS)
    for _, frame_id in unheld:
        rec.deregister_frame(frame_id)
    if unheld:
        log.info("left out %d image(s) the model held by fewer than %d points: %s", len(unheld),
                 MIN_HELD_POINTS, ", ".join(name for name, _ in unheld))


def _without_redundant(models: list) -> list:
    """Drop a model whose registered images all lie in larger models: COLMAP may leave such
    a fragment (models may share up to ``max_model_overlap`` images); it adds nothing."""
    kept, seen = [], set()
    for rec in models:
        names = {im.name for im in rec.images.values() if im.has_pose}
        if kept and names <= seen:
            log.info("dropped a %d-image model whose images are all in larger models",
                     len(names))
            continue
        kept.append(rec)
        seen |= names
    return kept
