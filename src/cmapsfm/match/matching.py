"""Pair selection, matching and two-view geometric verification, into the database.

Which pairs: :mod:`.pairing` (``--matcher auto``), from pycolmap's own pair generators
(exhaustive, spatial, vocabulary tree, sequential with loop detection) here. Batches of pairs
then go to the executor's workers with the features they need;
each worker runs COLMAP's matcher and verifier on a private temporary database (one thread) and
returns the matches and two-view geometries, which this process writes into the database, so
only one process ever writes it (pairs among at most :data:`MAX_TILE` images are one such
batch, run in this process with all its threads). Batches are cut from the pair list alone,
so a run gives the same matches however many workers it has, locally or on Dask. A pair
counts as done once its two-view geometry is stored: a rerun after an interruption only
matches what is missing.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sqlite3
import tempfile
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from ..core import progress
from ..core.colmap import pycolmap
from ..core.cost import WorkerCost, own_peak_memory_mb
from ..core.errors import InputError, OptionsError
from ..core.executor import Executor, using
from ..core.options import ReconstructOptions

log = logging.getLogger(__name__)

#: Smallest and largest side of a tile of the pair matrix (see :func:`batches`), in images. A
#: batch carries its images' features: about 2 MB per image with 8192 features.
MIN_TILE, MAX_TILE = 8, 32


@dataclass
class MatchingResult:
    pairs_matched: int
    pairs_verified: int
    inlier_matches: int
    seconds: float


def verification_options(opts: ReconstructOptions):
    """COLMAP's two-view verification with a fixed RANSAC seed (repeatable runs)."""
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = opts.seed
    return verification


def matching_options(opts: ReconstructOptions, threads: int) -> tuple:
    """``(FeatureMatchingOptions, TwoViewGeometryOptions)`` of every matcher (and repair)."""
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = threads
    matching.max_num_matches = opts.max_num_matches
    return matching, verification_options(opts)


def candidate_pairs(database: Path, opts: ReconstructOptions) -> list[tuple[int, int]]:
    """The image-id pairs ``opts.matcher`` selects, as pycolmap's pair generator gives them."""
    with pycolmap.Database.open(str(database)) as db:
        if opts.matcher == "exhaustive":
            generator = pycolmap.ExhaustivePairGenerator(pycolmap.ExhaustivePairingOptions(), db)
        elif opts.matcher == "sequential":
            pairing = pycolmap.SequentialPairingOptions()
            pairing.overlap = opts.sequential_overlap
            if opts.loop_detection:
                pairing.loop_detection = True
                pairing.vocab_tree_path = user_vocab_tree(opts)
            generator = pycolmap.SequentialPairGenerator(pairing, db)
        elif opts.matcher == "spatial":
            if db.num_pose_priors() == 0:  # import_images reads EXIF GPS
                raise InputError("spatial matching needs GPS positions in the images' EXIF, "
                                 "and none has any; use --matcher exhaustive or sequential",
                                 database)
            pairing = pycolmap.SpatialPairingOptions()
            pairing.max_distance = opts.spatial_max_distance
            generator = pycolmap.SpatialPairGenerator(pairing, db)
        elif opts.matcher == "vocabtree":
            pairing = pycolmap.VocabTreePairingOptions()
            pairing.vocab_tree_path = user_vocab_tree(opts)
            generator = pycolmap.VocabTreePairGenerator(pairing, db)
        else:  # pragma: no cover - the options dataclass only allows the four
            raise OptionsError(f"unknown matcher {opts.matcher!r}")
        return generator.all_pairs()


