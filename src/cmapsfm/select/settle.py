"""A tie in inliers settled by what the model needs: the tracks each tied candidate makes.

Inliers within the race's tolerance over a few pairs do not make models within it (on a wreck,
a 1% tie settled by a fixed order cost 6.6% of the points). Triangulation keeps features that
are found again in a third view, so each tied candidate matches every pair of a short run of
consecutive frames, around the weakest link the race played, and is scored by its tracks seen
in at least three of those frames with one keypoint in each: three-view consistent. The most
such tracks wins; equal counts keep the race's order.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable, Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .tournament import Tournament


@dataclass(frozen=True)
class Settlement:
    """How a tie was settled: the frames, each tied candidate's tracks, the winner."""

    frames: list[str]
    tracks: dict[str, int]
    winner: str

    def to_dict(self) -> dict:
        return asdict(self)

    def sentence(self) -> str:
        counts = ", ".join(f"{c} {n:,}" for c, n in
                           sorted(self.tracks.items(), key=lambda kv: -kv[1]))
        return (f"settled by the tracks seen in 3 or more of {len(self.frames)} consecutive "
                f"frames, {self.frames[0]} to {self.frames[-1]}: {counts}")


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


def tie_window(names: Sequence[str], tournament: Tournament, frames: int) -> list[str]:
    """``frames`` consecutive names around the pair the tied candidates verified least on
    (their summed inliers, at full size), where a model breaks first."""
    tied = tournament.tie
    played = [r for r in tournament.rounds if not r.coarse and all(c in r.scores for c in tied)]
    index = {n: i for i, n in enumerate(names)}
    weakest = min(played, key=lambda r: sum(r.scores[c].inliers for c in tied)) \
        if played else None
    centre = index[weakest.pair[0]] if weakest else len(names) // 2
    start = min(max(0, centre - (frames - 2) // 2), max(0, len(names) - frames))
    return list(names[start:start + frames])


def settle(names: Sequence[str], tournament: Tournament, frames: int,
           tracks: Callable[[list[str], str], int]) -> Settlement | None:
    """Settle ``tournament``'s tie by the tracks each tied candidate makes on a short run.

    Parameters
    ----------
    names : the images in sequence order.
    tournament : a finished race (``tournament.tie`` in the race's order; empty: no tie).
    frames : consecutive frames the tracks are counted on (at least 3).
    tracks : ``(frames, candidate) -> tracks seen in 3 or more of them``
        (:meth:`.PairScorer.tracks`).

    Returns
    -------
    Settlement, or ``None`` without a tie or with fewer than 3 images.
    """
    if frames < 3:
        raise ValueError("a tie is settled on at least 3 frames")
    if len(tournament.tie) < 2 or len(names) < 3:
        return None
    window = tie_window(names, tournament, frames)
    counts = {c: tracks(window, c) for c in tournament.tie}
    winner = max(tournament.tie, key=lambda c: (counts[c], -tournament.tie.index(c)))
    return Settlement(frames=window, tracks=counts, winner=winner)


def crown(tournament: Tournament, winner: str) -> None:
    """Put ``winner`` first in ``tournament``'s ranking and tie (the rest keep their order)."""
    tournament.ranking.sort(key=lambda s: s.name != winner)
    tournament.tie.sort(key=lambda c: c != winner)
