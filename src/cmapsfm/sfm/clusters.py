"""Clustered mapping: the view graph cut into overlapping clusters, each mapped as one task on
the executor (a local pool, or a Dask cluster's workers reading the database and the images
from a shared filesystem), the cluster models joined on the driver.

The cut is recursive spectral bisection of the graph of verified pairs weighted by inliers
(the Fiedler vector of its normalised Laplacian, split at its median): a cut through the
weakest links, halves of equal size, down to clusters of at most ``cluster_size`` images.
Each cluster then takes the ``cluster_overlap`` outside images most strongly linked into it,
so neighbouring clusters share images to be aligned through. COLMAP's hierarchical mapper
cuts the same way (normalised cuts) but maps the clusters in threads of one process.
"""

from __future__ import annotations

import logging
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, laplacian
from scipy.sparse.linalg import eigsh

from ..core.colmap import pycolmap
from ..core.cost import own_peak_memory_mb
from ..core.executor import Executor, limit_threads, using
from .registration import relax

log = logging.getLogger(__name__)

#: Below this many images the Fiedler vector is found with a dense solver (exact, and faster).
DENSE_BELOW = 400


def bisect(names: list[str], links: dict[tuple[str, str], int]) -> tuple[list[str], list[str]]:
    """``names`` cut in two halves of equal size through the weakest links (spectral
    bisection); each half keeps the order of ``names``. A graph in several pieces is cut
    between its pieces first."""
    if len(names) < 2:
        raise ValueError(f"need at least 2 images to bisect, got {len(names)}")
    index = {n: k for k, n in enumerate(names)}
    graph = _graph(names, links, index)
    pieces, label = connected_components(graph, directed=False)
    if pieces > 1:  # whole pieces on each side, largest first, sides as even as they go
        sizes = np.bincount(label)
        side, first = np.zeros(len(names), bool), 0
        for piece in np.argsort(-sizes, kind="stable"):
            if first + sizes[piece] <= len(names) / 2 or first == 0:
                side[label == piece] = True
                first += sizes[piece]
    else:
        fiedler = _fiedler(graph)
        order = np.argsort(fiedler, kind="stable")
        side = np.zeros(len(names), bool)
        side[order[: len(names) // 2]] = True
    return [n for n in names if side[index[n]]], [n for n in names if not side[index[n]]]


def _graph(names: list[str], links: dict[tuple[str, str], int], index: dict[str, int]):
    rows, cols, weights = [], [], []
    for (a, b), inliers in links.items():
        if a in index and b in index and inliers > 0:
            rows += [index[a], index[b]]
            cols += [index[b], index[a]]
            weights += [float(inliers)] * 2
    n = len(names)
    return sp.csr_matrix((weights, (rows, cols)), shape=(n, n))


def _fiedler(graph) -> np.ndarray:
    lap = laplacian(graph, normed=True)
    if graph.shape[0] < DENSE_BELOW:
        return np.linalg.eigh(lap.toarray())[1][:, 1]
    # The second-smallest eigenvector; shift-invert about a small negative value is robust
    # for the near-zero end of the spectrum.
    values, vectors = eigsh(lap.tocsc(), k=2, sigma=-1e-3, which="LM")
    return vectors[:, np.argsort(values)[1]]


def partition(names: list[str], links: dict[tuple[str, str], int], size: int,
              overlap: int) -> list[list[str]]:
    """Clusters of at most ``size`` images covering ``names`` (each in capture order), then
    each grown by the ``overlap`` outside images with the most inliers into it.

    ``links``: ``{(a, b): inliers}`` of the verified pairs.
    """
    if size < 2:
        raise ValueError(f"cluster size must be >= 2, got {size}")
    if overlap < 0:
        raise ValueError(f"overlap must be >= 0, got {overlap}")
    todo, leaves = [list(names)], []
    while todo:
        part = todo.pop()
        if len(part) <= size:
            leaves.append(part)
        else:
            todo += reversed(bisect(part, links))
    leaves.sort(key=lambda c: names.index(c[0]))
    position = {n: k for k, n in enumerate(names)}
    grown = []
    for cluster in leaves:
        inside = set(cluster)
        pull: dict[str, int] = {}
        for (a, b), inliers in links.items():
            if (a in inside) != (b in inside):
                outside = b if a in inside else a
                pull[outside] = pull.get(outside, 0) + inliers
        extra = sorted(pull, key=lambda n: (-pull[n], position[n]))[:overlap]
        grown.append(sorted(inside | set(extra), key=position.__getitem__))
    return grown


@dataclass(frozen=True)
class ClusterModel:
    """What one cluster's task gave: the folder of its largest model (``None``: no model),
    its images and the registered ones, and the task's CPU seconds and peak memory."""

    index: int
    folder: Path | None
    images: int
    registered: int
    cpu_seconds: float
    peak_mb: float


class MapCluster:
    """Worker side: COLMAP's incremental mapper on one cluster's images of the shared
    database, one thread (``relaxed``: with the repairs' lower registration thresholds); the
    largest model is written to the cluster's folder."""

    def __init__(self, database: Path, images: Path, min_model_size: int, seed: int,
                 relaxed: bool = False) -> None:
        self.database, self.images = str(database), str(images)
        self.min_model_size, self.seed, self.relaxed = min_model_size, seed, relaxed

    def __call__(self, item: tuple[int, list[str], Path]) -> ClusterModel:
        limit_threads(1)
        cpu = time.process_time()
        index, names, folder = item
        options = pycolmap.IncrementalPipelineOptions()
        options.num_threads = 1
        options.image_names = list(names)
        options.min_model_size = min(self.min_model_size, len(names))
        options.random_seed = self.seed
        options.extract_colors = False  # the driver colours the joined model
        if self.relaxed:
            relax(options)
        shutil.rmtree(folder, ignore_errors=True)
        scratch = folder.with_name(f".tmp-{folder.name}")
        shutil.rmtree(scratch, ignore_errors=True)
        scratch.mkdir(parents=True)
        try:
            models = pycolmap.incremental_mapping(self.database, self.images, scratch, options)
            best = max(models.values(), key=lambda m: (m.num_reg_images(), m.num_points3D()),
                       default=None)
            if best is not None:
                staging = scratch / "best"
                staging.mkdir()
                best.write(str(staging))
                staging.rename(folder)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
        registered = best.num_reg_images() if best is not None else 0
        return ClusterModel(index, folder if best is not None else None, len(names),
                            registered, time.process_time() - cpu, own_peak_memory_mb())


def map_clusters(database: Path, images: Path, clusters: list[list[str]],
                 folders: list[Path], *, min_model_size: int, seed: int,
                 executor: Executor | None = None, relaxed: bool = False
                 ) -> list[ClusterModel]:
    """Map each cluster as one task on ``executor``; the results in cluster order."""
    task = MapCluster(database, images, min_model_size, seed, relaxed)
    out: list[ClusterModel] = []
    with using(executor) as pool:
        for outcome in pool.map(task, list(zip(range(len(clusters)), clusters, folders))):
            result = outcome.get()
            log.info("cluster %d: %d/%d images registered", result.index, result.registered,
                     result.images)
            out.append(result)
    return sorted(out, key=lambda r: r.index)
