"""Models that split where the frames link strongly: not one rigid scene.

A survey splits at a weak link: where the camera went too fast, over sand or into murk, the
consecutive frames across the break share few verified matches, and the repairs join the
models there. Frames that link strongly but map into models that take turns along the
capture order (frames 0 and 1 in one model, 2 and 3 in another, 4 in the first again) are
not a view of one rigid scene: something that moves or bends in front of a still camera (a
fish, a diver, kelp in the swell) gives consecutive frames hundreds of verified matches that
no one camera motion explains, and the mapper starts another model wherever the last one's
geometry stops fitting, or leaves out frames that hold as many verified inliers to a
registered neighbour as the model's own pairs do. Repairs add links or lower thresholds where
links are weak; here none is, so none can join them, and other features of the same frames
find the same motion.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass
from pathlib import Path

from ..match.viewgraph import capture_breaks, capture_order, inliers_between, model_of, read_links

#: A turn (consecutive frames not in the same model: in two models, or one registered and the
#: other not) is strong when it holds at least this share of the median verified inliers of
#: the consecutive pairs within one model.
STRONG = 0.5
#: The least strong turns, as a count and as a share of the consecutive pairs with a
#: registered frame, for the models to count as taking turns. A survey's real split turns
#: once per break, at a weak link; a run of frames left out turns twice, at its two ends.
MIN_TURNS = 4
TURN_SHARE = 0.25


@dataclass(frozen=True)
class Interleaving:
    """How the models split along the capture order."""

    sizes: list[int]  # registered images per model
    left_out: int  # frames no model registers
    consecutive: int  # consecutive pairs with at least one frame registered
    strong_turns: int  # of them, not in one model though strongly linked
    turn_inliers: float  # median verified inliers of the strong turns
    within_inliers: float  # median verified inliers of the consecutive pairs within a model

    def takes_turns(self) -> bool:
        return (self.strong_turns >= MIN_TURNS and
                self.strong_turns >= TURN_SHARE * self.consecutive)

    def sentence(self, images: int) -> str:
        models = (f"{len(self.sizes)} model{'s' if len(self.sizes) > 1 else ''} "
                  f"({', '.join(map(str, self.sizes))} images)")
        if self.left_out:
            models += f" and {self.left_out} left out"
        return (f"the {images} frames mapped into {models} that take turns along the capture "
                f"order: {self.strong_turns} of {self.consecutive} consecutive pairs are not "
                f"in one model though they share a median {self.turn_inliers:.0f} verified "
                f"inliers (pairs within a model: {self.within_inliers:.0f}), so no one camera "
                "motion explains the matches: something moving in front of the camera, not a "
                "scene it moved through")


def interleaving_of(order: list[str], where: dict[str, int], sizes: list[int],
                    links: dict[tuple[str, str], int]) -> Interleaving | None:
    """How the frames in capture ``order`` split into models (``where``: frame to model index,
    registered frames only; ``sizes``: registered images per model), from the verified
    ``links`` (:func:`read_links`); ``None`` when no consecutive pair lies within a model."""
    pairs = [(a, b) for a, b in zip(order, order[1:]) if a in where or b in where]
    within = [inliers_between(links, a, b) for a, b in pairs if where.get(a) == where.get(b)]
    if not within:
        return None
    floor = STRONG * statistics.median(within)
    turns = [n for n in (inliers_between(links, a, b) for a, b in pairs
                         if where.get(a) != where.get(b)) if n >= floor]
    return Interleaving(sizes, len(order) - len(where), len(pairs), len(turns),
                        statistics.median(turns) if turns else 0.0, statistics.median(within))


def interleaving(database: Path, names: list[str], models: list) -> Interleaving | None:
    """:func:`interleaving_of` ``models`` (pycolmap reconstructions, largest first) of
    ``names``, with the verified inliers in ``database``; ``None`` without a model."""
    if not models:
        return None
    return interleaving_of(capture_order(names), model_of(models),
                           [m.num_reg_images() for m in models], read_links(database)[1])


def not_one_scene(database: Path, names: list[str], models: list) -> str | None:
    """Why ``models`` cannot be one model of a rigid scene (:class:`Interleaving`), or
    ``None``. The database is read only where the capture order changes model (or leaves
    one) often enough to take turns: a whole survey in one model costs nothing here."""
    order, where = capture_order(names), model_of(models)
    if len(capture_breaks(order, where)) < MIN_TURNS:
        return None
    found = interleaving_of(order, where, [m.num_reg_images() for m in models],
                            read_links(database)[1])
    return found.sentence(len(names)) if found is not None and found.takes_turns() else None
