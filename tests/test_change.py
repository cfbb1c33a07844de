"""``cmapsfm change``: two renders of one simulated plot (other paths, other water), coral
heads grown, added and removed between them by known volumes. The second survey must land in
the first's frame within 2 ground pixels, the volumes within 10% of the truth, unchanged ground
within 1 ground pixel; a survey of another site is a clear no, and one that covers part of
the first is compared where both are."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import SAMPLES

from cmapsfm.core import errors
from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.similarity import Similarity
from cmapsfm.model.groundtruth import load_ground_truth, similarity
from cmapsfm.simulate.revisit import read_changes

SMALL = ("--width", 640, "--height", 360, "--frames", 0, "-q")


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cmapsfm.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=900)


def _survey(root, name, *simulate, dense=True):
    """Simulate a survey into ``root/name`` and build its model (and dense cloud)."""
    plot, ws = root / name, root / f"ws-{name}"
    made = _cli("simulate", "-o", plot, *SMALL, *simulate)
    assert made.returncode == 0, made.stderr
    built = _cli("reconstruct", plot / "images", "-w", ws, "--variant", "original",
                 "--camera-model", "OPENCV", "-q")
    assert built.returncode == 0, built.stderr
    if dense:
        assert _cli("dense", "-w", ws, "-q").returncode == 0
    return plot, ws


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The first survey (4 markers, a lawnmower in clear water, scaled by its markers), the
    second (a spiral in coastal water, three heads changed), a half-overlapping third with
    nothing changed, and a survey of another site."""
    root = tmp_path_factory.mktemp("change")
    first = _survey(root, "first", "--plot", 3, "--textures", SAMPLES, "--markers",
                    "--seed", 7)
    side = (first[0] / "truth" / "markers.csv").read_text().splitlines()[1].split(",")[4]
    scaled = _cli("scale", "-w", first[1], "--markers", "4X4_50", "--marker-size", side, "-q")
    assert scaled.returncode == 0, scaled.stderr
    second = _survey(root, "second", "--site", first[0], "--changes", 3, "--path", "spiral",
                     "--water", "coastal", "--seed", 7)
    half = _survey(root, "half", "--site", first[0], "--plot", 1.5, "--shift", 0.75,
                   "--seed", 9)
    other = _survey(root, "other", "--plot", 2, "--textures", SAMPLES, "--markers", "--seed",
                    8, dense=False)
    return {"first": first, "second": second, "half": half, "other": other}


def _change(ws, first_ws, *args) -> tuple[subprocess.CompletedProcess, dict | None]:
    done = _cli("change", "-w", ws, "--to", first_ws, "--json", *args)
    return done, json.loads(done.stdout) if done.returncode == 0 else None


def _world_to_first(plot, ws) -> Similarity:
    """The simulated world into the first survey's model, by its cameras."""
    model = pycolmap.Reconstruction(str(ws / "sparse" / "0"))
    truth = load_ground_truth(plot / "truth")
    ours = np.array([im.projection_center() for im in model.images.values()])
    true = np.array([truth[im.name].C for im in model.images.values()])
    return Similarity(*similarity(true, ours))


def _corners(plot, ws) -> dict[int, np.ndarray]:
    """Each marker's corners as the survey's model triangulated them, where all four did."""
    from cmapsfm.survey.markers import marker_corners

    model = pycolmap.Reconstruction(str(ws / "sparse" / "0"))
    found = marker_corners(model, plot / "images", "4X4_50")
    return {m: f["corners"] for m, f in found.items() if np.isfinite(f["corners"]).all()}


def _gsd(plot) -> float:
    return json.loads((plot / "truth" / "survey.json").read_text())["gsd_m"]


@pytest.mark.slow
@pytest.mark.parametrize("by", ["markers", "features"])
def test_a_repeat_survey_lands_within_two_ground_pixels_and_finds_the_volumes(site, by):
    import rasterio

    (plot_a, ws_a), (plot_b, ws_b) = site["first"], site["second"]
    done, got = _change(ws_b, ws_a, *(["--markers", "4X4_50"] if by == "markers" else []))
    assert done.returncode == 0, done.stderr
    assert got["registration"]["method"] == by and got["units"] == "m"
    gsd = _gsd(plot_a)
    # The registration is judged on the ground, at the markers' corners: where each model
    # put the same corner. (The cameras would judge it by the models' focal lengths too: over
    # near-flat ground each model trades its own focal error for its cameras' height.)
    move = Similarity.from_record(got["registration"]["similarity"])
    first, second = (_corners(plot, ws) for plot, ws in (site["first"], site["second"]))
    shared = sorted(set(first) & set(second))
    assert len(shared) >= 3
    gaps = np.linalg.norm(np.concatenate([move.points(second[m]) - first[m] for m in shared]),
                          axis=1)
    assert np.median(gaps) <= 2 * gsd
    refined = got["registration"]["refined"]
    assert refined["degrees"] < 1 and refined["fitness"] > 0.5
    # the volumes, against the truth's
    changes = read_changes(plot_b / "truth" / "changes.csv")
    assert sorted(c.kind for c in changes) == ["add", "grow", "remove"]
    gained = sum(c.volume for c in changes if c.volume > 0)
    lost = -sum(c.volume for c in changes if c.volume < 0)
    assert got["gained"] == pytest.approx(gained, rel=0.1)
    assert got["lost"] == pytest.approx(lost, rel=0.1)
    assert abs(got["median_unchanged"]) <= gsd
    # each change is found where it was made
    axes = got["axes"]
    plan = np.array([axes["x"], axes["y"]])
    to_model = _world_to_first(plot_a, ws_a)
    for c in changes:
        where = plan @ to_model.points(np.array([[c.x, c.y, 0.0]]))[0]  # heights drop out
        near = [r for r in got["regions"] if np.hypot(*(np.array(r["plan_xy"]) - where))
                < c.radius * to_model.scale]
        assert near and near[0]["kind"] == ("lost" if c.volume < 0 else "gained"), c
    with rasterio.open(got["difference"]) as tif:
        difference, t = tif.read(1), tif.transform
        assert tif.crs is not None and np.isnan(tif.nodata)
    assert (t.c, t.f) == pytest.approx(got["upper_left"]) and t.a == pytest.approx(got["gsd"])
    assert np.isfinite(difference).mean() > 0.3
    page = (ws_b / "reports" / "report.html").read_text(encoding="utf-8")
    assert 'id="change"' in page and "Change since the first survey" in page
    assert not (ws_a / "change").exists()  # the first survey is read, never written


