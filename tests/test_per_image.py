import pytest

"""``--variant best-per-image``: the choice rule on known strengths, and the whole stage on
sample frames (each image's features are exactly its chosen variant's)."""

import json
import sqlite3

import numpy as np

from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.executor import LocalExecutor
from cmapsfm.core.options import EnhanceOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.match.per_image import SWITCH_MARGIN, choose_per_image, decide
from cmapsfm.sfm.reconstruct import build_model


def test_base_is_the_variant_whose_weakest_image_is_strongest():
    strength = {"original": {"a": 900, "b": 120, "c": 850},   # one broken link
                "pink": {"a": 600, "b": 500, "c": 650}}       # uniformly moderate
    base, choice = decide(strength, ["original", "pink"])
    assert base == "pink"
    # 'a' and 'c' are stronger under the originals, by more than the margin: they switch.
    assert choice == {"a": "original", "b": "pink", "c": "original"}


def test_small_differences_do_not_switch_and_ties_keep_the_earlier_candidate():
    strength = {"original": {"a": 1000, "b": 1000}, "enhanced": {"a": 900, "b": 1200}}
    assert 1200 < SWITCH_MARGIN * 1000  # 20% is within the margin
    assert decide(strength, ["original", "enhanced"]) == ("original",
                                                          {"a": "original", "b": "original"})
    strength["enhanced"]["b"] = 1300
    assert decide(strength, ["original", "enhanced"])[1]["b"] == "enhanced"
    same = {"original": {"a": 500, "b": 700}, "pink": {"a": 500, "b": 700}}
    assert decide(same, ["original", "pink"]) == ("original", {"a": "original", "b": "original"})
    assert decide(same, ["pink", "original"])[0] == "pink"


def _synthetic_views(root):
    """10 rendered views of pycolmap's synthetic scene (the mapper is reliable on them; on 4
    sample frames COLMAP's mapper sometimes builds no model at all)."""
    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs = 1
    options.num_cameras_per_rig = 1
    options.num_frames_per_rig = 10
    truth = pycolmap.synthesize_dataset(options)
    root.mkdir()
    pycolmap.synthesize_images(pycolmap.SyntheticImageOptions(), truth, root)
    return root


@pytest.mark.slow
def test_best_per_image_copies_each_images_chosen_features(tmp_path):
    images = _synthetic_views(tmp_path / "images")
    ws = Workspace.create(tmp_path / "ws", images)
    opts = ReconstructOptions(max_image_size=1024, repair="off")
    result = build_model(ws, "best-per-image", opts, enhance_opts=EnhanceOptions(),
                         candidates=["original", "pink"])
    choice = json.loads(ws.per_image_choice.read_text())
    assert choice["candidates"] == ["original", "pink"]
    assert set(choice["choice"]) == {p.name for p in images.iterdir()}
    # Every image's strength is its weakest link to a neighbour: real, verified counts.
    assert all(v > 100 for c in choice["weakest_link"].values() for v in c.values())
    with pycolmap.Database.open(str(ws.database_path)) as db:
        main = {im.name: db.read_keypoints(im.image_id) for im in db.read_all_images()}
    for variant in choice["candidates"]:
        with pycolmap.Database.open(str(ws.per_image_models(variant).database_path)) as db:
            own = {im.name: db.read_keypoints(im.image_id) for im in db.read_all_images()}
        for name, chosen in choice["choice"].items():
            if chosen == variant:
                np.testing.assert_array_equal(main[name], own[name])
            else:
                assert not np.array_equal(main[name], own[name])
    report = result.report
    assert sorted(n for names in report.per_image.values() for n in names) == sorted(main)
    assert "## Features per image (best-per-image)" in ws.models().report_md.read_text()


@pytest.mark.slow
def test_changed_enhancement_redoes_the_enhanced_candidates_only(tmp_path):
    """The originals' scratch database does not depend on the enhancement options; pink's
    does. A rerun with another CLAHE clip limit keeps the first and redoes the second."""
    images = _synthetic_views(tmp_path / "images")
    ws = Workspace.create(tmp_path / "ws", images)
    opts = ReconstructOptions(max_image_size=640)
    names = sorted(p.name for p in images.iterdir())
    executor = LocalExecutor()

    def choose(enhance_opts: EnhanceOptions) -> None:  # the scratch databases, no mapping
        choose_per_image(ws, names, ["original", "pink"], opts, enhance_opts, executor)

    choose(EnhanceOptions())
    dbs = {c: ws.per_image_models(c).database_path for c in ("original", "pink")}
    for path in dbs.values():  # a table COLMAP knows nothing of: gone if the file is remade
        with sqlite3.connect(path) as con:
            con.execute("CREATE TABLE marker (x INTEGER)")
        con.close()
    pink_before = _keypoints(dbs["pink"])
    choose(EnhanceOptions(clahe_clip_limit=3.0))
    executor.close()
    assert _has_marker(dbs["original"]) and not _has_marker(dbs["pink"])
    pink_after = _keypoints(dbs["pink"])
    assert any(len(pink_after[n]) != len(pink_before[n]) for n in pink_after)


def _has_marker(database) -> bool:
    con = sqlite3.connect(database)
    try:
        return con.execute("SELECT count(*) FROM sqlite_master WHERE name = 'marker'"
                           ).fetchone()[0] == 1
    finally:
        con.close()


def _keypoints(database) -> dict:
    with pycolmap.Database.open(str(database)) as db:
        return {im.name: db.read_keypoints(im.image_id) for im in db.read_all_images()}
