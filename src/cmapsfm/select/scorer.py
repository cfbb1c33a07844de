"""Scoring candidates on image pairs for the tournament, through an executor, with caches.

Features are pycolmap's SIFT on the variant's gray image at the tournament's size (see
:class:`cmapsfm.image.extract.VariantFeatures`), matches follow COLMAP's matcher and inliers
COLMAP's two-view verification: the same tools the reconstruction uses. Scores of finished
pairs are kept in the workspace's ledger, so an interrupted selection resumes without redoing
them.
"""

from __future__ import annotations

import itertools
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ..core.errors import InputError
from ..core.executor import Executor, LocalExecutor
from ..core.options import EnhanceOptions, FeatureOptions, SelectOptions
from ..core.workspace import Workspace
from ..image.enhance import pixel_signature
from ..image.extract import VariantFeatures
from ..image.sift import Features, match, verified_geometry, verified_inliers, verified_matches
from .settle import consistent_tracks
from .tournament import PairScore

#: Memory the feature cache may use before it forgets the least recently used feature sets.
FEATURE_CACHE_BYTES = 1 << 30


@dataclass
class Timing:
    """Seconds spent per step, summed over the workers that ran them."""

    prepare: float = 0.0
    extract: float = 0.0
    match: float = 0.0
    verify: float = 0.0
    extractions: int = 0
    pairs_scored: int = 0
    pairs_reused: int = 0

    def to_dict(self) -> dict:
        return {k: round(v, 3) if isinstance(v, float) else v for k, v in vars(self).items()}

    def plus(self, other: "Timing") -> "Timing":
        """Both timings summed (a race's coarse and full-size scorers)."""
        return Timing(**{k: v + getattr(other, k) for k, v in vars(self).items()})


