"""Whether the frames hold any depth, asked by the race on its first pairs.

A camera that only turns, or one view again and again, verifies every pair, so no "nothing
links" stop fires, and the build's own check (:mod:`cmapsfm.sfm.panorama`) comes only after
its features and every pair's matches: on a still clip those cost more than plain COLMAP's
whole run. So the race asks once, after its first run of consecutive pairs: when each of them
verifies and is a rotation (:mod:`cmapsfm.core.turning`), frames spread along the whole
capture order are scored against each other with the features at hand. A slow video's
consecutive frames can be as near a rotation as a turn; frames far apart in it are not. The
set is a no only when nearly all of those pairs are rotations too and the pairs with a
baseline join fewer than half the frames sampled.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass
from itertools import combinations
from typing import Sequence

import numpy as np

from ..core.turning import TURNING_SHARE, Turning, turning_of
from ..image.imageio import read_image
from ..image.sift import guessed_focal
from .scorer import PairScorer

log = logging.getLogger(__name__)

#: Frames sampled along the capture order, first and last among them.
SAMPLE = 10
#: The pairs with a baseline must join fewer than this share of the sampled frames for a no.
BASELINE_PART = 0.5


@dataclass(frozen=True)
class Depth:
    """What the sampled frames' pairs showed."""

    images: int
    sampled: int  # frames spread along the capture order
    pairs: int  # of their pairs, those that verify
    rotations: int
    focal: float  # the focal length the rotations imply, in the frames' own pixels
    largest: int  # sampled frames the pairs with a baseline join
    still: bool
    size: int  # long side the frames were scored at
    variant: str

    @property
    def possible(self) -> bool:
        linked = self.pairs >= self.sampled - 1
        return not (linked and self.rotations >= TURNING_SHARE * self.pairs
                    and self.largest < math.ceil(BASELINE_PART * self.sampled))

    def sentence(self) -> str:
        how = ("each pair's homography is near the identity at any focal length: the views do "
               "not move" if self.still else
               f"at a focal length of {self.focal:.0f} px each pair's homography is a rotation")
        return (f"{self.rotations} of {self.pairs} verified pairs among {self.sampled} of the "
                f"{self.images} frames, spread along the capture order and scored at "
                f"{self.size} px under {self.variant}, are the camera turning alone or not "
                f"moving ({how}): the pairs with a baseline join at most {self.largest} of "
                f"them; a panorama or a still view holds no depth to triangulate")

    def to_dict(self) -> dict:
        return {**asdict(self), "possible": self.possible}


def spread(names: Sequence[str], count: int = SAMPLE) -> list[str]:
    """Up to ``count`` of ``names`` at even steps along them, the first and last included."""
    picks = np.unique(np.linspace(0, len(names) - 1, min(count, len(names))).round())
    return [names[int(i)] for i in picks]


def _turning(names: Sequence[str], found: list[tuple[np.ndarray, tuple[int, int],
                                                     tuple[int, int]]],
             pairs: Sequence[tuple[str, str]]) -> Turning | None:
    """:func:`.turning_of` over the pairs that verified, at the scorer's focal guess."""
    kept = [(p, H, sa, sb) for p, (H, sa, sb) in zip(pairs, found) if np.isfinite(H).all()]
    if not kept:
        return None
    ka = np.array([(guessed_focal(*sa), sa[0] / 2, sa[1] / 2) for _, _, sa, _ in kept])
    kb = np.array([(guessed_focal(*sb), sb[0] / 2, sb[1] / 2) for _, _, _, sb in kept])
    return turning_of(names, [p for p, *_ in kept], np.array([H for _, H, _, _ in kept]), ka, kb)


class DepthQuestion:
    """A race's ``depth`` probe: asked once with the pairs it played first, it answers whether
    the frames may hold depth; :attr:`answer` keeps what the sampled frames showed (``None``
    when the first pairs already had a baseline, or did not all verify)."""

    def __init__(self, scorer: PairScorer, names: Sequence[str],
                 candidates: Sequence[str]) -> None:
        self.scorer, self.names = scorer, list(names)
        self.variant = "original" if "original" in candidates else candidates[0]
        self.answer: Depth | None = None

    def __call__(self, played: Sequence[tuple[str, str]]) -> bool:
        """Whether the frames may hold depth: yes at once unless every pair of ``played``
        verifies and is a rotation; else what :meth:`sampled` finds."""
        if not self.first_pairs_turn(played):
            return True
        self.answer = self.sampled()
        if self.answer is None:
            return True
        log.info("%s", self.answer.sentence() if not self.answer.possible else
                 f"the first pairs turn, but frames across the set move: "
                 f"{self.answer.pairs - self.answer.rotations} of {self.answer.pairs} sampled "
                 "pairs have a baseline")
        return self.answer.possible

    def first_pairs_turn(self, played: Sequence[tuple[str, str]]) -> bool:
        """Every pair of ``played`` verifies and is a rotation (at one focal length)."""
        played = list(played)
        turn = _turning(self.names, self.scorer.homographies(played, self.variant), played)
        return turn is not None and turn.pairs == len(played) and turn.rotations == turn.pairs

    def sampled(self) -> Depth | None:
        """Every pair of :data:`SAMPLE` frames spread along the set, under :attr:`variant`
        (``None`` when none verifies)."""
        sample = spread(self.names)
        pairs = list(combinations(sample, 2))
        found = self.scorer.homographies(pairs, self.variant)
        turn = _turning(sample, found, pairs)
        if turn is None:
            return None
        scored = max(found[0][1])  # the focal length in the frames' pixels, not the scoring's
        full = max(read_image(self.scorer.ws.input_path(sample[0])).shape[:2])
        return Depth(images=len(self.names), sampled=len(sample), pairs=turn.pairs,
                     rotations=turn.rotations, focal=round(turn.focal * full / scored, 1),
                     largest=turn.largest, still=turn.still, size=self.scorer.opts.max_size,
                     variant=self.variant)

    @property
    def no(self) -> Depth | None:
        """What was found, when it says the frames hold no depth."""
        return self.answer if self.answer is not None and not self.answer.possible else None
