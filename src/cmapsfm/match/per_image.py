"""``--variant best-per-image``: each image's features from the variant that links it best.

A single variant can win on most images and still lose the model at one hard link.
Here every candidate variant (by default the originals, the enhanced images and the
tournament's best colormap) gets its own scratch database: features of every image, and
matches between neighbours in capture order. An image's strength under a variant is its
weakest link to a neighbour (the fewer verified inliers of the two), since that is where a
sequence breaks. The base variant is the one whose weakest image is strongest. An image takes
another variant only where that one links it more than ``SWITCH_MARGIN`` times better, and the
main database gets the chosen keypoints and descriptors. Matching and mapping then run as for
any variant.

Neighbours are compared within one variant, while the final model matches an image from one
variant against its neighbour from another. That works for tone curves that keep the order of
gray levels, because SIFT's gradient orientations survive them, and less well for colormaps
that fold. ``benchmarks/per_image.py`` measures whether the mix beats every single variant.
"""

from __future__ import annotations

import logging
import statistics
from pathlib import Path

from ..core import atomic
from ..core.colmap import pycolmap
from ..core.cost import WorkerCost
from ..core.executor import Executor
from ..core.options import EnhanceOptions, FeatureOptions, ReconstructOptions
from ..core.workspace import Workspace
from .features import extract_variant_features, features_recipe, import_cameras
from .matching import match_database
from .viewgraph import capture_order, inliers_between, read_links

log = logging.getLogger(__name__)

#: An image leaves the base variant only for a candidate that links it this much better:
#: differences of a few per cent are noise, and every switch makes cross-variant links.
SWITCH_MARGIN = 1.25


def choose_per_image(ws: Workspace, names: list[str], candidates: list[str],
                     opts: ReconstructOptions, enhance_opts: EnhanceOptions,
                     executor: Executor, workers_cost: WorkerCost | None = None,
                     density: FeatureOptions | None = None) -> dict[str, str]:
    """``{image name: variant}``, decided as the module docstring says; written to
    ``ws.per_image_choice`` with every image's link strength under every candidate.

    A candidate's scratch database made from another recipe
    (:func:`cmapsfm.match.features.features_recipe`) is made again.
    """
    order = capture_order(names)
    strength: dict[str, dict[str, int]] = {}
    for candidate in candidates:
        links = _neighbour_links(ws, order, candidate, opts, enhance_opts, executor,
                                 workers_cost, density)
        strength[candidate] = {name: _weakest_neighbour_link(order, i, links)
                               for i, name in enumerate(order)}
    base, choice = decide(strength, candidates)
    atomic.write_json(ws.per_image_choice, {
        "candidates": candidates, "base": base, "choice": choice,
        "weakest_link": {c: strength[c] for c in candidates}})
    counts = {c: sum(v == c for v in choice.values()) for c in candidates}
    log.info("best-per-image: %s", ", ".join(f"{n} images from {c}" for c, n in counts.items()))
    return choice


def decide(strength: dict[str, dict[str, int]], candidates: list[str]
           ) -> tuple[str, dict[str, str]]:
    """``(base variant, {image: variant})`` from each image's weakest neighbour link under each
    candidate (``strength[candidate][image]``).

    The base is the candidate whose weakest image is strongest (then the higher median, then
    the earlier candidate). An image takes its strongest candidate instead only when that one
    beats the base by more than ``SWITCH_MARGIN`` times.
    """
    base = max(candidates, key=lambda c: (min(strength[c].values()),
                                          statistics.median(strength[c].values()),
                                          -candidates.index(c)))
    choice = {}
    for name in strength[base]:
        best = max(candidates, key=lambda c: (strength[c][name], -candidates.index(c)))
        switch = strength[best][name] > SWITCH_MARGIN * strength[base][name]
        choice[name] = best if switch else base
    return base, choice


def copy_features(database: Path, choice: dict[str, str],
                  sources: dict[str, Path]) -> None:
    """Keypoints and descriptors of each image without any, from its chosen variant's
    database (``sources``: variant -> database); descriptors first, as in extraction."""
    with pycolmap.Database.open(str(database)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()
               if not db.exists_keypoints(im.image_id)}
        for variant, source in sources.items():
            wanted = [n for n, v in choice.items() if v == variant and n in ids]
            if not wanted:
                continue
            with pycolmap.Database.open(str(source)) as src:
                source_ids = {im.name: im.image_id for im in src.read_all_images()}
                for name in wanted:
                    db.write_descriptors(ids[name], src.read_descriptors(source_ids[name]))
                    db.write_keypoints(ids[name], src.read_keypoints(source_ids[name]))


def _neighbour_links(ws: Workspace, order: list[str], candidate: str,
                     opts: ReconstructOptions, enhance_opts: EnhanceOptions,
                     executor: Executor, workers_cost,
                     density: FeatureOptions | None) -> dict[tuple[str, str], int]:
    """Verified inliers between capture-order neighbours with ``candidate``'s features."""
    paths = ws.per_image_models(candidate)
    recipe = features_recipe(ws.source, candidate, opts, enhance_opts, density)
    state = atomic.read_json(paths.state_file)
    if state.get("recipe") != recipe:
        paths.remove_database()
        atomic.write_json(paths.state_file, {"recipe": recipe})
    import_cameras(paths.database_path, ws.source, order, opts)
    extract_variant_features(paths.database_path, ws.source, candidate, opts, enhance_opts,
                             workers_cost, executor, density)
    with pycolmap.Database.open(str(paths.database_path)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
    match_database(paths.database_path, opts, executor, workers_cost,
                   pairs=[(ids[a], ids[b]) for a, b in zip(order, order[1:])])
    return read_links(paths.database_path)[1]


def _weakest_neighbour_link(order: list[str], i: int,
                            links: dict[tuple[str, str], int]) -> int:
    """The fewer inliers of image ``i``'s links to its neighbours in ``order``."""
    neighbours = [order[j] for j in (i - 1, i + 1) if 0 <= j < len(order)]
    return min(inliers_between(links, order[i], n) for n in neighbours)
