"""reconstruct on pycolmap's synthetic scenes (known cameras) and on hand-made failures."""

import json
from dataclasses import replace

import numpy as np
import pytest

from cmapsfm.core import errors
from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.errors import TooFewMatchesError
from cmapsfm.core.options import EnhanceOptions, FeatureOptions, ReconstructOptions
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.imageio import read_image, write_image
from cmapsfm.image.variants import variant_gray
from cmapsfm.model.sparse import read_models
from cmapsfm.sfm.measurements import originals_do_better
from cmapsfm.sfm.reconstruct import build_model, recipes

OPTS = ReconstructOptions(max_image_size=1024)
#: COLMAP's fixed SIFT threshold: rendered views have few keypoints, and adaptation triples the
#: time of these tests (tests/test_density.py tests it).
FIXED = FeatureOptions(min_features=0)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """10 rendered views of 100 points with their true cameras (pycolmap's synthetic scene)."""
    root = tmp_path_factory.mktemp("scene")
    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs = 1
    options.num_cameras_per_rig = 1
    options.num_frames_per_rig = 10
    truth = pycolmap.synthesize_dataset(options)
    (root / "images").mkdir()
    pycolmap.synthesize_images(pycolmap.SyntheticImageOptions(), truth, root / "images")
    return root / "images", truth


@pytest.fixture(scope="module")
def original_run(scene, tmp_path_factory):
    images, truth = scene
    ws = Workspace.create(tmp_path_factory.mktemp("ws") / "ws", images)
    return ws, build_model(ws, "original", OPTS, enhance_opts=EnhanceOptions(),
                           feature_opts=FIXED)


def centre_errors(model, truth) -> np.ndarray:
    """Camera-centre errors after a similarity alignment of ``model`` onto ``truth``."""
    est = {im.name: im.projection_center() for im in model.images.values() if im.has_pose}
    ref = {im.name: im.projection_center() for im in truth.images.values()}
    names = sorted(est)
    a = np.array([est[n] for n in names])
    b = np.array([ref[n] for n in names])
    # Umeyama: scale, rotation, translation taking a onto b.
    ma, mb = a.mean(0), b.mean(0)
    u, s, vt = np.linalg.svd((b - mb).T @ (a - ma))
    d = np.diag([1, 1, np.sign(np.linalg.det(u @ vt))])
    rot = u @ d @ vt
    scale = np.trace(np.diag(s) @ d) / ((a - ma) ** 2).sum()
    return np.linalg.norm(scale * (a - ma) @ rot.T + mb - b, axis=1)


def test_all_views_registered_with_accurate_cameras_and_true_counts(scene, original_run):
    images, truth = scene
    ws, result = original_run
    report = result.report
    assert report.images == 10 and report.registered_images == 10
    model = read_models(ws.models())[0]
    extent = np.ptp(np.array([im.projection_center() for im in truth.images.values()]), 0).max()
    assert centre_errors(model, truth).max() < 0.01 * extent
    # Counts are the database's and the model's own.
    with pycolmap.Database.open(str(ws.database_path)) as db:
        assert report.features == db.num_keypoints()
        assert report.inlier_matches == db.num_inlier_matches()
    assert report.points3D == model.num_points3D() > 100
    assert report.mean_track_length == pytest.approx(model.compute_mean_track_length(), 1e-3)
    # Binary, text and a coloured PLY with one vertex per point.
    model_dir = ws.sparse_model_dir(0)
    assert (model_dir / "text" / "points3D.txt").exists()
    ply = (model_dir / "points3D.ply").read_bytes()
    assert f"element vertex {model.num_points3D()}".encode() in ply[:400]
    md = ws.models().report_md.read_text()
    assert "| registered images (largest model) | 10 |" in md


