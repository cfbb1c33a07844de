"""Models that split where the frames link strongly: not one rigid scene.

A survey splits at a weak link: where the camera went too fast, over sand or into murk, the
consecutive frames across the break share few verified matches, and the repairs join the
models there. Frames that link strongly but map into models that take turns along the
capture order (frames 0 and 1 in one model, 2 and 3 in another, 4 in the first again) are
not a view of one rigid scene: something that moves or bends in front of a still camera (a
fish, a diver, kelp in the swell) gives consecutive frames hundreds of verified matches that
no one camera motion explains, and the mapper starts another model wherever the last one's
geometry stops fitting. Repairs add links or lower thresholds where links are weak; here
none is, so none can join them, and other features of the same frames find the same motion.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass
from pathlib import Path

from ..match.viewgraph import capture_order, inliers_between, model_of, read_links

#: A crossing (consecutive frames in two models) is strong when it holds at least this share
#: of the median verified inliers of the consecutive pairs within one model.
STRONG = 0.5
#: The least strong crossings, as a count and as a share of the consecutive pairs whose two
#: frames are registered, for models to count as taking turns. A survey's real splits
#: cross once per break, at a weak link.
MIN_CROSSINGS = 4
CROSSING_SHARE = 0.25


@dataclass(frozen=True)
class Interleaving:
    """How the models split along the capture order."""

    sizes: list[int]  # registered images per model
    consecutive: int  # consecutive pairs with both frames registered
    strong_crossings: int  # of them, in two models though strongly linked
    crossing_inliers: float  # median verified inliers of the strong crossings
    within_inliers: float  # median verified inliers of the consecutive pairs within a model

    def takes_turns(self) -> bool:
        return (self.strong_crossings >= MIN_CROSSINGS and
                self.strong_crossings >= CROSSING_SHARE * self.consecutive)

    def sentence(self, images: int) -> str:
        return (f"the {images} frames mapped into {len(self.sizes)} models "
                f"({', '.join(map(str, self.sizes))} images) that take turns along the "
                f"capture order: {self.strong_crossings} of {self.consecutive} consecutive "
                f"pairs sit in two models though they share a median "
                f"{self.crossing_inliers:.0f} verified inliers (pairs within a model: "
                f"{self.within_inliers:.0f}), so no one camera motion explains the matches: "
                "something moving in front of the camera, not a scene it moved through")


def interleaving(database: Path, names: list[str], models: list) -> Interleaving | None:
    """How ``models`` (pycolmap reconstructions, largest first) of ``names`` split along the
    capture order, from the verified inliers in ``database``; ``None`` with fewer than two
    models or no consecutive pair within one."""
    if len(models) < 2:
        return None
    where = model_of(models)
    links = read_links(database)[1]
    order = capture_order(names)
    pairs = [(a, b) for a, b in zip(order, order[1:]) if a in where and b in where]
    within = [inliers_between(links, a, b) for a, b in pairs if where[a] == where[b]]
    if not within:
        return None
    floor = STRONG * statistics.median(within)
    crossing = [n for n in (inliers_between(links, a, b) for a, b in pairs
                            if where[a] != where[b]) if n >= floor]
    return Interleaving([m.num_reg_images() for m in models], len(pairs), len(crossing),
                        statistics.median(crossing) if crossing else 0.0,
                        statistics.median(within))


def not_one_scene(database: Path, names: list[str], models: list) -> str | None:
    """Why ``models`` cannot be one model of a rigid scene (:class:`Interleaving`), or
    ``None``."""
    found = interleaving(database, names, models)
    return found.sentence(len(names)) if found is not None and found.takes_turns() else None