def match_database(database: Path, opts: ReconstructOptions,
                   executor: Executor | None = None,
                   workers_cost: WorkerCost | None = None,
                   pairs: list[tuple[int, int]] | None = None) -> MatchingResult:
    """Match the pairs ``opts.matcher`` selects (or the image-id ``pairs`` given) and verify
    them geometrically.

    Batches run on ``executor`` (default: a local pool, one worker per core).
    """
    start = time.perf_counter()
    workers_cost = workers_cost if workers_cost is not None else WorkerCost()
    if pairs is None:
        pairs = candidate_pairs(database, opts)
    pairs = list(dict.fromkeys((min(a, b), max(a, b)) for a, b in pairs if a != b))  # once each
    done = tried_pairs(database)
    todo = [p for p in pairs if p not in done]
    if len(todo) < len(pairs):
        log.info("matching: %d of %d pairs matched before, %d to match", len(pairs) - len(todo),
                 len(pairs), len(todo))
    # Local workers put their batch databases in one folder this process removes, so a
    # worker stopped mid-batch (SIGTERM ends them at once) leaves nothing in the temp dir.
    with progress.bar("matching", len(todo)) as advance, using(executor) as pool, \
            pycolmap.Database.open(str(database)) as db, \
            tempfile.TemporaryDirectory(prefix="cmapsfm-match-") as scratch:
        done_here = len({i for pair in todo for i in pair}) <= MAX_TILE
        outcomes = _batch_results(pool, opts, scratch, _Payloads(db), todo, done_here)
        with contextlib.closing(outcomes):  # the workers end before scratch is removed
            for results, (cpu, peak) in outcomes:
                workers_cost.add(0.0 if pool.in_process or done_here else cpu, peak)
                for a, b, matches, geometry in results:
                    if db.exists_matches(a, b):  # left by a run killed before the geometry
                        db.delete_matches(a, b)
                    db.write_matches(a, b, matches)
                    db.write_two_view_geometry(a, b, geometry)  # written last: marks the pair done
                advance(len(results))
    matched, verified, inliers = pair_counts(database)
    return MatchingResult(pairs_matched=matched, pairs_verified=verified,
                          inlier_matches=inliers, seconds=time.perf_counter() - start)


def _batch_results(pool: Executor, opts: ReconstructOptions, scratch: str,
                   payloads: "_Payloads", todo: list[tuple[int, int]], here: bool) -> Iterator:
    """Each batch's ``(results, (cpu s, peak MB))``. With ``here`` (pairs among at most
    :data:`MAX_TILE` images) one batch is matched in this process with the executor's threads,
    which share each image's index: on Lund's 406 pairs 29.3 s, against 33.6 s as three
    tiles and 42.2 s as ten on 2 workers, the same matches (``benchmarks/match_batches.py``)."""
    if here:
        if todo:
            yield MatchBatch(opts, scratch, pool.threads)(payloads.of(todo))
        return
    outcomes = pool.map(MatchBatch(opts, scratch), (payloads.of(b) for b in batches(todo)))
    with contextlib.closing(outcomes):
        for outcome in outcomes:
            yield outcome.get()


