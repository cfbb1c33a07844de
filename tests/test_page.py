"""The HTML report: its pictures' geometry on hand-made scenes, and the page of a real sample
run opened in headless Chromium (every section, every picture decoded, nothing failed)."""

import base64
import re
import shutil

import cv2
import numpy as np
import pytest
from conftest import SAMPLES, headless_chromium

from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.errors import WorkspaceError
from cmapsfm.core.executor import LocalExecutor
from cmapsfm.core.options import (
    DenseOptions,
    FeatureOptions,
    ReconstructOptions,
    ReportOptions,
    SelectOptions,
)
from cmapsfm.core.ply import vertex_count
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import read_image
from cmapsfm.match.matching import verified_points
from cmapsfm.model.frame import frame_of
from cmapsfm.page import charts, image_panels, report_page
from cmapsfm.page.html import table
from cmapsfm.pipeline import PipelineOptions, run
from cmapsfm.select.selection import select_colormap


def test_a_survey_over_a_floor_is_seen_from_above():
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-10, 10, 500), rng.uniform(-3, 3, 500), rng.normal(0, 0.05, 500)]
    centres = np.c_[np.linspace(-8, 8, 12), np.zeros(12), np.full(12, 4.0)]  # a line above
    ups = np.tile([1.0, 0.0, 0.3], (12, 1))  # looking down and ahead: image up is forwards
    frame = frame_of(floor, centres, ups)
    assert frame.up @ [0, 0, 1] > 0.99  # the floor's normal, towards the cameras
    assert abs(frame.right @ [1, 0, 0]) > 0.99  # the floor's long side across the view
    assert np.allclose(np.cross(frame.right, frame.forward), frame.up)


def test_a_facade_photographed_walking_past_it_stands_upright():
    rng = np.random.default_rng(2)
    wall = np.c_[rng.uniform(0, 20, 600), rng.normal(0, 0.05, 600), rng.uniform(0, 8, 600)]
    roof = np.c_[rng.uniform(0, 20, 100), rng.uniform(0, 2, 100), rng.uniform(8, 9, 100)]
    centres = np.c_[np.linspace(1, 19, 11), np.full(11, -10.0), np.full(11, 1.6)]
    ups = np.tile([0.0, 0.05, 1.0], (11, 1))  # held upright, tilted up a little
    frame = frame_of(np.vstack([wall, roof]), centres, ups)
    assert frame.up @ [0, 0, 1] > 0.99  # roofs up, ground down: not the wall's normal
    assert abs(frame.right @ [1, 0, 0]) > 0.99
    assert np.allclose(np.cross(frame.right, frame.forward), frame.up)


def test_a_ring_of_cameras_sets_up_even_around_a_tall_object():
    rng = np.random.default_rng(1)
    pole = np.c_[rng.normal(0, 0.1, 300), rng.normal(0, 0.1, 300), rng.uniform(0, 5, 300)]
    angles = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    centres = np.c_[3 * np.cos(angles), 3 * np.sin(angles), np.full(16, 2.5)]
    frame = frame_of(pole, centres, np.tile([0.0, 0.0, 1.0], (16, 1)))
    assert frame.up @ [0, 0, 1] > 0.99  # the ring's normal, not the pole's thin side


def test_bad_geometry_is_refused_early():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        frame_of(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="3 images need 2 links"):
        charts.link_bars(["a", "b", "c"], [5], {}, [])
    with pytest.raises(ValueError, match="depth map"):
        image_panels.depth_picture(np.zeros((4, 4, 3)))


def test_text_on_the_page_is_escaped():
    html = table(("name", "value"), [("<img src=x onerror=alert(1)>", 1234567)])
    assert "<img" not in html and "&lt;img" in html and "1,234,567" in html


def test_a_murky_frame_gains_keypoints_on_the_enhanced_tile():
    murky = (read_image(sorted(SAMPLES.glob("*.jpg"))[0]).astype(np.float32) * 0.12 + 100)
    tiles = image_panels.variant_tiles(murky.astype(np.uint8), "bone")
    assert [name for name, _ in tiles] == ["original", "enhanced", "bone"]
    counts = dict(zip(["original", "enhanced", "bone"],
                      [image_panels.keypoint_count(rgb) for _, rgb in tiles]))
    strip = image_panels.labelled_strip(tiles, list(counts.values()), "bone", width=300)
    assert strip.shape[1] == 900 and strip.dtype == np.uint8
    assert counts["enhanced"] > 2 * counts["original"]


def test_depth_pictures_keep_holes_black_and_near_warm():
    depth = np.tile(np.linspace(1, 10, 100, dtype=np.float32), (50, 1))
    depth[:, :10] = 0
    rgb = image_panels.depth_picture(depth, width=100)
    assert rgb[:, :9].max() == 0
    near, far = rgb[25, 15].astype(int), rgb[25, 95].astype(int)
    assert near[0] > near[2] and far[2] > far[0]  # red near, blue far


def test_a_workspace_with_nothing_run_has_no_page(tmp_path):
    images = tmp_path / "images"
    shutil.copytree(SAMPLES, images)
    with pytest.raises(WorkspaceError, match="nothing to report yet"):
        report_page(Workspace.create(tmp_path / "ws", images))


