"""Which image pairs to match: ``--matcher auto`` picks by the data, the others as named.

``auto``: all pairs for a set of up to ``--exhaustive-max-images``; GPS neighbours when the
images carry GPS. Otherwise the images are matched in capture order (natural name order) with
their ``--sequential-overlap`` neighbours, their quadratic neighbours (+1, +2, +4, ...) and the
pairs across the ends of the sequence (a diver circling a wreck ends where the dive began). If
most consecutive images verify, the order is taken as the capture order, and loop closures are
added by retrieval: each image with its ``--retrieval-images`` most similar images, by a
vocabulary tree built from the set's own descriptors (or ``--vocab-tree``). Pairs then grow
linearly with the images. If they do not verify, the names do not follow the views: a set of
up to :data:`UNORDERED_EXHAUSTIVE_MAX` images is matched exhaustively, a larger one by
retrieval alone with :data:`UNORDERED_RETRIEVAL` images each. An image left without a verified
pair is matched against all the others in a set of up to :data:`ALONE_ALL_MAX` images.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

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

    def similar(per_image: int) -> list[tuple[int, int]]:
        if tree is None and not opts.vocab_tree:
            raise ValueError("retrieval needs a tree path or --vocab-tree")
        found = similar_pairs(database, min(per_image, n - 1),
                              tree=user_vocab_tree(opts) if opts.vocab_tree else tree,
                              user_tree=bool(opts.vocab_tree), seed=opts.seed)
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
    match_listed(sequence_pairs(order, opts.sequential_overlap, ends=True))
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
    loops = match_ids(similar(opts.retrieval_images)) if opts.retrieval_images else 0
    links = read_links(database)[1]
    alone = [name for name in order if not any(name in pair for pair in links)]
    if alone and n <= ALONE_ALL_MAX:
        match_listed([tuple(sorted((a, b))) for a in alone for b in order if a != b])
    return Pairing("sequential", f"{n} images; {fraction:.0%} of consecutive names verify: "
                   f"overlap {opts.sequential_overlap}, quadratic and across the ends, "
                   + (f"{loops} loop-closure pair(s) from each image's "
                      f"{opts.retrieval_images} most similar by {source}"
                      if opts.retrieval_images else "no loop closures (--retrieval-images 0)")
                   + (f", {len(alone)} image(s) without a verified pair"
                      + (" matched against all" if n <= ALONE_ALL_MAX else "")
                      if alone else ""))
