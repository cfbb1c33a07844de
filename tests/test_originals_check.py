"""``--variant auto`` never ends below the originals: when the chosen variant's model is not
whole, the originals are built with the same options too, and the better is kept."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cmapsfm.core import atomic
from cmapsfm.core.options import EnhanceOptions, PipelineOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.colormaps import tone_curve
from cmapsfm.image.imageio import read_image, write_image
from cmapsfm.pipeline import reconstruct
from cmapsfm.sfm.measurements import beats_originals
from cmapsfm.testing import make_scene

#: Enhancement that leaves these frames as they are: the stretch is pinned by a black and a
#: white pixel, and CLAHE with a clip this low redistributes everything into a flat histogram.
AS_THEY_ARE = EnhanceOptions(clahe_clip_limit=0.01)


def darkened(root, first: int, low: int, span: int, pinned: bool):
    """10 views of the ray-cast scene in ``root/frames``; from view ``first`` on, each squeezed
    into gray ``low..low+span``. ``pinned``: a black and a white pixel in every view, so the
    enhancement's stretch leaves it as it is."""
    views, _, _ = make_scene(root / "scene", views=10)
    frames = root / "frames"
    frames.mkdir()
    for i, path in enumerate(sorted(views.iterdir())):
        img = read_image(path).astype(np.float32)
        if i >= first:
            img = low + (img - img.min()) / (img.max() - img.min()) * span
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        if pinned:
            img[:2, :2], img[:2, 2:4] = 0, 255
        write_image(frames / path.name, img)
    return frames


def chosen(ws: Workspace, *ranking: str) -> None:
    """Record ``ranking`` (best first) as select-colormap's verdict."""
    ws.selection_dir.mkdir(parents=True)
    atomic.write_text(ws.selection_file("ranking.json"), json.dumps(
        {"winner": ranking[0], "ranking": [{"name": n, "score": len(ranking) - 1 - k}
                                           for k, n in enumerate(ranking)]}))


@pytest.fixture(scope="module")
def half_dark(tmp_path_factory):
    """10 views of the ray-cast scene; the last 5 dark (gray 10..40), where the 'ocean'
    colormap's tone curve keeps 3 gray levels and the originals keep 30."""
    assert len(set(tone_curve("ocean")[10:41])) <= 3
    return darkened(tmp_path_factory.mktemp("guard"), 5, 10, 30, pinned=True)


@pytest.mark.slow
def test_auto_keeps_the_originals_where_the_variant_splits(half_dark, tmp_path):
    ws = Workspace.create(tmp_path / "ws", half_dark)
    chosen(ws, "ocean", "original")
    opts = ReconstructOptions(max_image_size=640, repair="off")
    result = reconstruct(ws, PipelineOptions(reconstruct=opts, enhance=AS_THEY_ARE))
    assert result.variant == "original" and result.report.registered_images == 10
    assert result.report.checked.startswith("Features from 'ocean' gave ")
    assert "the originals, built to check, gave 10/10 images in 1 model(s)" in result.report.checked
    assert "kept the originals" in result.report.checked
    checked = json.loads(ws.checked_models("ocean").report_json.read_text())
    assert checked["registered_images"] < 10 or len(checked["models"]) > 1
    assert "**Checked:** Features from 'ocean'" in ws.models().report_md.read_text()
    # The measurement now decides:
    again = reconstruct(ws, PipelineOptions(reconstruct=opts, enhance=AS_THEY_ARE))
    assert again.variant == "original" and "mapping" not in again.report.stages
    assert again.report.registered_images == 10


@pytest.mark.slow
def test_auto_builds_the_originals_where_the_variant_gives_no_model(tmp_path):
    """8 of 10 views dark (gray 8..20), where 'ocean' maps every level to 1: its features make
    no model of the minimum size at all; the originals' 13 levels make one of every image."""
    frames = darkened(tmp_path, 2, 8, 12, pinned=True)
    assert len(set(tone_curve("ocean")[8:21])) == 1
    ws = Workspace.create(tmp_path / "ws", frames)
    chosen(ws, "ocean", "original")
    result = reconstruct(ws, PipelineOptions(
        reconstruct=ReconstructOptions(max_image_size=640, repair="off"), enhance=AS_THEY_ARE))
    assert result.variant == "original" and result.report.registered_images == 10
    assert result.report.checked.startswith("Features from 'ocean' gave no usable model")
    assert "kept the originals" in result.report.checked
    assert ws.checked_models("ocean").database_path.exists()  # kept for a look, not lost


