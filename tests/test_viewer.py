"""The page's 3D view in a real browser: the canvas draws the model, dragging turns it, the
weakest link's cameras are red, the dense cloud's button swaps the clouds; and what 200,000
points cost the page."""

import base64
import time

import cv2
import numpy as np
import pytest
from conftest import headless_chromium

from cmapsfm.page.html import Section, document
from cmapsfm.page.scene import scene_of
from cmapsfm.page.viewer import cloud_payload, payload, viewer_html
from cmapsfm.testing import synthetic_sequence

BACKGROUND = np.array([248, 246, 244])  # 0xf4f6f8 as OpenCV's BGR


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    rec = synthetic_sequence(tmp_path_factory.mktemp("viewer") / "database.db", 20,
                             noise_px=0.0)
    for point in rec.points3D.values():
        point.color = np.array([20, 140, 60], np.uint8)  # green: apart from frusta and ground
    return rec


def _page(tmp_path, rec, dense=None):
    names = sorted(im.name for im in rec.images.values())
    data = payload(rec, scene_of(rec), max_points=200_000, weakest=(names[5], names[6]),
                   dense=dense)
    path = tmp_path / "page.html"
    path.write_text(document("viewer", "", [Section("model-3d", "3D", viewer_html(data, ""))]))
    return path


def _canvas(driver) -> np.ndarray:
    url = driver.execute_script(
        "return document.getElementById('viewer3d').toDataURL('image/png')")
    return cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",")[1]), np.uint8),
                        cv2.IMREAD_COLOR).astype(int)


def _drawn(img: np.ndarray) -> np.ndarray:
    return np.abs(img - BACKGROUND).sum(axis=2) > 30


def _wait_for_frames(driver, at_least: int) -> None:
    for _ in range(100):
        frames = driver.execute_script("return document.getElementById('viewer3d')"
                                       ".dataset.frames")
        if frames and int(frames) >= at_least:
            return
        time.sleep(0.1)
    raise AssertionError(f"the viewer drew fewer than {at_least} frames")


def test_the_model_draws_turns_and_shows_the_weakest_link(model, tmp_path):
    from selenium.webdriver.common.action_chains import ActionChains

    dense_xyz = np.array([p.xyz for p in model.points3D.values()]) + 0.05
    dense = (dense_xyz, np.full((len(dense_xyz), 3), [200, 40, 200], np.uint8))  # magenta
    driver = headless_chromium()
    try:
        driver.get(_page(tmp_path, model, dense).resolve().as_uri())
        _wait_for_frames(driver, 1)
        first = _canvas(driver)
        canvas = driver.find_element("id", "viewer3d")
        ActionChains(driver).move_to_element(canvas).click_and_hold() \
            .move_by_offset(160, 40).release().perform()
        _wait_for_frames(driver, 2)
        turned = _canvas(driver)
        driver.find_element("css selector", "button[data-cloud='dense']").click()
        _wait_for_frames(driver, 3)
        swapped = _canvas(driver)
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    finally:
        driver.quit()
    assert not errors, errors
    assert _drawn(first).mean() > 0.003  # frusta and points, not a blank canvas
    b, g, r = (first[..., k] for k in range(3))
    assert ((r > 150) & (g < 90) & (b < 90)).sum() > 50  # the weakest link's frusta, red
    assert ((g > 100) & (r < 80) & (b < 110)).sum() > 20  # the sparse points, green
    assert (_drawn(first) != _drawn(turned)).mean() > 0.01  # the drag turned the view
    b, g, r = (swapped[..., k] for k in range(3))
    assert ((r > 150) & (b > 150) & (g < 100)).sum() > 20  # the dense cloud, magenta
    assert ((g > 100) & (r < 80) & (b < 110)).sum() == 0  # and the sparse one hidden


def test_two_hundred_thousand_points_cost_the_page_under_two_and_a_half_megabytes():
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(200_000, 3)) * [10, 3, 1]
    part = cloud_payload(xyz, rng.integers(0, 255, (200_000, 3), dtype=np.uint8), 200_000)
    assert part["count"] == 200_000
    size = len(part["xyz"]) + len(part["rgb"])
    assert size < 2.5e6, size  # 9 bytes a point in base64
    steps = np.frombuffer(base64.b64decode(part["xyz"]), "<u2").reshape(-1, 3)
    back = part["lo"] + steps / 65535 * (np.array(part["hi"]) - part["lo"])
    assert np.abs(back - xyz).max() < (xyz.max(0) - xyz.min(0)).max() / 65535  # in one step
