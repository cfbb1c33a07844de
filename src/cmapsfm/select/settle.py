"""A tie in inliers put to what the model needs: the tracks each tied candidate makes.

Inliers within the race's tolerance over a few pairs do not make models within it (on a wreck,
a 1% tie settled by a fixed order cost 6.6% of the points). Triangulation keeps features found
again in a third view, so each tied candidate matches every pair of the runs of consecutive
frames the race played at full size (their features are at hand) and is counted by its tracks
seen in three or more frames of a run, one keypoint in each: three-view consistent. The fixed
order's pick (the originals, the enhanced images, the colormap that changes the fewest gray
levels) keeps the tie unless another candidate's tracks beat its own by more than a margin
(``--tie-margin``): on a few short runs, a few percent is noise (``benchmarks/ties.py``).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Callable, Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .tournament import Tournament


@dataclass(frozen=True)
class Settlement:
    """How a tie was put to the tracks: the runs of frames, each tied candidate's tracks over
    them, the fixed order's pick and the winner."""

    runs: list[list[str]]
    tracks: dict[str, int]
    fixed: str
    winner: str
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)

    def sentence(self) -> str:
        counts = ", ".join(f"{c} {n:,}" for c, n in
                           sorted(self.tracks.items(), key=lambda kv: -kv[1]))
        frames = sum(len(r) for r in self.runs)
        how = f"{self.winner} ahead of {self.fixed}, the fixed order's pick, by more than the " \
            "margin" if self.winner != self.fixed else \
            f"none ahead of {self.fixed}, the fixed order's pick, by more than the margin"
        return (f"tracks seen in 3 or more frames of {len(self.runs)} run(s) of consecutive "
                f"frames ({frames} frames): {counts}; {how}")


def consistent_tracks(keypoints: Sequence[int],
                      matches: dict[tuple[int, int], np.ndarray]) -> int:
    """Tracks in at least three images with exactly one keypoint in each.

    Parameters
    ----------
    keypoints : sequence of int
        Keypoints per image.
    matches : dict
        ``(i, j) -> (M, 2)`` integer array of keypoint indices matched between images ``i``
        and ``j`` (indices into ``keypoints``).

    Returns
    -------
    int
        The connected components of the match graph that span three or more images and hold
        no two keypoints of one image (such a track is a contradiction, not a point).
    """
    offsets = np.concatenate([[0], np.cumsum(keypoints)]).astype(np.int64)
    rows, cols = [], []
    for (i, j), m in matches.items():
        m = np.asarray(m, np.int64).reshape(-1, 2)
        if len(m) and (m[:, 0].max() >= keypoints[i] or m[:, 1].max() >= keypoints[j]):
            raise ValueError(f"a match of images {i} and {j} names a keypoint they lack")
        rows.append(m[:, 0] + offsets[i])
        cols.append(m[:, 1] + offsets[j])
    if not rows or not sum(len(r) for r in rows):
        return 0
    r, c = np.concatenate(rows), np.concatenate(cols)
    nodes = int(offsets[-1])
    graph = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(nodes, nodes))
    _, labels = connected_components(graph, directed=False)
    matched = np.unique(np.concatenate([r, c]))
    image = np.searchsorted(offsets, matched, side="right") - 1
    label = labels[matched]
    size = np.bincount(label)
    views = np.bincount(np.unique(np.stack([label, image], axis=1), axis=0)[:, 0])
    kept = (size >= 3) & (size == views)
    return int(kept.sum())


def played_runs(names: Sequence[str], tournament: Tournament, longest: int = 6
                ) -> list[list[str]]:
    """The runs of consecutive frames the race played at full size with every tied candidate
    (at least 3 frames, cut into pieces of at most ``longest``), in sequence order."""
    index = {n: i for i, n in enumerate(names)}
    pairs = sorted({index[r.pair[0]] for r in tournament.rounds if not r.coarse
                    and all(c in r.scores for c in tournament.tie)
                    and index[r.pair[1]] == index[r.pair[0]] + 1})
    runs: list[list[int]] = []
    for i in pairs:
        if runs and runs[-1][-1] == i and len(runs[-1]) < longest:
            runs[-1].append(i + 1)
        else:
            runs.append([i, i + 1])
    return [[names[i] for i in run] for run in runs if len(run) >= 3]


def settle(names: Sequence[str], tournament: Tournament, margin: float,
           tracks: Callable[[list[str], str], int]) -> Settlement | None:
    """Put ``tournament``'s tie to the tracks of each tied candidate on the race's runs.

    Parameters
    ----------
    names : the images in sequence order.
    tournament : a finished race; ``tournament.tie`` in the fixed order (empty: no tie).
    margin : another candidate takes the tie from the fixed order's pick only when its
        tracks' log-ratio to that pick's exceeds it.
    tracks : ``(frames, candidate) -> tracks seen in 3 or more of them``
        (:meth:`.PairScorer.tracks`).

    Returns
    -------
    Settlement, or ``None`` without a tie or without a run of 3 frames the race played.
    """
    runs = played_runs(names, tournament) if len(tournament.tie) >= 2 else []
    if not runs:
        return None
    start = time.perf_counter()
    counts = {c: sum(tracks(run, c) for run in runs) for c in tournament.tie}
    fixed = tournament.tie[0]
    best = max(tournament.tie, key=lambda c: (counts[c], -tournament.tie.index(c)))
    ahead = math.log1p(counts[best]) - math.log1p(counts[fixed]) > margin
    return Settlement(runs=runs, tracks=counts, fixed=fixed, winner=best if ahead else fixed,
                      seconds=round(time.perf_counter() - start, 3))


def crown(tournament: Tournament, winner: str) -> None:
    """Put ``winner`` first in ``tournament``'s ranking and tie (the rest keep their order)."""
    tournament.ranking.sort(key=lambda s: s.name != winner)
    tournament.tie.sort(key=lambda c: c != winner)