@pytest.mark.slow
def test_auto_builds_the_runner_up_where_the_chosen_originals_give_no_model(tmp_path):
    """The tournament chose the originals, whose 8 dark views (gray 8..20) give COLMAP's fixed
    threshold nothing to work with; the enhanced images, stretched, make a model of all 10."""
    from cmapsfm.core.options import FeatureOptions

    frames = darkened(tmp_path, 2, 8, 12, pinned=False)
    ws = Workspace.create(tmp_path / "ws", frames)
    chosen(ws, "original", "enhanced")
    result = reconstruct(ws, PipelineOptions(
        reconstruct=ReconstructOptions(max_image_size=640, repair="off"),
        features=FeatureOptions(min_features=0)))
    assert result.variant == "enhanced" and result.report.registered_images == 10
    assert result.report.checked.startswith("Features from 'original' gave no usable model")
    assert "kept 'enhanced'" in result.report.checked
    assert ws.checked_models("original").database_path.exists()


@pytest.mark.slow
def test_auto_tries_the_originals_before_mapping_repairs_on_the_variant(half_dark, tmp_path):
    """With ``--repair auto`` the first repairs (merge, bridge, global) are tried on the
    variant before the originals are built: the originals' whole model makes the later repairs
    needless."""
    ws = Workspace.create(tmp_path / "ws", half_dark)
    chosen(ws, "ocean", "original")
    result = reconstruct(ws, PipelineOptions(
        reconstruct=ReconstructOptions(max_image_size=640, repair="auto"), enhance=AS_THEY_ARE))
    assert result.variant == "original" and result.report.whole
    checked = json.loads(ws.checked_models("ocean").report_json.read_text())
    assert [a["method"] for a in checked["repair"]] == ["merge", "bridge", "global"]
    assert checked["repairs_waiting"] == ["window", "loops", "pooled", "relaxed", "restart"]
    assert "(repairs not tried: window, loops, pooled, relaxed, restart)" in \
        result.report.checked
    assert "Not tried yet: window, loops, pooled, relaxed, restart." in \
        ws.checked_models("ocean").report_md.read_text()
    # Without the measurement that now decides, a rerun goes through the check again: each
    # build resumes where it is (the originals in place, 'ocean' in checked/), none maps again.
    ws.measurements_path.unlink()
    again = reconstruct(ws, PipelineOptions(
        reconstruct=ReconstructOptions(max_image_size=640, repair="auto"), enhance=AS_THEY_ARE))
    assert again.variant == "original" and again.report.whole
    assert "mapping" not in again.report.stages
    assert "mapping" not in json.loads(
        ws.checked_models("ocean").report_json.read_text())["stages"]
    assert again.report.checked == result.report.checked


@pytest.mark.slow
def test_auto_spends_the_mapping_repairs_on_both_when_neither_joins(tmp_path):
    """Two unrelated scenes in one folder split whatever the features: after merge fails on
    both, every repair is tried on both (continuing their models, never mapping again first),
    and the better is kept."""
    from cmapsfm.core.options import FeatureOptions
    from cmapsfm.testing import two_unrelated_scenes

    ws = Workspace.create(tmp_path / "ws", two_unrelated_scenes(tmp_path))
    chosen(ws, "enhanced", "original")
    result = reconstruct(ws, PipelineOptions(
        reconstruct=ReconstructOptions(max_image_size=640, repair="auto"),
        features=FeatureOptions(min_features=0)))
    other = "original" if result.variant == "enhanced" else "enhanced"
    theirs = json.loads(ws.checked_models(other).report_json.read_text())
    for report in (result.report.to_dict(), theirs):
        assert len(report["models"]) == 2
        assert [a["method"] for a in report["repair"]] == [
            "merge", "bridge", "global", "window", "loops", "pooled", "relaxed", "restart"]
        assert report["repairs_waiting"] == []
        assert "mapping" not in report["stages"] and "repair" in report["stages"]
    assert "repairs not tried" not in result.report.checked
    assert f"kept {'the originals' if result.variant == 'original' else repr('enhanced')}" \
        in result.report.checked
    counts = {result.variant: result.report.to_dict(), other: theirs}
    mine, orig = ((counts[v]["registered_images"], counts[v]["points3D"])
                  for v in ("enhanced", "original"))
    assert (result.variant == "enhanced") == beats_originals(mine, orig, 0.05)