class PairScorer:
    """Scores candidates on image pairs through an executor, with caches; a context manager.

    ``evaluate(pair, candidates)`` is the callback :func:`run_tournament` needs. Work goes out
    in two waves: features of every (image, candidate) not yet known, then the pairs' matches
    and inliers. Workers get image paths (and features), never pixels; the features they return
    are kept here (least recently used forgotten past ``FEATURE_CACHE_BYTES``).
    """

    def __init__(self, ws: Workspace, opts: SelectOptions, enhance_opts: EnhanceOptions,
                 executor: Executor | None = None,
                 density: FeatureOptions | None = None) -> None:
        self.ws = ws
        self.opts = opts
        self.timing = Timing()
        self._features: OrderedDict[tuple[str, str], Features] = OrderedDict()
        self._feature_bytes = 0
        self._sizes: dict[str, tuple[int, int]] = {}
        self._stamps: dict[str, str] = {}
        density = density or FeatureOptions()
        self._extract = VariantFeatures(ws.source, enhance_opts, opts.max_size,
                                        opts.max_features, opts.first_octave, density,
                                        downscale_first=True)
        self._signature = (f"select:{opts.max_size},{opts.max_features},{opts.first_octave},"
                           f"{pixel_signature(enhance_opts)},{_density_signature(density)}")
        self._ledger = ws.ledger("select")
        done = self._ledger.load()
        self._scores: dict[str, PairScore] = {
            key: PairScore(rec["matches"], rec["inliers"])
            for key, rec in done.items() if "tracks" not in rec}
        self._tracks: dict[str, int] = {key: rec["tracks"] for key, rec in done.items()
                                        if "tracks" in rec}
        self._own = executor is None
        self._pool = executor or LocalExecutor()

    def __enter__(self) -> "PairScorer":
        return self

    def __exit__(self, *exc) -> None:
        if self._own:
            self._pool.close()

    def evaluate(self, pair: tuple[str, str], candidates: list[str]) -> dict[str, PairScore]:
        return self.evaluate_many([(pair, candidates)])[0]

    def evaluate_many(self, requests: list[tuple[tuple[str, str], list[str]]]
                      ) -> list[dict[str, PairScore]]:
        """Scores of each ``(pair, candidates)`` request, all computed in the same waves."""
        out: list[dict[str, PairScore]] = [{} for _ in requests]
        todo: dict[str, tuple[int, str, tuple[str, str]]] = {}
        for i, (pair, candidates) in enumerate(requests):
            for c in candidates:
                key = self._key(pair, c)
                if key in self._scores:
                    out[i][c] = self._scores[key]
                    self.timing.pairs_reused += 1
                else:
                    todo.setdefault(key, (i, c, pair))
        features = self._features_of([(n, c) for _, c, pair in todo.values() for n in pair])
        keys = list(todo)
        items = [(features[(pair[0], c)], features[(pair[1], c)], self._sizes[pair[0]],
                  self._sizes[pair[1]]) for _, c, pair in todo.values()]
        records = []
        for outcome in self._pool.map(_score_pair, items):
            score, (match_s, verify_s) = outcome.get()
            key = keys[outcome.index]
            self.timing.match += match_s
            self.timing.verify += verify_s
            self.timing.pairs_scored += 1
            self._scores[key] = score
            records.append({"key": key, "matches": score.matches, "inliers": score.inliers})
        self._ledger.append(records)
        for key, (i, c, _) in todo.items():
            out[i][c] = self._scores[key]
        for i, (pair, candidates) in enumerate(requests):  # a request repeated within the call
            for c in candidates:
                out[i].setdefault(c, self._scores[self._key(pair, c)])
        return out

    def tracks(self, frames: list[str], candidate: str) -> int:
        """Tracks seen in 3 or more of ``frames`` under ``candidate``, from the verified
        matches of every pair of them (:func:`.settle.consistent_tracks`), computed on the
        executor; kept in the ledger like the pairs' scores."""
        key = f"{self._signature}|tracks|" + "|".join(
            f"{n}:{self._stamp(n)}" for n in frames) + f"|{candidate}"
        if key not in self._tracks:
            pairs = list(itertools.combinations(range(len(frames)), 2))
            features = self._features_of([(n, candidate) for n in frames])
            feats = [features[(n, candidate)] for n in frames]
            items = [(feats[i], feats[j], self._sizes[frames[i]], self._sizes[frames[j]])
                     for i, j in pairs]
            found: dict[tuple[int, int], np.ndarray] = {}
            for outcome in self._pool.map(_verify_pair, items):
                found[pairs[outcome.index]] = outcome.get()
            self._tracks[key] = consistent_tracks([len(f) for f in feats], found)
            self._ledger.append([{"key": key, "tracks": self._tracks[key]}])
        return self._tracks[key]

    def homographies(self, pairs: list[tuple[str, str]], candidate: str
                     ) -> list[tuple[np.ndarray, tuple[int, int], tuple[int, int]]]:
        """Each pair's homography under ``candidate`` (NaNs where it does not verify), with
        the two images' sizes ``(width, height)`` at this scorer's size; on the executor."""
        features = self._features_of([(n, candidate) for pair in pairs for n in pair])
        items = [(features[(a, candidate)], features[(b, candidate)], self._sizes[a],
                  self._sizes[b]) for a, b in pairs]
        found: list[np.ndarray] = [np.full((3, 3), np.nan)] * len(pairs)
        for outcome in self._pool.map(_homography, items):
            found[outcome.index] = outcome.get()
        return [(H, self._sizes[a], self._sizes[b]) for H, (a, b) in zip(found, pairs)]

    def _features_of(self, wanted: list[tuple[str, str]]) -> dict[tuple[str, str], Features]:
        """The features of each ``(image, candidate)``, extracting on the executor those not
        cached (held here until returned, whatever the cache forgets meanwhile)."""
        wanted = list(dict.fromkeys(wanted))
        needed = [key for key in wanted if key not in self._features]
        out = {key: self._features[key] for key in wanted if key in self._features}
        for outcome in self._pool.map(self._extract, needed):
            extracted = outcome.get()
            name_c = needed[outcome.index]
            out[name_c] = extracted.features
            self._sizes[name_c[0]] = extracted.size
            self.timing.prepare += extracted.prepare_seconds
            self.timing.extract += extracted.extract_seconds
            self.timing.extractions += 1
        for key in needed:
            self._remember(key, out[key])
        return out

    def _key(self, pair: tuple[str, str], candidate: str) -> str:
        a, b = (self._stamp(n) for n in pair)
        return f"{self._signature}|{pair[0]}:{a}|{pair[1]}:{b}|{candidate}"

    def _stamp(self, name: str) -> str:
        """Source file size and mtime: part of the resume key."""
        if name not in self._stamps:
            path = self.ws.input_path(name)
            try:
                st = path.stat()
            except OSError as err:
                raise InputError(f"cannot read: {err.strerror}", path) from None
            self._stamps[name] = f"{st.st_size}-{st.st_mtime_ns}"
        return self._stamps[name]

    def _remember(self, key: tuple[str, str], feats: Features) -> None:
        if key in self._features:
            self._features.move_to_end(key)
            return
        self._features[key] = feats
        self._feature_bytes += feats.keypoints.nbytes + feats.descriptors.nbytes
        while self._feature_bytes > FEATURE_CACHE_BYTES and len(self._features) > 1:
            _, old = self._features.popitem(last=False)
            self._feature_bytes -= old.keypoints.nbytes + old.descriptors.nbytes


def _score_pair(item) -> tuple[PairScore, tuple[float, float]]:
    """Worker side: matches and verified inliers of two feature sets; (match s, verify s)."""

    feats_a, feats_b, size_a, size_b = item
    t0 = time.perf_counter()
    matches = match(feats_a, feats_b)
    t1 = time.perf_counter()
    inliers = verified_inliers(feats_a, feats_b, matches, size_a, size_b)
    return PairScore(int(len(matches)), int(inliers)), (t1 - t0, time.perf_counter() - t1)


def _verify_pair(item) -> np.ndarray:
    """Worker side: the verified matches of two feature sets."""
    feats_a, feats_b, size_a, size_b = item
    return verified_matches(feats_a, feats_b, match(feats_a, feats_b), size_a, size_b)


def _homography(item) -> np.ndarray:
    """Worker side: the homography COLMAP's verification fitted to two feature sets."""
    feats_a, feats_b, size_a, size_b = item
    return verified_geometry(feats_a, feats_b, match(feats_a, feats_b), size_a, size_b)[1]


def _density_signature(density: FeatureOptions) -> str:
    d = density
    return f"density:{d.min_features},{d.peak_threshold},{d.min_peak_threshold},{d.dsp}," \
           f"{d.affine_shape}"