def test_after_a_selection_alone_the_page_shows_what_it_chose(sample_images, tmp_path):
    ws = Workspace.create(tmp_path / "ws", sample_images)
    select_colormap(ws, SelectOptions(max_size=400, candidates="original,enhanced,bone"),
                    feature_opts=FeatureOptions(min_features=0), executor=LocalExecutor(1))
    page = report_page(ws, ReportOptions(samples=2))
    assert page.sections == ["enhancement", "selection", "cost"]
    html = ws.report_html.read_text()
    assert html.count('alt="frame_') == 2
    assert "% of " in html and "rounds played" in html
    # Counted on a pool's workers (as in a run), the tiles and their counts are the same.
    with LocalExecutor(2) as pool:
        report_page(ws, ReportOptions(samples=2), executor=pool)
    assert _section(ws.report_html.read_text(), "enhancement") == _section(html, "enhancement")


def _section(html: str, anchor: str) -> str:
    found = re.search(rf'<section id="{anchor}">.*?</section>', html, re.S)
    assert found, anchor
    return found.group(0)


# -- the sample run, in a real browser ----------------------------------------------------------
@pytest.fixture(scope="module")
def sample_run(tmp_path_factory):
    """``run`` with dense on 6 of the sample frames (smaller sizes keep it under a minute)."""
    root = tmp_path_factory.mktemp("page")
    images = root / "images"
    images.mkdir()
    for src in sorted(SAMPLES.glob("*.jpg"))[:6]:
        shutil.copy2(src, images / src.name)
    ws = Workspace.create(root / "ws", images)
    opts = PipelineOptions(select=SelectOptions(max_size=640,
                                                candidates="original,enhanced,bone,pink,jet"),
                           reconstruct=ReconstructOptions(max_image_size=1024, dense=True),
                           dense=DenseOptions(max_image_size=400))
    return ws, run(ws, opts)


@pytest.mark.slow
def test_the_run_writes_a_page_whose_numbers_are_the_models(sample_run):
    ws, result = sample_run
    page = ws.report_html.read_text()
    assert result.page.path == ws.report_html
    assert result.page.sections == ["verdict", "enhancement", "selection", "view-graph", "model",
                                    "model-3d", "weakest-link", "dense", "cost", "next"]
    model = pycolmap.Reconstruction(str(ws.sparse_model_dir(0)))
    assert f"{model.num_points3D():,} points" in page
    assert f"{vertex_count(ws.dense_paths.fused):,} dense points" in page
    links = re.findall(r'(?:src|href)="([^"]*)"', page)  # offline: nothing to fetch
    assert links and all(link.startswith(("data:", "#")) for link in links)


@pytest.mark.slow
def test_verified_points_are_the_same_pair_read_either_way(sample_run):
    ws, _ = sample_run
    names = sorted(p.name for p in ws.source.iterdir())
    ab = verified_points(ws.database_path, names[0], names[1])
    ba = verified_points(ws.database_path, names[1], names[0])
    assert len(ab[0]) > 100
    assert np.array_equal(ab[0], ba[1]) and np.array_equal(ab[1], ba[0])


@pytest.mark.slow
def test_the_page_renders_in_headless_chromium(sample_run, tmp_path):
    ws, result = sample_run
    from selenium.webdriver.support.ui import WebDriverWait

    driver = headless_chromium()
    try:
        driver.get(ws.report_html.resolve().as_uri())
        # get() can return before a large offline page has finished loading (seen once in CI
        # on a busy machine): wait for it, within a bound.
        WebDriverWait(driver, 60).until(
            lambda d: d.execute_script("return document.readyState") == "complete")
        images = driver.execute_script(
            "return [...document.images].map(i => [i.alt, i.complete, i.naturalWidth])")
        sections = driver.execute_script(
            "return [...document.querySelectorAll('section')].map(s => s.id)")
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        shot = driver.execute_cdp_cmd("Page.captureScreenshot",
                                      {"format": "png", "captureBeyondViewport": True})
        driver.find_element("css selector", "#model figure img").click()  # the zoom script
        zoomed = driver.execute_script(
            "return document.querySelector('#model figure img').className")
    finally:
        driver.quit()
    assert not errors, errors
    assert sections == result.page.sections
    assert len(images) >= 10
    assert all(done and width > 0 for _, done, width in images), images
    png = cv2.imdecode(np.frombuffer(base64.b64decode(shot["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert png.shape[1] >= 1280 and png.shape[0] > 3000  # the whole page, not the viewport
    assert zoomed == "big"


@pytest.mark.slow
def test_report_command_rebuilds_the_page(sample_run, tmp_path):
    from click.testing import CliRunner

    from cmapsfm.cli import main

    ws, _ = sample_run
    ws.report_html.unlink()
    out = CliRunner().invoke(main, ["report", "-w", str(ws.root), "--json", "-q"])
    assert out.exit_code == 0, out.output
    assert ws.report_html.exists()
    assert re.search(r'"sections": \["verdict", "enhancement"', out.output)
    again = report_page(ws, ReportOptions(samples=1, max_points=1000))
    assert again.sections[0] == "verdict"
    assert ws.report_html.read_text().count("alt=\"depth map of") == 1