@pytest.mark.slow
def test_a_build_without_a_usable_model_is_not_mapped_again(tmp_path, caplog):
    """'ocean' on 7 dark views (gray 8..20, one level) links only the 3 others, and every
    pair was tried: no mapping can make a 5-image model, so none runs. A call that adds the
    mapping repairs, and one with nothing new to try, fail with the same verdict, without
    mapping either."""
    from cmapsfm.core.errors import TooFewMatchesError
    from cmapsfm.sfm.reconstruct import build_model

    frames = darkened(tmp_path, 3, 8, 12, pinned=True)
    ws = Workspace.create(tmp_path / "ws", frames)
    opts = ReconstructOptions(max_image_size=640, repair="auto")

    def build(defer: bool) -> tuple[str, str]:
        caplog.clear()
        with caplog.at_level("INFO"), pytest.raises(TooFewMatchesError) as failed:
            build_model(ws, "ocean", opts, enhance_opts=AS_THEY_ARE,
                        defer_later_repairs=defer)
        return str(failed.value), caplog.text

    first, log = build(defer=True)
    assert "(ocean): matching: done" in log and "mapping: started" not in log
    assert "not mapped, since the match graph's largest connected part has 3 of 10" in first
    second, log = build(defer=False)
    assert "mapping: started" not in log and second == first
    third, log = build(defer=False)
    assert "mapping: started" not in log and third == second


def _unrelated_frames(folder, count=10):
    """``count`` frames, each its own blurred noise: chance matches only."""
    import cv2

    folder.mkdir()
    rng = np.random.default_rng(5)
    for k in range(count):
        noise = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 2)
        grey = cv2.normalize(noise, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        write_image(folder / f"f{k:02d}.png", np.dstack([grey] * 3))
    return folder


def test_frames_that_share_nothing_are_a_no_before_any_build(tmp_path):
    """Ten frames of unrelated texture: the race's first pairs link under no candidate,
    every pair of the originals and the enhanced images is weighed and none links, so the
    selection records a no that run and reconstruct raise, in numbers, with nothing built and
    no enhanced image written."""
    from cmapsfm.core.errors import TooFewMatchesError
    from cmapsfm.core.options import SelectOptions
    from cmapsfm.pipeline import run

    ws = Workspace.create(tmp_path / "ws", _unrelated_frames(tmp_path / "images"))
    opts = PipelineOptions(select=SelectOptions(candidates="original,enhanced,bone",
                                                max_size=320, min_pairs=4, max_rounds=9),
                           reconstruct=ReconstructOptions(max_image_size=320))
    for stage in (run, reconstruct):  # reconstruct then gives the same no, still unbuilt
        with pytest.raises(TooFewMatchesError, match="No model is possible: no variant links "
                           r"more than 1 of 10 images \(a model needs 5; fewer than 3 linked "
                           r"at 320 px is a no\): 0 of the 45 pairs"):
            stage(ws, opts)
        assert not ws.database_path.exists() and ws.checked_variants() == []
        assert not ws.enhanced_dir.exists() or not any(ws.enhanced_dir.iterdir())
    selection = atomic.read_json(ws.selection_file("ranking.json"))
    assert selection["no_evidence"] and selection["evidence"]["possible"] is False
    rounds = json.loads(ws.selection_file("rounds.json").read_text())[0]["rounds"]
    assert len(rounds) < 4  # stopped before --min-pairs


@pytest.mark.slow
def test_a_winner_without_evidence_that_makes_no_model_is_not_checked_by_a_second_build(
        tmp_path):
    """When the race measured every candidate and found no pair that links (the weighing
    found a model possible, the pairs it played did not), the winner's build that makes no
    model is the answer: the runner-up is not built to say so again."""
    from cmapsfm.core.errors import TooFewMatchesError
    from cmapsfm.sfm.stage import reconstruct as build

    ws = Workspace.create(tmp_path / "ws", _unrelated_frames(tmp_path / "images"))
    with pytest.raises(TooFewMatchesError, match="not built to check") as failed:
        build(ws, ReconstructOptions(max_image_size=320), winner="original",
              runner_up="enhanced", evidence=False)
    assert "too few matches" in str(failed.value) and "built to check, gave" not in \
        str(failed.value)
    assert ws.database_path.exists() and ws.checked_variants() == []
