"""Pair selection, matching and two-view geometric verification, by pycolmap into the database.

COLMAP's matchers skip pairs already in the database, so a rerun after an interruption only
matches what is missing.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

from .colmap import pycolmap
from .errors import InputError, OptionsError
from .options import ReconstructOptions

log = logging.getLogger(__name__)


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


def match_database(database: Path, opts: ReconstructOptions, threads: int) -> MatchingResult:
    """Match the pairs ``opts.matcher`` selects and verify them geometrically."""
    start = time.perf_counter()
    matching, verification = matching_options(opts, threads)
    common = dict(matching_options=matching, verification_options=verification,
                  device=pycolmap.Device.cpu)
    if opts.matcher == "exhaustive":
        pycolmap.match_exhaustive(database, **common)
    elif opts.matcher == "sequential":
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = opts.sequential_overlap
        pairing.num_threads = threads
        if opts.loop_detection:
            pairing.loop_detection = True
            pairing.vocab_tree_path = _vocab_tree(opts)
        pycolmap.match_sequential(database, pairing_options=pairing, **common)
    elif opts.matcher == "spatial":
        with pycolmap.Database.open(str(database)) as db:  # import_images reads EXIF GPS
            located = db.num_pose_priors()
        if located == 0:
            raise InputError("spatial matching needs GPS positions in the images' EXIF, and "
                             "none has any; use --matcher exhaustive or sequential", database)
        pairing = pycolmap.SpatialPairingOptions()
        pairing.max_distance = opts.spatial_max_distance
        pairing.num_threads = threads
        pycolmap.match_spatial(database, pairing_options=pairing, **common)
    elif opts.matcher == "vocabtree":
        pairing = pycolmap.VocabTreePairingOptions()
        pairing.vocab_tree_path = _vocab_tree(opts)
        pairing.num_threads = threads
        pycolmap.match_vocabtree(database, pairing_options=pairing, **common)
    else:  # pragma: no cover - the options dataclass only allows the four
        raise OptionsError(f"unknown matcher {opts.matcher!r}")
    matched, verified, inliers = pair_counts(database)
    return MatchingResult(pairs_matched=matched, pairs_verified=verified,
                          inlier_matches=inliers, seconds=time.perf_counter() - start)


def pair_counts(database: Path) -> tuple[int, int, int]:
    """(pairs with at least one match, pairs with verified inliers, inlier matches in all).

    Not pycolmap's ``num_matched_image_pairs``/``num_verified_image_pairs``: they count every
    pair that was tried, empty ones included (all 45 pairs of two unrelated 5-image scenes).
    """
    import sqlite3

    con = sqlite3.connect(f"file:{database}?mode=ro", uri=True)
    try:
        matched = con.execute("SELECT COUNT(*) FROM matches WHERE rows > 0").fetchone()[0]
        verified, inliers = con.execute(
            "SELECT COUNT(*), COALESCE(SUM(rows), 0) FROM two_view_geometries WHERE rows > 0"
        ).fetchone()
    finally:
        con.close()
    return int(matched), int(verified), int(inliers)


def _vocab_tree(opts: ReconstructOptions) -> Path:
    """The user's vocabulary tree file. COLMAP would download one (and abort offline) without."""
    if not opts.vocab_tree:
        raise OptionsError("this matcher needs a vocabulary tree file: pass --vocab-tree FILE "
                           "(cmapsfm never downloads one)")
    path = Path(opts.vocab_tree)
    if not path.is_file() or path.stat().st_size == 0:
        raise OptionsError("vocabulary tree file not found or empty", path)
    return path

