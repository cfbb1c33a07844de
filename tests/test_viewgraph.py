"""View-graph health: weakest links, spanning tree, components and the split diagnosis."""

import numpy as np
import pytest

from cmapsfm.colmap import pycolmap
from cmapsfm.options import EnhanceOptions, ReconstructOptions
from cmapsfm.reconstruct import build_model
from cmapsfm.viewgraph import maximum_spanning_tree, read_links, view_graph_health
from cmapsfm.workspace import Workspace

LINKS = {(0, 1): 100, (1, 2): 50, (2, 3): 10, (3, 4): 80, (0, 2): 30, (1, 3): 20}


def hand_made_database(path, links, images=6):
    """Images f0..f{images-1} (f5 matches nothing) with exactly ``links`` verified inliers."""
    with pycolmap.Database.open(str(path)) as db:
        cam = db.write_camera(pycolmap.Camera.create_from_model_name(
            1, "SIMPLE_PINHOLE", 100.0, 64, 48))
        ids = [db.write_image(pycolmap.Image(name=f"f{i}.jpg", camera_id=cam))
               for i in range(images)]
        for (a, b), count in links.items():
            g = pycolmap.TwoViewGeometry()
            g.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
            g.inlier_matches = np.stack([np.arange(count)] * 2, axis=1).astype(np.uint32)
            db.write_two_view_geometry(ids[a], ids[b], g)
    return path


def test_links_tree_and_components_have_known_values(tmp_path):
    db = hand_made_database(tmp_path / "db.db", LINKS)
    names, links = read_links(db)
    assert links[("f2.jpg", "f3.jpg")] == 10 and len(links) == len(LINKS)
    health = view_graph_health(db)
    consecutive = health["consecutive"]
    # f0-f1 100, f1-f2 50, f2-f3 10, f3-f4 80, f4-f5 0 (never matched)
    assert consecutive["links"] == 5 and consecutive["median"] == 50
    assert consecutive["p10"] == int(np.percentile([100, 50, 10, 80, 0], 10))
    assert [w["inliers"] for w in consecutive["weakest"]] == [0, 10, 50]
    assert consecutive["weakest"][1]["images"] == ["f2.jpg", "f3.jpg"]
    # Kruskal: 100, 80, 50, then 30 closes a cycle, 20 (f1-f3) joins the two halves.
    tree = health["spanning_tree"]
    assert tree["links"] == 4 and tree["weakest"][0] == {"images": ["f1.jpg", "f3.jpg"],
                                                         "inliers": 20}
    assert health["components"] == 2  # f5 alone


def test_spanning_tree_is_maximum():
    names = [f"n{i}" for i in range(5)]
    rng = np.random.default_rng(0)
    links = {(a, b): int(rng.integers(1, 1000)) for i, a in enumerate(names)
             for b in names[i + 1:]}
    edges, components = maximum_spanning_tree(names, links)
    assert components == 1 and len(edges) == 4
    total = sum(c for _, _, c in edges)
    # Brute force over all 4-edge subsets that connect the 5 nodes.
    from itertools import combinations

    best = 0
    for subset in combinations(links.items(), 4):
        seen = {names[0]}
        for _ in range(4):
            for (a, b), _c in subset:
                if (a in seen) != (b in seen):
                    seen |= {a, b}
        if len(seen) == 5:
            best = max(best, sum(c for _, c in subset))
    assert total == best


@pytest.mark.slow
def test_two_unrelated_scenes_are_reported_as_a_split(tmp_path):
    """Five views of one synthetic scene and five of another, in one folder: two models, and
    the report's first lines name the break and its 0 inliers."""
    from cmapsfm.synthetic import make_scene

    images = tmp_path / "images"
    images.mkdir()
    for prefix, seed in (("a", 1), ("b", 2)):  # other textures: nothing in common
        scene_images, _, _ = make_scene(tmp_path / prefix, width=640, height=480, views=5,
                                        seed=seed)
        for k, src in enumerate(sorted(scene_images.iterdir())):
            src.rename(images / f"{prefix}{k}{src.suffix}")
    ws = Workspace.create(tmp_path / "ws", images)
    result = build_model(ws, ws.models(), "original",
                         ReconstructOptions(max_image_size=640, jobs=2), EnhanceOptions())
    report = result.report
    assert len(report["models"]) == 2 and report["view_graph"]["components"] == 2
    assert report["weakest_consecutive_link"] == 0
    # Only pairs within a scene verify (2 x 10); COLMAP's own count would say all 45.
    assert report["verified_pairs"] == 20
    first = report["diagnosis"]
    assert first[0].startswith("The reconstruction split into 2 models")
    assert any("between a4" in line and "b0" in line and ": 0 inlier matches" in line
               for line in first)
    md = ws.models().report_md.read_text().splitlines()
    assert md[0].startswith("**Split:** The reconstruction split into 2 models")
    assert "maximum spanning tree" in ws.models().report_md.read_text()
