"""Which image pairs to match: ``--matcher auto`` picks by the data, the others as named.

``auto``: all pairs for a set of up to ``--exhaustive-max-images``; GPS neighbours when the
images carry GPS. Otherwise the images are matched in capture order (natural name order): each
with its neighbours at +1, +2 and +4, then at +8, +16, ... (up to COLMAP's quadratic overlap,
+2**(``--sequential-overlap`` - 1)) from each image whose pair at twice its last step is
expected to verify with :data:`REACH_INLIERS` (its inliers' own decay so far), so the pairs
follow how far frames still see each other rather than a fixed window; the whole
``--sequential-overlap`` window across each weak link (consecutive images that verify with under
:data:`WEAK_FRACTION` of the median, where a model breaks), and the pairs across the ends of the
sequence (a diver circling a wreck ends where the dive began). If most consecutive images
verify, the order is taken as the capture order, and loop closures are added by retrieval: every
``--loop-period``-th image, and each image near a weak link, with its ``--retrieval-images``
most similar images further along than the window, by a vocabulary tree built from the set's own
descriptors (or ``--vocab-tree``). Pairs then grow linearly with the images. If they do not
verify, the names do not follow the views: a set of up to :data:`UNORDERED_EXHAUSTIVE_MAX`
images is matched exhaustively, a larger one by retrieval alone with :data:`UNORDERED_RETRIEVAL`
images each. An image left without a verified pair is matched against all the others in a set of
up to :data:`ALONE_ALL_MAX` images.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ..core.colmap import pycolmap
from ..core.cost import WorkerCost
from ..core.executor import Executor
from ..core.options import ReconstructOptions
from .matching import match_database, tried_pairs, user_vocab_tree
from .retrieval import similar_pairs
from .viewgraph import capture_order, read_links

#: Consecutive pairs (in name order) that must verify for ``auto`` to take the names as the
#: capture order.
ORDERED_FRACTION = 0.8
#: Largest set whose names do not follow the views that ``auto`` matches exhaustively.
UNORDERED_EXHAUSTIVE_MAX = 150
#: Similar images each image is matched with in a larger such set (COLMAP's vocabulary-tree
#: matcher retrieves 100 for its largest sets).
UNORDERED_RETRIEVAL = 30
#: Largest set in which an image without a verified pair is matched against all the others;
#: past it, such images keep the pairs retrieval gave them (matching each against all would
#: make a hopeless set's pairs grow as its images squared).
ALONE_ALL_MAX = 200
#: Steps every image of an ordered set is matched at before the pairs follow the verified ones.
BASE_STEPS = (1, 2, 4)
#: Inliers a frame's pair at 2s is expected to verify with for the frame to be matched at 2s:
#: its inliers at s times their ratio to those at s/2 (each frame's own decay). At 220 frames
#: of subvo_full the median fell 583, 237, 68, 19 from +8 to +64, and not one +64 pair reached
#: 30 (85 pairs matched for nothing, 10% of the matching time, when a +32 pair's 30 sufficed).
REACH_INLIERS = 30
#: Consecutive images that verify with fewer than this fraction of the sequence's median
#: consecutive inliers (or not at all) are a weak link: the whole window across it is matched.
WEAK_FRACTION = 0.25


@dataclass
class Pairing:
    """How the pairs were chosen, in words for the report."""

    matcher: str
    why: str


def sequence_pairs(order: list[str], overlap: int, quadratic: bool = True
                   ) -> list[tuple[str, str]]:
    """Pairs of ``order`` (names in capture order) within ``overlap`` of each other, sorted
    (``--matcher sequential``).

    ``quadratic`` adds each image's neighbours at +1, +2, +4, ... +2**(overlap-1) (COLMAP's
    quadratic overlap). Each pair is ``(a, b)`` with ``a < b``, once.
    """
    if overlap < 1:
        raise ValueError(f"overlap must be >= 1, got {overlap}")
    steps = set(range(1, overlap + 1)) | ({2 ** k for k in range(overlap)} if quadratic else set())
    return step_pairs(order, sorted(steps))


def _pair(a: str, b: str) -> tuple[str, str]:
    return (a, b) if a < b else (b, a)


def step_pairs(order: list[str], steps: list[int] | tuple[int, ...], *, ends: bool = False,
               start: list[int] | None = None) -> list[tuple[str, str]]:
    """Pairs ``(order[i], order[i + s])`` for each step ``s`` and each ``i`` of ``start``
    (default: every image), sorted; ``ends`` adds the pairs that wrap past the last image."""
    n = len(order)
    starts = range(n) if start is None else start
    found = set()
    for s in steps:
        for i in starts:
            if i + s < n:
                found.add(_pair(order[i], order[i + s]))
            elif ends and 0 <= i + s - n < i:
                found.add(_pair(order[i], order[i + s - n]))
    return sorted(found)


def base_steps(overlap: int) -> list[int]:
    """:data:`BASE_STEPS` up to the quadratic overlap's farthest, +2**(overlap - 1)."""
    return [s for s in BASE_STEPS if s <= 2 ** (overlap - 1)]


