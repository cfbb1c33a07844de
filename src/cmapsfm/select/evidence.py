"""Whether a model is possible at all: the match graph of a cheap scoring, before any build.

Asked by the race when its first run of consecutive pairs links under no candidate (open
water, a clip of unrelated frames). The originals and the enhanced images are scored on the
pairs a build would start from, at the size the race scored them at, with the features it
extracted already: every pair of a set of up to :data:`ALL_PAIRS_MAX` images, else every pair
within :data:`WINDOW` places in capture order (plain COLMAP's sequential overlap). Two images
link when either variant verifies :data:`LINK` matches. A set whose largest connected part
holds fewer than :data:`MARGIN` of the minimum model size is a no before anything is built; a
closer call is left to the build's own match graph.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass
from itertools import combinations
from typing import Sequence

from ..core.graph import component_sizes
from .scorer import PairScorer

log = logging.getLogger(__name__)

#: Largest set whose every pair is scored.
ALL_PAIRS_MAX = 150
#: Past it, each image is scored with the next this many in capture order.
WINDOW = 10
#: Verified matches that link two images (COLMAP's two-view verification minimum).
LINK = 15
#: The variants scored: the build's fallback and the lever where contrast is gone.
VARIANTS = ("original", "enhanced")
#: The share of the minimum model size a linked part must reach at the scoring's size: fewer
#: features find fewer links (``benchmarks/evidence.py``: the severely murky dinoSparseRing
#: links 7 of 16 images at 512 px, where a model needs 8).
MARGIN = 0.5


@dataclass(frozen=True)
class Evidence:
    """What the scoring found: the largest connected part against what a model needs."""

    images: int
    pairs: int  # image pairs scored
    every_pair: bool
    linked_pairs: int
    largest_part: int
    needed: int
    size: int  # long side the images were scored at
    variants: tuple[str, ...]

    @property
    def enough(self) -> int:
        """The linked part that keeps a model possible at this size."""
        return math.ceil(self.needed * MARGIN)

    @property
    def possible(self) -> bool:
        return self.largest_part >= self.enough

    def sentence(self) -> str:
        """The numbers, in one line."""
        which = "" if self.every_pair else f" within {WINDOW} of each other in capture order"
        return (f"no variant links more than {self.largest_part} of {self.images} images "
                f"(a model needs {self.needed}; fewer than {self.enough} linked at {self.size} "
                f"px is a no): {self.linked_pairs} of the {self.pairs} pairs{which} verify "
                f"{LINK} matches under {' or '.join(self.variants)}")

    def to_dict(self) -> dict:
        return {**asdict(self), "variants": list(self.variants), "possible": self.possible}


def scored_pairs(names: Sequence[str]) -> list[tuple[str, str]]:
    """Every pair of up to :data:`ALL_PAIRS_MAX` names, else those within :data:`WINDOW`."""
    if len(names) <= ALL_PAIRS_MAX:
        return list(combinations(names, 2))
    return [(a, names[j]) for i, a in enumerate(names)
            for j in range(i + 1, min(i + 1 + WINDOW, len(names)))]


def weigh(scorer: PairScorer, names: Sequence[str], candidates: Sequence[str],
          needed: int) -> Evidence:
    """Score :data:`VARIANTS` (those among ``candidates``; else the first candidate) on
    :func:`scored_pairs` of ``names`` with ``scorer``, and find the largest linked part.

    Parameters
    ----------
    scorer : PairScorer
        The race's scorer (its features and scores are reused, and kept in its ledger).
    names : sequence of str
        The images in capture order.
    candidates : sequence of str
        The variants raced.
    needed : int
        Images a usable model needs.
    """
    variants = tuple(c for c in VARIANTS if c in candidates) or (candidates[0],)
    pairs = scored_pairs(names)
    scores = scorer.evaluate_many([(pair, list(variants)) for pair in pairs])
    linked = [pair for pair, s in zip(pairs, scores)
              if max(s[v].inliers for v in variants) >= LINK]
    return Evidence(images=len(names), pairs=len(pairs), every_pair=len(names) <= ALL_PAIRS_MAX,
                    linked_pairs=len(linked),
                    largest_part=max(component_sizes(list(names), linked)),
                    needed=needed, size=scorer.opts.max_size, variants=variants)


class Question:
    """A race's ``probe``: asked at most once, it weighs the set (:func:`weigh`) and answers
    whether a model is possible; :attr:`answer` keeps what was found."""

    def __init__(self, scorer: PairScorer, names: Sequence[str], candidates: Sequence[str],
                 needed: int) -> None:
        self.scorer, self.names, self.candidates, self.needed = scorer, names, candidates, needed
        self.answer: Evidence | None = None

    def __call__(self) -> bool:
        if self.answer is None:
            self.answer = weigh(self.scorer, self.names, self.candidates, self.needed)
            log.info("%s", self.answer.sentence() if not self.answer.possible else
                     f"a model is possible: {self.answer.largest_part} of "
                     f"{len(self.names)} images linked")
        return self.answer.possible

    @property
    def no(self) -> Evidence | None:
        """What was found, when it says no model is possible."""
        return self.answer if self.answer is not None and not self.answer.possible else None