def test_variant_features_but_original_cameras_and_colours(scene, tmp_path):
    images, _ = scene
    # A "photo" with EXIF focal length: its camera must come from that, not from the variant.
    import piexif

    from cmapsfm.image.imageio import encode_image

    src = tmp_path / "images"
    src.mkdir()
    exif = piexif.dump({"0th": {piexif.ImageIFD.Make: b"Reef", piexif.ImageIFD.Model: b"Cam"},
                        "Exif": {piexif.ExifIFD.FocalLength: (24, 1),
                                 piexif.ExifIFD.FocalLengthIn35mmFilm: 24}})[6:]
    for p in sorted(images.iterdir()):
        (src / (p.stem + ".jpg")).write_bytes(
            encode_image(read_image(p), ".jpg", jpeg_quality=98, exif=exif))
    ws = Workspace.create(tmp_path / "ws", src)
    # COLMAP's own fixed threshold, to compare with its extractor below
    result = build_model(ws, "bone", OPTS, enhance_opts=EnhanceOptions(),
                         feature_opts=FeatureOptions(min_features=0))
    assert result.report.registered_images >= 8

    plain_db = tmp_path / "plain.db"
    pycolmap.Database.open(str(plain_db)).close()
    pycolmap.import_images(plain_db, src, pycolmap.CameraMode.AUTO)
    with pycolmap.Database.open(str(plain_db)) as db:
        expected = {im.name: db.read_camera(im.camera_id) for im in db.read_all_images()}
    with pycolmap.Database.open(str(ws.database_path)) as db:
        got = {im.name: (db.read_camera(im.camera_id), im.image_id) for im in db.read_all_images()}
        name = sorted(got)[0]
        stored = db.read_keypoints(got[name][1])
    for n, cam in expected.items():
        assert (got[n][0].width, got[n][0].height) == (cam.width, cam.height)
        np.testing.assert_allclose(got[n][0].params, cam.params)
    # COLMAP took the focal length from EXIF (24 mm in 35 mm terms, scaled by the diagonal),
    # not its default guess of 1.2 x the longer side.
    diagonal = np.hypot(cam.width, cam.height)
    assert got[name][0].params[0] == pytest.approx(24 / np.hypot(36, 24) * diagonal, rel=1e-3)

    # Keypoints are the variant's: pycolmap SIFT on bone's gray of the original.
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = 1
    extractor = pycolmap.FeatureExtractor.create(extraction)
    kp, _ = extractor.extract_from_uint8_array(
        variant_gray(read_image(src / name), "bone", EnhanceOptions()))
    assert len(kp) == len(stored)

    # Colours are the originals' pixels at the observations.
    model = read_models(ws.models())[0]
    img = read_image(src / name)
    image = next(im for im in model.images.values() if im.name == name)
    checked = 0
    for p2d in image.points2D:
        if p2d.has_point3D():
            x, y = (int(v) for v in p2d.xy)  # COLMAP: pixel centres at +0.5
            colour = model.points3D[p2d.point3D_id].color
            assert np.abs(colour.astype(int) - img[y, x].astype(int)).max() <= 60
            checked += 1
    assert checked > 20


def test_rerun_resumes_and_a_changed_matcher_rematches(scene, original_run):
    images, _ = scene
    ws, first = original_run
    again = build_model(ws, "original", OPTS, enhance_opts=EnhanceOptions(), feature_opts=FIXED)
    assert "mapping" not in again.report.stages  # the finished models were kept
    assert again.report.registered_images == first.report.registered_images
    assert again.report.features == first.report.features
    sequential = ReconstructOptions(max_image_size=1024, matcher="sequential",
                                    sequential_overlap=3)
    redone = build_model(ws, "original", sequential, enhance_opts=EnhanceOptions(),
                         feature_opts=FIXED)
    assert "mapping" in redone.report.stages
    assert redone.report.matched_pairs < first.report.matched_pairs  # 3 neighbours, not all


def test_unrelated_images_fail_with_too_few_matches(tmp_path):
    rng = np.random.default_rng(1)
    src = tmp_path / "noise"
    src.mkdir()
    for i in range(3):
        write_image(src / f"n{i}.png", rng.integers(0, 256, (240, 320, 3)).astype(np.uint8))
    ws = Workspace.create(tmp_path / "ws", src)
    with pytest.raises(TooFewMatchesError) as err:
        build_model(ws, "original", OPTS, enhance_opts=EnhanceOptions(), feature_opts=FIXED)
    assert err.value.exit_code == errors.TOO_FEW_MATCHES


def test_auto_falls_back_only_on_a_measurement_made_alike(tmp_path, sample_images):
    """A measurement of the originals counts only when it was made with the same features
    recipe (size, SIFT, cameras), matching and mapper: on fountain the verdict between the
    originals and a variant reverses between 1024 px and 3072 px."""
    ws = Workspace.create(tmp_path / "ws", sample_images)
    opts = ReconstructOptions()

    def recipe(variant: str, **changes) -> dict:
        return recipes(ws, variant, replace(opts, **changes), EnhanceOptions())

    ws.reports_dir.mkdir(parents=True)
    ws.measurements_path.write_text(json.dumps({
        "original": {"registered_images": 70, "points3D": 9000, "images": 70,
                     "recipe": recipe("original")},
        "jet": {"registered_images": 48, "points3D": 9500, "images": 70,
                "recipe": recipe("jet")}}))
    better = originals_do_better(ws, "jet", recipe("jet"), margin=0.05)
    assert "do better than 'jet': 70 registered images and 9000 points against 48 and 9500" \
        in better
    # As many images: the variant needs more than 5% more points; a near tie goes to the
    # originals, more images to the variant whatever the points.
    assert "do as well as 'jet'" in originals_do_better(ws, "jet", recipe("jet"), (70, 9000),
                                                        margin=0.05)
    near = originals_do_better(ws, "jet", recipe("jet"), (70, 9450), margin=0.05)
    assert "9000 points against 70 and 9450, within the 5% margin" in near
    assert originals_do_better(ws, "jet", recipe("jet"), (70, 9451), margin=0.05) is None
    assert originals_do_better(ws, "jet", recipe("jet"), (70, 9001), margin=0) is None
    assert originals_do_better(ws, "jet", recipe("jet"), (71, 10), margin=0.05) is None
    for changed in ({"max_image_size": 1024}, {"max_features": 4096}, {"camera_mode": "single"},
                    {"matcher": "sequential"}, {"mapper": "global"}):
        assert originals_do_better(ws, "jet", recipe("jet", **changed), (48, 9500),
                                   margin=0.05) is None, changed