def weak_links(order: list[str], links: dict[tuple[str, str], int]) -> list[int]:
    """Indices ``i`` where ``order[i]`` and ``order[i + 1]`` verify with fewer than
    :data:`WEAK_FRACTION` of the median consecutive inliers, or not at all."""
    counts = [links.get(_pair(a, b), 0) for a, b in zip(order, order[1:])]
    if not counts:
        return []
    floor = WEAK_FRACTION * float(np.median(counts))
    return [i for i, count in enumerate(counts) if count < floor]


def window_pairs(order: list[str], cuts: list[int], overlap: int) -> list[tuple[str, str]]:
    """Every pair at most ``overlap`` apart across each cut (between ``order[i]`` and
    ``order[i + 1]`` for ``i`` in ``cuts``), sorted."""
    n = len(order)
    return sorted({_pair(order[a], order[b]) for c in cuts
                   for a in range(max(0, c - overlap + 1), c + 1)
                   for b in range(c + 1, min(n, a + overlap + 1))})


def loop_queries(order: list[str], weak: list[int], period: int, overlap: int) -> list[str]:
    """The images that look for loop closures: every ``period``-th, and every image within
    ``overlap // 2`` of a weak link (what joins the frames past a gap in a survey is the mass
    of weak loop closures across it), in capture order."""
    reach = max(1, overlap // 2)
    near = {i for c in weak for i in range(c + 1 - reach, c + 1 + reach)}
    return [name for i, name in enumerate(order) if i % period == 0 or i in near]


def reaching_starts(order: list[str], links: dict[tuple[str, str], int], step: int) -> list[int]:
    """Indices ``i`` whose pair with ``order[i + 2 * step]`` is expected to verify with
    :data:`REACH_INLIERS`: the inliers at ``step`` times their ratio to those at ``step // 2``
    (the inliers at ``step`` alone for step 1)."""
    def expected(i: int) -> float:
        at = links.get(_pair(order[i], order[i + step]), 0)
        if step == 1:
            return at
        half = links.get(_pair(order[i], order[i + step // 2]), 0)
        return at * at / half if half else 0.0

    return [i for i in range(len(order) - step) if expected(i) >= REACH_INLIERS]


def transitive_pairs(links: dict[tuple[str, str], int], where: list[str],
                     most: int) -> list[tuple[str, str]]:
    """Pairs ``(n, c)`` for each image ``n`` of ``where`` with a verified path ``n - b - c`` but
    no link of its own, strongest path first (its weaker link), at most ``most`` per image.

    ``links``: ``{(a, b): inliers}`` of the verified pairs, ``a < b``.
    """
    neighbours: dict[str, dict[str, int]] = {}
    for (a, b), count in links.items():
        neighbours.setdefault(a, {})[b] = count
        neighbours.setdefault(b, {})[a] = count
    out: set[tuple[str, str]] = set()
    for n in where:
        paths: dict[str, int] = {}
        for b, first in neighbours.get(n, {}).items():
            for c, second in neighbours.get(b, {}).items():
                if c != n and c not in neighbours.get(n, {}):
                    paths[c] = max(paths.get(c, 0), min(first, second))
        for c in sorted(paths, key=lambda c: (-paths[c], c))[:most]:
            out.add(tuple(sorted((n, c))))
    return sorted(out)


def ordered_fraction(order: list[str], links: dict[tuple[str, str], int]) -> float:
    """The fraction of consecutive images in ``order`` whose pair verified."""
    consecutive = [tuple(sorted(p)) for p in zip(order, order[1:])]
    return sum(p in links for p in consecutive) / len(consecutive) if consecutive else 1.0


def match_pairs(database: Path, opts: ReconstructOptions, executor: Executor | None = None,
                workers_cost: WorkerCost | None = None, *, tree: Path | None = None
                ) -> Pairing:
    """Match the pairs ``opts.matcher`` selects (``auto``: see the module docstring).

    ``tree``: where a vocabulary tree built from the set's descriptors is written (retrieval
    needs one; ``--vocab-tree`` is used instead when given).
    """
    with pycolmap.Database.open(str(database)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        has_gps = db.num_pose_priors() > 0
    n = len(ids)

    def match(matcher: str) -> None:  # the pairs pycolmap's generator for matcher selects
        match_database(database, replace(opts, matcher=matcher), executor, workers_cost)

    def match_ids(pairs: list[tuple[int, int]]) -> int:
        tried = tried_pairs(database)
        todo = [p for p in pairs if p not in tried]
        match_database(database, opts, executor, workers_cost, pairs=todo)
        return len(todo)

    def match_listed(pairs: list[tuple[str, str]]) -> int:
        return match_ids([tuple(sorted((ids[a], ids[b]))) for a, b in pairs])

    def similar(per_image: int, queries: list[str] | None = None) -> list[tuple[int, int]]:
        if tree is None and not opts.vocab_tree:
            raise ValueError("retrieval needs a tree path or --vocab-tree")
        found = similar_pairs(database, min(per_image, n - 1),
                              tree=user_vocab_tree(opts) if opts.vocab_tree else tree,
                              user_tree=bool(opts.vocab_tree), queries=queries, seed=opts.seed)
        return found.pairs

    if opts.matcher == "sequential" and not opts.loop_detection:  # natural order, not COLMAP's
        match_listed(sequence_pairs(capture_order(list(ids)), opts.sequential_overlap))
        return Pairing("sequential", "as asked")
    if opts.matcher != "auto":
        match(opts.matcher)
        return Pairing(opts.matcher, "as asked")

    if n <= opts.exhaustive_max_images:
        match("exhaustive")
        return Pairing("exhaustive", f"{n} images, at most {opts.exhaustive_max_images}")
    if has_gps:
        match("spatial")
        return Pairing("spatial", f"{n} images with GPS")
    order = capture_order(list(ids))
    match_listed(step_pairs(order, base_steps(opts.sequential_overlap), ends=True))
    fraction = ordered_fraction(order, read_links(database)[1])
    source = "--vocab-tree" if opts.vocab_tree else "a vocabulary tree of the set's own " \
        "descriptors"
    if fraction < ORDERED_FRACTION:
        why = f"{n} images; only {fraction:.0%} of consecutive names verify, so the names " \
            "are not the capture order"
        if n <= UNORDERED_EXHAUSTIVE_MAX:
            match("exhaustive")
            return Pairing("exhaustive", why)
        added = match_ids(similar(UNORDERED_RETRIEVAL))
        return Pairing("retrieval", f"{why}: each image with its {UNORDERED_RETRIEVAL} most "
                       f"similar by {source} ({added} pairs)")
    reach = _follow_the_verified(order, opts.sequential_overlap, match_listed,
                                 lambda: read_links(database)[1])
    weak = weak_links(order, read_links(database)[1])
    match_listed(window_pairs(order, weak, opts.sequential_overlap))
    loops = match_ids(_loop_closures(order, ids, weak, opts, similar)) \
        if opts.retrieval_images else 0
    alone = _match_the_alone(order, read_links(database)[1], match_listed)
    return Pairing("sequential", f"{n} images; {fraction:.0%} of consecutive names verify: "
                   f"+{', +'.join(map(str, base_steps(opts.sequential_overlap)))} and across "
                   f"the ends, then doubling while frames verify (to +{reach}), the whole "
                   f"window of {opts.sequential_overlap} across {len(weak)} weak link(s), "
                   + (f"{loops} loop-closure pair(s) from the {opts.retrieval_images} most "
                      f"similar by {source} of every {opts.loop_period}th image and those "
                      "near a weak link"
                      if opts.retrieval_images else "no loop closures (--retrieval-images 0)")
                   + (f", {len(alone)} image(s) without a verified pair"
                      + (" matched against all" if n <= ALONE_ALL_MAX else "")
                      if alone else ""))


def _match_the_alone(order: list[str], links: dict[tuple[str, str], int],
                     match_listed: Callable[[list[tuple[str, str]]], int]) -> list[str]:
    """The images without a verified pair, each matched against all the others in a set of
    up to :data:`ALONE_ALL_MAX` images."""
    alone = [name for name in order if not any(name in pair for pair in links)]
    if alone and len(order) <= ALONE_ALL_MAX:
        match_listed([_pair(a, b) for a in alone for b in order if a != b])
    return alone


def _loop_closures(order: list[str], ids: dict[str, int], weak: list[int],
                   opts: ReconstructOptions,
                   similar: Callable[[int, list[str]], list[tuple[int, int]]]
                   ) -> list[tuple[int, int]]:
    """The retrieved pairs of :func:`loop_queries`' images that lie further apart in capture
    order than ``--sequential-overlap`` (nearer ones are the sequence's to match)."""
    position = {ids[name]: i for i, name in enumerate(order)}
    return [(a, b) for a, b in similar(opts.retrieval_images,
                                       loop_queries(order, weak, opts.loop_period,
                                                    opts.sequential_overlap))
            if abs(position[a] - position[b]) > opts.sequential_overlap]


def _follow_the_verified(order: list[str], overlap: int,
                         match_listed: Callable[[list[tuple[str, str]]], int],
                         links: Callable[[], dict[tuple[str, str], int]]) -> int:
    """Match each image at twice a step where its pair at that step verified, from the last
    of :func:`base_steps` up to +2**(overlap - 1); the largest step matched."""
    step, most = base_steps(overlap)[-1], 2 ** (overlap - 1)
    while 2 * step <= most and 2 * step < len(order):
        starts = reaching_starts(order, links(), step)
        if not starts:
            break
        step *= 2
        match_listed(step_pairs(order, [step], start=starts))
    return step
