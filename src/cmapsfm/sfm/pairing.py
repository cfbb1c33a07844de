"""Which image pairs to match: ``--matcher auto`` picks by the data, the others as named.

``auto``: a vocabulary tree if the user gives one; all pairs for a set of up to
``--exhaustive-max-images``; GPS neighbours when the images carry GPS. Otherwise the images are
matched in capture order (natural name order) with their ``--sequential-overlap`` neighbours,
their quadratic neighbours (+1, +2, +4, ...) and the pairs across the ends of the sequence (a
diver circling a wreck ends where the dive began). If most consecutive images verify, the
order is taken as the capture order: transitive pairs (``a - b - c`` verified, ``a - c`` never
tried) are matched until none is left (all the rest at once where they are most of it), and an
image with no verified pair is matched against all. If they do not, the names do not follow
the views and the rest of the pairs are matched: exhaustive, with the sequential pairs already
done.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from ..core.colmap import pycolmap
from ..core.cost import WorkerCost
from ..core.executor import Executor
from ..core.options import ReconstructOptions
from .matching import match_database, tried_pairs
from .viewgraph import capture_order, read_links

#: Consecutive pairs (in name order) that must verify for ``auto`` to take the names as the
#: capture order.
ORDERED_FRACTION = 0.8
#: Rounds of transitive pairs ``auto`` matches at most (COLMAP's transitive matcher: 3).
TRANSITIVE_ROUNDS = 3
#: Share of the untried pairs that, found transitive in one round, has ``auto`` match all the
#: rest at once: a set whose views nearly all overlap (a pool, a turntable) ends exhaustive
#: anyway, and one pass over all pairs cuts fewer, fuller batches than rounds of transitive ones
#: (50 pool frames: 533 CPU s for all 1,225 pairs at once, 659 s in four rounds).
DENSE_FRACTION = 0.5
#: Most transitive pairs per image and round (the strongest paths first).
TRANSITIVE_PER_IMAGE = 20


@dataclass
class Pairing:
    """How the pairs were chosen, in words for the report."""

    matcher: str
    why: str


def sequence_pairs(order: list[str], overlap: int, quadratic: bool = True,
                   ends: bool = False) -> list[tuple[str, str]]:
    """Pairs of ``order`` (names in capture order) within ``overlap`` of each other, sorted.

    ``quadratic`` adds each image's neighbours at +1, +2, +4, ... +2**(overlap-1) (COLMAP's
    quadratic overlap); ``ends`` adds the pairs within ``overlap`` across the sequence's ends,
    as if it were a loop. Each pair is ``(a, b)`` with ``a < b``, once.
    """
    if overlap < 1:
        raise ValueError(f"overlap must be >= 1, got {overlap}")
    n = len(order)
    steps = set(range(1, overlap + 1)) | ({2 ** k for k in range(overlap)} if quadratic else set())
    index_pairs = {(i, i + s) for i in range(n) for s in steps if i + s < n}
    if ends:
        index_pairs |= {(i, i + s - n) for i in range(n) for s in range(1, overlap + 1)
                        if i + s >= n}
    return sorted({tuple(sorted((order[i], order[j]))) for i, j in index_pairs if i != j})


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
                workers_cost: WorkerCost | None = None) -> Pairing:
    """Match the pairs ``opts.matcher`` selects (``auto``: see the module docstring)."""
    with pycolmap.Database.open(str(database)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        has_gps = db.num_pose_priors() > 0
    n = len(ids)

    def match(matcher: str) -> None:  # the pairs pycolmap's generator for matcher selects
        match_database(database, replace(opts, matcher=matcher), executor, workers_cost)

    def match_listed(pairs: list[tuple[str, str]]) -> None:
        match_database(database, opts, executor, workers_cost,
                       pairs=[(ids[a], ids[b]) for a, b in pairs])

    if opts.matcher == "sequential" and not opts.loop_detection:  # natural order, not COLMAP's
        match_listed(sequence_pairs(capture_order(list(ids)), opts.sequential_overlap))
        return Pairing("sequential", "as asked")
    if opts.matcher != "auto":
        match(opts.matcher)
        return Pairing(opts.matcher, "as asked")

    if opts.vocab_tree:
        match("vocabtree")
        return Pairing("vocabtree", "a vocabulary tree was given")
    if n <= opts.exhaustive_max_images:
        match("exhaustive")
        return Pairing("exhaustive", f"{n} images, at most {opts.exhaustive_max_images}")
    if has_gps:
        match("spatial")
        return Pairing("spatial", f"{n} images with GPS")
    order = capture_order(list(ids))
    match_listed(sequence_pairs(order, opts.sequential_overlap, ends=True))
    links = read_links(database)[1]
    fraction = ordered_fraction(order, links)
    if fraction < ORDERED_FRACTION:
        match("exhaustive")
        return Pairing("exhaustive", f"{n} images; only {fraction:.0%} of consecutive names "
                       "verify, so the names are not the capture order")
    added = 0
    for _ in range(TRANSITIVE_ROUNDS):
        tried = tried_pairs(database)
        new = [p for p in transitive_pairs(links, order, TRANSITIVE_PER_IMAGE)
               if tuple(sorted((ids[p[0]], ids[p[1]]))) not in tried]
        if not new:
            break
        untried = n * (n - 1) // 2 - len(tried)
        if len(new) >= DENSE_FRACTION * untried:  # the views nearly all overlap: all at once
            match("exhaustive")
            return Pairing("exhaustive", f"{n} images; {fraction:.0%} of consecutive names "
                           f"verify, and {len(new)} of the {untried} pairs not yet tried are "
                           "transitive: the views overlap nearly all")
        match_listed(new)
        added += len(new)
        links = read_links(database)[1]
    alone = [name for name in order if not any(name in pair for pair in links)]
    if alone:
        match_listed([tuple(sorted((a, b))) for a in alone for b in order if a != b])
    return Pairing("sequential", f"{n} images; {fraction:.0%} of consecutive names verify: "
                   f"overlap {opts.sequential_overlap}, quadratic and across the ends, "
                   f"{added} transitive pair(s)"
                   + (f", {len(alone)} image(s) without a verified pair matched against all"
                      if alone else ""))