def test_auto_cameras_group_frames_without_exif_and_split_by_size_and_model(tmp_path):
    from PIL import Image

    from cmapsfm.match.features import camera_groups, import_cameras

    src = tmp_path / "images"
    src.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):  # frames of one video: same size, no EXIF
        write_image(src / f"frame{i}.png", rng.integers(0, 255, (60, 80, 3), dtype=np.uint8))
    write_image(src / "small.png", rng.integers(0, 255, (40, 50, 3), dtype=np.uint8))
    for i, model in enumerate(["A", "A", "B"]):  # photos: same size, EXIF names the camera
        exif = Image.Exif()
        exif[271], exif[272] = "Maker", model
        Image.fromarray(rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)).save(
            src / f"photo{i}.jpg", exif=exif.tobytes())
    names = sorted(p.name for p in src.iterdir())
    groups = sorted(sorted(g) for g in camera_groups(src, names).values())
    assert groups == [["frame0.png", "frame1.png", "frame2.png"], ["photo0.jpg", "photo1.jpg"],
                      ["photo2.jpg"], ["small.png"]]
    database = tmp_path / "database.db"
    import_cameras(database, src, names, ReconstructOptions())
    with pycolmap.Database.open(str(database)) as db:
        camera_of = {im.name: im.camera_id for im in db.read_all_images()}
    assert len(set(camera_of.values())) == 4
    assert camera_of["frame0.png"] == camera_of["frame2.png"] != camera_of["small.png"]
    assert camera_of["photo0.jpg"] == camera_of["photo1.jpg"] != camera_of["photo2.jpg"]


@pytest.mark.slow
def test_the_global_mapper_end_to_end(tmp_path):
    """``--mapper global`` (GLOMAP) through the whole command: every view registered, cameras
    where the ray-cast scene put them."""
    from click.testing import CliRunner

    from cmapsfm.cli import main
    from cmapsfm.testing import make_scene

    images, model, _ = make_scene(tmp_path / "scene", views=8)
    result = CliRunner().invoke(main, ["reconstruct", str(images), "-w", str(tmp_path / "ws"),
                                       "--variant", "original", "--mapper", "global",
                                       "--max-image-size", "640", "--json", "-q"])
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["registered_images"] == 8
    built = read_models(Workspace.open(tmp_path / "ws").models())[0]
    truth = pycolmap.Reconstruction(str(model))
    errors = centre_errors(built, truth)
    assert np.max(errors) < 0.02 * np.ptp([im.projection_center() for im in
                                           truth.images.values()], axis=0).max()


def test_the_rotation_rail_trusts_a_sound_model_and_catches_turned_cameras(scene, tmp_path):
    """The rail kept beside the global mapper: a correct model agrees with its own pairs'
    rotations; turn 3 of its 10 cameras by 30 degrees about their centres and those 3 are
    named, the model is not trusted. (Every pair matched: with sequential pairs a turned
    camera's neighbours see it in a larger share of their pairs.)"""
    from cmapsfm.sfm.rotations import rotation_disagreement, untrusted

    images, _ = scene
    ws = Workspace.create(tmp_path / "ws", images)
    build_model(ws, "original", OPTS, enhance_opts=EnhanceOptions(), feature_opts=FIXED)
    model = read_models(ws.models())[0]
    medians = rotation_disagreement(ws.database_path, model)
    assert len(medians) == 10 and max(medians.values()) < 2.0
    assert untrusted(ws.database_path, model) is None
    turned = pycolmap.Reconstruction(model)
    turn = pycolmap.Rotation3d(np.array([np.sin(np.radians(15)), 0.0, 0.0,
                                         np.cos(np.radians(15))]))  # 30 deg about x (xyzw)
    names = sorted(im.name for im in turned.images.values())[3:6]
    for image in turned.images.values():
        if image.name in names:
            frame = turned.frame(image.frame_id)
            old = frame.rig_from_world
            rotation = turn * old.rotation
            centre = -(old.rotation.matrix().T @ old.translation)
            frame.rig_from_world = pycolmap.Rigid3d(rotation, -rotation.matrix() @ centre)
    medians = rotation_disagreement(ws.database_path, turned)
    assert sorted(n for n, v in medians.items() if v > 10) == names
    why = untrusted(ws.database_path, turned)
    assert why is not None and why.startswith("3 of 10 images")
    assert any(n in why for n in names)