def batches(pairs: list[tuple[int, int]], tile: int = 0) -> list[list[tuple[int, int]]]:
    """``pairs`` cut by tiles of the image-pair matrix: ``tile`` images by ``tile`` images.

    A tile's batch holds up to ``tile**2`` pairs among at most ``2 * tile`` images. COLMAP
    indexes each image's descriptors once per batch, which costs about as much as matching one
    pair, so large tiles waste less and small ones spread better. ``0`` takes a quarter
    of the images, within ``MIN_TILE..MAX_TILE``. The matrix's rows and columns run in the
    order a walk along the pairs meets the images (:func:`walk_order`), so images that pair
    share tiles: the pairs at +8 of a sequence form chains (0, 8, 16, ...), which in name order
    would cost two indexings a pair. Depends on the pair list only (not on the workers), so
    every run cuts the same batches.
    """
    ids = walk_order(pairs)
    tile = tile or min(MAX_TILE, max(MIN_TILE, -(-len(ids) // 4)))
    position = {image_id: k for k, image_id in enumerate(ids)}
    tiles: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for a, b in pairs:
        ta, tb = sorted((position[a] // tile, position[b] // tile))
        tiles.setdefault((ta, tb), []).append((a, b))
    return [tiles[key] for key in sorted(tiles)]


def walk_order(pairs: list[tuple[int, int]]) -> list[int]:
    """The images of ``pairs`` in depth-first order along them, from the smallest id and
    always to the smallest unvisited neighbour (a sequence's band of neighbours comes out in
    order, a chain of pairs at one step as the chain)."""
    neighbours: dict[int, set[int]] = {}
    for a, b in pairs:
        neighbours.setdefault(a, set()).add(b)
        neighbours.setdefault(b, set()).add(a)
    order: list[int] = []
    seen: set[int] = set()
    for root in sorted(neighbours):
        stack = [root]
        while stack:
            image = stack.pop()
            if image in seen:
                continue
            seen.add(image)
            order.append(image)
            stack.extend(sorted(neighbours[image] - seen, reverse=True))
    return order


class _Payloads:
    """A batch's pairs with each image's camera, keypoints and descriptors (recently
    used images are kept, so consecutive batches read the database less)."""

    def __init__(self, db, keep: int = 4 * MAX_TILE) -> None:
        self.db = db
        self.keep = keep
        self._images = {im.image_id: im for im in db.read_all_images()}
        self._cameras = {c.camera_id: c for c in db.read_all_cameras()}
        self._cache: OrderedDict[int, tuple] = OrderedDict()

    def of(self, pairs: list[tuple[int, int]]) -> tuple[dict, list]:
        ids = sorted({i for pair in pairs for i in pair})
        return {i: self._image(i) for i in ids}, pairs

    def _image(self, image_id: int) -> tuple:
        if image_id in self._cache:
            self._cache.move_to_end(image_id)
            return self._cache[image_id]
        image = self._images[image_id]
        data = (self._cameras[image.camera_id], self.db.read_keypoints(image_id),
                np.asarray(self.db.read_descriptors(image_id).data))
        self._cache[image_id] = data
        if len(self._cache) > self.keep:
            self._cache.popitem(last=False)
        return data


class MatchBatch:
    """Worker side: COLMAP's matcher and verifier on one batch, in a temporary database.

    ``(images, pairs)`` in, where ``images`` maps image ids to ``(camera, keypoints,
    descriptors)``; ``([(id1, id2, matches, two_view_geometry), ...], (cpu s, peak MB))`` out.
    """

    def __init__(self, opts: ReconstructOptions, scratch: str | None = None,
                 threads: int = 1) -> None:
        self.opts, self.scratch, self.threads = opts, scratch, threads

    def __call__(self, item: tuple[dict, list]) -> tuple[list, tuple[float, float]]:
        cpu_start = time.process_time()
        images, pairs = item
        # ``scratch`` is on the caller's machine; a Dask worker elsewhere uses its own temp dir
        here = self.scratch if self.scratch and os.path.isdir(self.scratch) else None
        with tempfile.TemporaryDirectory(prefix="batch-", dir=here) as tmp:
            database, pair_list = Path(tmp) / "batch.db", Path(tmp) / "pairs.txt"
            with pycolmap.Database.open(str(database)) as db:
                for image_id, (camera, keypoints, descriptors) in images.items():
                    if not db.exists_camera(camera.camera_id):
                        db.write_camera(camera, use_camera_id=True)
                    # named by id: COLMAP's pair list splits lines at spaces, and a user's
                    # file name may hold any character; the results are read back by id
                    db.write_image(pycolmap.Image(name=str(image_id),
                                                  camera_id=camera.camera_id,
                                                  image_id=image_id), use_image_id=True)
                    db.write_keypoints(image_id, keypoints)
                    db.write_descriptors(image_id, pycolmap.FeatureDescriptors(
                        pycolmap.FeatureExtractorType.SIFT, descriptors))
            pair_list.write_text("".join(f"{a} {b}\n" for a, b in pairs), encoding="utf-8")
            matching, verification = matching_options(self.opts, threads=self.threads)
            pairing = pycolmap.ImportedPairingOptions()
            pairing.match_list_path = str(pair_list)
            pycolmap.match_image_pairs(database, matching_options=matching,
                                       pairing_options=pairing,
                                       verification_options=verification,
                                       device=pycolmap.Device.cpu)
            with pycolmap.Database.open(str(database)) as db:
                results = [(a, b, _matches(db, a, b), _geometry(db, a, b)) for a, b in pairs]
        return results, (time.process_time() - cpu_start, own_peak_memory_mb())


def _geometry(db, a: int, b: int):
    if not db.exists_two_view_geometry(a, b):  # not verified: stored empty, so it counts as done
        return pycolmap.TwoViewGeometry()
    return db.read_two_view_geometry(a, b)


def _matches(db, a: int, b: int) -> np.ndarray:
    if not db.exists_matches(a, b):  # e.g. an image without features
        return np.zeros((0, 2), np.uint32)
    return np.asarray(db.read_matches(a, b), dtype=np.uint32)


def verified_points(database: Path, name_a: str, name_b: str) -> tuple[np.ndarray, np.ndarray]:
    """The verified inlier matches between two images of ``database`` as two (N, 2) arrays of
    pixel positions (``name_a``'s, then ``name_b``'s); empty when the pair was not verified."""
    with pycolmap.Database.open(str(database)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        a, b = ids[name_a], ids[name_b]
        if not db.exists_two_view_geometry(a, b):
            return np.zeros((0, 2)), np.zeros((0, 2))
        pairs = np.asarray(db.read_two_view_geometry(a, b).inlier_matches).reshape(-1, 2)
        xy_a = np.asarray(db.read_keypoints(a))[:, :2]
        xy_b = np.asarray(db.read_keypoints(b))[:, :2]
    return xy_a[pairs[:, 0]], xy_b[pairs[:, 1]]


def pair_counts(database: Path) -> tuple[int, int, int]:
    """(pairs with at least one match, pairs with verified inliers, inlier matches in all).

    Not pycolmap's ``num_matched_image_pairs``/``num_verified_image_pairs``: they count every
    pair that was tried, empty ones included (all 45 pairs of two unrelated 5-image scenes).
    """
    con = sqlite3.connect(f"file:{database}?mode=ro", uri=True)
    try:
        matched = con.execute("SELECT COUNT(*) FROM matches WHERE rows > 0").fetchone()[0]
        verified, inliers = con.execute(
            "SELECT COUNT(*), COALESCE(SUM(rows), 0) FROM two_view_geometries WHERE rows > 0"
        ).fetchone()
    finally:
        con.close()
    return int(matched), int(verified), int(inliers)


def tried_pairs(database: Path) -> set[tuple[int, int]]:
    """The image-id pairs ``(a, b)``, ``a < b``, that matching has tried (a pair without
    verified inliers counts too)."""
    con = sqlite3.connect(f"file:{database}?mode=ro", uri=True)
    try:
        rows = con.execute("SELECT pair_id FROM two_view_geometries").fetchall()
    finally:
        con.close()
    return {tuple(sorted(pycolmap.pair_id_to_image_pair(r[0]))) for r in rows}


def user_vocab_tree(opts: ReconstructOptions) -> Path:
    """The user's vocabulary tree file. COLMAP would download one (and abort offline) without."""
    if not opts.vocab_tree:
        raise OptionsError("this matcher needs a vocabulary tree file: pass --vocab-tree FILE "
                           "(cmapsfm never downloads one)")
    path = Path(opts.vocab_tree)
    if not path.is_file() or path.stat().st_size == 0:
        raise OptionsError("vocabulary tree file not found or empty", path)
    try:  # COLMAP aborts the process on a tree it cannot read; reading it here only raises
        pycolmap.VisualIndex.read(str(path))
    except (ValueError, RuntimeError) as err:
        reason = str(err).split("] ", 1)[-1].split(". ")[0]
        legacy = "legacy flann" in str(err)
        raise OptionsError("not a vocabulary tree COLMAP 4 can read"
                           + (" (a legacy flann-based tree: upgrade it with COLMAP's "
                              "vocab_tree_upgrader)" if legacy else f" ({reason})"),
                           path) from None
    return path