@pytest.mark.slow
def test_a_survey_of_part_of_the_plot_is_compared_where_both_are_and_shows_no_change(site):
    (plot_a, ws_a), (_, ws_half) = site["first"], site["half"]
    done, got = _change(ws_half, ws_a)
    assert done.returncode == 0, done.stderr
    assert 0.25 < got["first_compared"] < 0.6 and got["second_compared"] > 0.9
    told = _cli("change", "-w", ws_half, "--to", ws_a)
    assert told.returncode == 0 and (f"compared {100 * got['first_compared']:.0f}% of the "
                                     "first survey's plan") in told.stderr
    gsd = _gsd(plot_a)
    assert abs(got["median_unchanged"]) <= gsd
    # nothing was changed: what is reported is a tenth of the smallest change made elsewhere
    assert got["gained"] + got["lost"] < 0.0008


@pytest.mark.slow
@pytest.mark.parametrize("by", ["markers", "features"])
def test_surveys_of_two_sites_are_a_clear_no(site, by):
    (_, ws_a), (_, ws_other) = site["first"], site["other"]
    done, _ = _change(ws_other, ws_a, *(["--markers", "4X4_50"] if by == "markers" else []))
    assert done.returncode == errors.TOO_FEW_MATCHES, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("cmapsfm: error: ") and "same site" in last
    assert not (ws_other / "change" / "change.json").exists()


@pytest.mark.slow
def test_a_survey_is_not_compared_with_itself(site):
    _, ws_a = site["first"]
    done, _ = _change(ws_a, ws_a)
    assert done.returncode == errors.WORKSPACE and "compared with itself" in done.stderr


def test_changed_corals_change_the_floor_by_the_volumes_they_record():
    from cmapsfm.simulate.revisit import change_corals
    from cmapsfm.simulate.seafloor import make_seafloor

    floor = make_seafloor((-4.0, -4.0, 4.0, 4.0), 0.01, 12)
    changed, changes = change_corals(floor, 3, (-1.5, -1.5, 1.5, 1.5), [],
                                     np.random.default_rng(1))
    assert [c.kind for c in changes] == ["grow", "add", "remove"]
    assert changes[0].volume > 0.005 and changes[1].volume > 0 and changes[2].volume < -0.005
    delta = (changed.heights.astype(np.float64) - floor.heights) * 0.01 ** 2
    assert delta[delta > 0].sum() == pytest.approx(changes[0].volume + changes[1].volume,
                                                   rel=1e-3)
    assert delta[delta < 0].sum() == pytest.approx(changes[2].volume, rel=1e-3)
    y, x = np.mgrid[0:changed.heights.shape[0], 0:changed.heights.shape[1]] * 0.01 - 4.0
    moved = np.abs(delta) > 0
    assert (np.abs(x[moved]) <= 1.5).all() and (np.abs(y[moved]) <= 1.5).all()
    for c in changes:  # each recorded where it was made
        near = np.hypot(x - c.x, y - c.y) < 1.5 * c.radius
        assert abs(delta[near].sum() - c.volume) < 1e-3 * abs(c.volume) + 1e-9


def test_ransac_recovers_a_similarity_through_most_matches_being_wrong():
    from scipy.spatial.transform import Rotation

    from cmapsfm.survey.register import ransac_similarity

    rng = np.random.default_rng(3)
    src = rng.uniform(-2, 2, (400, 3)) * [1, 1, 0.2]
    true = Similarity(0.37, Rotation.from_euler("xyz", [10, -20, 130], degrees=True)
                      .as_matrix(), np.array([5.0, -1.0, 2.0]))
    dst = true.points(src) + rng.normal(0, 0.001, src.shape)
    wrong = rng.random(400) < 0.7
    dst[wrong] = rng.uniform(-2, 2, (wrong.sum(), 3))
    move, inliers = ransac_similarity(src, dst, 0.005, rng)
    assert (inliers == ~wrong).mean() > 0.99
    assert move.scale == pytest.approx(0.37, rel=1e-3)
    assert np.allclose(move.rotation, true.rotation, atol=1e-3)


def test_a_repeat_survey_needs_a_finished_site(tmp_path):
    from cmapsfm.core.errors import InputError, OptionsError, WorkspaceError
    from cmapsfm.core.options import SimulateOptions
    from cmapsfm.simulate.stage import simulate

    with pytest.raises(OptionsError, match="need simulate.site"):
        SimulateOptions(output=str(tmp_path / "b"), changes=2)
    empty = tmp_path / "site"
    empty.mkdir()
    with pytest.raises(InputError, match="not a finished simulation"):
        simulate(tmp_path / "b", SimulateOptions(output=str(tmp_path / "b"), site=str(empty)))
    with pytest.raises(WorkspaceError, match="overlaps the input"):  # never into the site
        simulate(empty / "b", SimulateOptions(output=str(empty / "b"), site=str(empty)))
