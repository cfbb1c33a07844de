"""View-graph health: where a reconstruction is likely to break, from the verified matches.

Sums of inlier matches are dominated by easy pairs, while a model breaks at its weakest link.
Two views of the links, both from the database's verified two-view geometries:

- ``consecutive``: the inliers between each image and the next in capture (natural name) order,
  for video and diver transects; a missing pair counts as 0.
- ``spanning_tree``: the maximum spanning tree of the match graph (inliers as weights), for any
  data: its weakest edge is the strongest link that must hold for the images to be one model.

``components`` counts the graph's connected pieces (an isolated image is a piece).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.colmap import pycolmap
from ..core.graph import Forest, parts
from ..image.imageio import sequence_order

#: How many of the weakest links a report names.
NAMED_LINKS = 3


def capture_order(names: list[str]) -> list[str]:
    """Capture order: natural name order, as select-colormap uses without an order file."""
    return sequence_order(names)


def model_of(models: list) -> dict[str, int]:
    """``{image name: index of the first (largest) model registering it}``."""
    where: dict[str, int] = {}
    for k, rec in enumerate(models):
        for im in rec.images.values():
            if im.has_pose:
                where.setdefault(im.name, k)
    return where


def capture_breaks(order: list[str], where: dict[str, int]) -> list[tuple[str, str]]:
    """Consecutive images (in ``order``) that are not in the same model."""
    return [(a, b) for a, b in zip(order, order[1:]) if where.get(a) != where.get(b)]


def inliers_between(links: dict[tuple[str, str], int], a: str, b: str) -> int:
    return links.get((a, b) if a < b else (b, a), 0)


def read_links(database: Path) -> tuple[list[str], dict[tuple[str, str], int]]:
    """Image names and ``{(name_a, name_b): inliers}`` (a < b) of every verified pair."""
    with pycolmap.Database.open(str(database)) as db:
        names = {im.image_id: im.name for im in db.read_all_images()}
        pair_ids, counts = db.read_two_view_geometry_num_inliers()
    links = {}
    for pair_id, count in zip(pair_ids, counts):
        a, b = pycolmap.pair_id_to_image_pair(pair_id)
        if a in names and b in names and count > 0:
            links[tuple(sorted((names[a], names[b])))] = int(count)
    return list(names.values()), links


def maximum_spanning_tree(names: list[str], links: dict[tuple[str, str], int]
                          ) -> tuple[list[tuple[str, str, int]], int]:
    """Kruskal on descending inliers: the tree's (or forest's) edges and its component count."""
    forest = Forest(names)
    edges = [(a, b, count) for (a, b), count in sorted(links.items(),
                                                       key=lambda kv: (-kv[1], kv[0]))
             if forest.join(a, b)]
    return edges, len(names) - len(edges)


def part_of(names: list[str], links: dict[tuple[str, str], int], image: str) -> set[str]:
    """The images of the match graph's connected part that holds ``image``."""
    return next(set(part) for part in parts(names, links) if image in part)


def _summary(edges: list[tuple[str, str, int]]) -> dict:
    if not edges:
        return {"links": 0, "median": 0, "p10": 0, "weakest": []}
    counts = np.array([c for _, _, c in edges])
    weakest = sorted(edges, key=lambda e: (e[2], e[0], e[1]))[:NAMED_LINKS]
    return {"links": len(edges), "median": int(np.median(counts)),
            "p10": int(np.percentile(counts, 10)),
            "weakest": [{"images": [a, b], "inliers": c} for a, b, c in weakest]}


def view_graph_health(database: Path) -> dict:
    """Consecutive links, the maximum spanning tree and the components (see the module doc)."""
    return link_health(*read_links(database))


def link_health(names: list[str], links: dict[tuple[str, str], int]) -> dict:
    """:func:`view_graph_health` from links already read (:func:`read_links`)."""
    order = capture_order(names)
    consecutive = [(a, b, inliers_between(links, a, b)) for a, b in zip(order, order[1:])]
    tree, components = maximum_spanning_tree(names, links)
    return {"consecutive": _summary(consecutive), "spanning_tree": _summary(tree),
            "components": components}


def describe_breaks(names: list[str], links: dict[tuple[str, str], int], health: dict,
                    models: list) -> list[str]:
    """Plain lines for the top of a report when the result is split or incomplete: the
    models' sizes, the unregistered images, each break in capture order with the inliers
    across it, the weakest link of the match graph. ``names, links`` as :func:`read_links`
    gives them, ``health`` from :func:`link_health`, ``models`` largest first."""
    where = model_of(models)
    order = capture_order(names)
    missing = [n for n in order if n not in where]
    if len(models) <= 1 and not missing:
        return []
    lines = []
    if len(models) > 1:
        sizes = ", ".join(str(sum(1 for v in where.values() if v == k))
                          for k in range(len(models)))
        lines.append(f"The reconstruction split into {len(models)} models ({sizes} images).")
    if missing:
        shown = ", ".join(missing[:5]) + (f" and {len(missing) - 5} more"
                                          if len(missing) > 5 else "")
        lines.append(f"{len(missing)} image(s) not registered: {shown}.")
    breaks = capture_breaks(order, where)

    def side(n: str) -> str:
        return f"model {where[n]}" if n in where else "unregistered"

    for a, b in breaks[:NAMED_LINKS]:
        lines.append(f"Break in capture order between {a} ({side(a)}) and {b} ({side(b)}): "
                     f"{inliers_between(links, a, b)} inlier matches between them.")
    if len(breaks) > NAMED_LINKS:
        lines.append(f"... and {len(breaks) - NAMED_LINKS} more breaks in capture order.")
    weakest = health["spanning_tree"]["weakest"]
    if weakest:
        w = weakest[0]
        lines.append(f"Weakest link of the match graph: {w['images'][0]} - {w['images'][1]} "
                     f"({w['inliers']} inliers; median link "
                     f"{health['spanning_tree']['median']}).")
    if health["components"] > 1:
        lines.append(f"The match graph itself has {health['components']} unconnected parts: "
                     "no matcher setting alone can join them.")
    return lines
