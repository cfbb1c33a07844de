import json
import logging
import os
import signal
import subprocess
import sys

import numpy as np
import piexif
import pytest
from click.testing import CliRunner
from conftest import ROOT, digest_tree
from PIL import Image

from cmapsfm.cli import main
from cmapsfm.core import errors
from cmapsfm.image.imageio import read_exif, read_image


def run(*args: str, input_env=None):
    result = CliRunner().invoke(main, [str(a) for a in args], env=input_env)
    return result


def test_enhance_json_rerun_skips_and_input_unchanged(sample_images, tmp_path):
    before = digest_tree(sample_images)
    ws = tmp_path / "ws"
    first = run("enhance", sample_images, "-w", ws, "--json", "-j", "2")
    assert first.exit_code == 0, first.output
    summary = json.loads(first.stdout)
    assert summary["images"] == 4 and summary["written"] == 4 and summary["failed"] == 0
    assert sorted(p.name for p in (ws / "enhanced").iterdir()) == sorted(
        p.name for p in sample_images.iterdir())
    mtimes = {p.name: p.stat().st_mtime_ns for p in (ws / "enhanced").iterdir()}

    again = json.loads(run("enhance", "-w", ws, "--json").stdout)  # -w alone: source recorded
    assert (again["written"], again["skipped"]) == (0, 4)
    assert mtimes == {p.name: p.stat().st_mtime_ns for p in (ws / "enhanced").iterdir()}

    changed = json.loads(run("enhance", "-w", ws, "--json", "--clahe-tiles", "8").stdout)
    assert changed["written"] == 4  # pixel options changed: all redone
    assert digest_tree(sample_images) == before


def test_a_command_run_in_process_leaves_the_process_as_it_was(sample_images, tmp_path,
                                                               caplog):
    """The logger, the SIGTERM handler and the progress bars are the command's while it runs,
    the host's (a notebook, a test) before and after."""
    from cmapsfm.core import progress

    logger = logging.getLogger("cmapsfm")
    before = logger.handlers[:], logger.level, logger.propagate
    handler = signal.getsignal(signal.SIGTERM)
    result = run("enhance", sample_images, "-w", tmp_path / "ws", "--json")
    assert result.exit_code == 0, result.output
    assert "cmapsfm: " in result.stderr  # the command's own lines went to its stderr
    assert (logger.handlers, logger.level, logger.propagate) == before
    assert signal.getsignal(signal.SIGTERM) is handler and progress._enabled
    with caplog.at_level(logging.INFO, logger="cmapsfm"):
        logging.getLogger("cmapsfm.image").info("a line after the command")
    assert "a line after the command" in caplog.text


def test_changed_source_image_is_redone(sample_images, tmp_path):
    ws = tmp_path / "ws"
    run("enhance", sample_images, "-w", ws, "-q")
    first = sorted(sample_images.iterdir())[0]
    os.utime(first, ns=(first.stat().st_atime_ns, first.stat().st_mtime_ns + 10**9))
    again = json.loads(run("enhance", "-w", ws, "--json").stdout)
    assert (again["written"], again["skipped"]) == (1, 3)


def test_exif_copied_to_enhanced_output(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    exif = piexif.dump({"0th": {piexif.ImageIFD.Make: b"Sub"},
                        "Exif": {piexif.ExifIFD.FocalLength: (45, 10)}})
    pixels = np.random.default_rng(0).integers(0, 120, (48, 64, 3), dtype=np.uint8)
    Image.fromarray(pixels).save(images / "a.jpg", exif=exif)
    Image.fromarray(pixels).save(images / "b.png", exif=exif)
    assert run("enhance", images, "-w", tmp_path / "ws", "-q").exit_code == 0
    for name in ("a.jpg", "b.png"):
        tags = piexif.load(b"Exif\x00\x00" + read_exif(tmp_path / "ws" / "enhanced" / name))
        assert tags["Exif"][piexif.ExifIFD.FocalLength] == (45, 10)
    out = read_image(tmp_path / "ws" / "enhanced" / "b.png")
    assert out.shape == pixels.shape and out.max() == 255  # stretched


def test_bad_image_fail_and_skip(sample_images, tmp_path):
    (sample_images / "zz_corrupt.jpg").write_bytes(b"\xff\xd8\xff\xe0 garbage")
    before = digest_tree(sample_images)
    ws = tmp_path / "ws"
    failed = run("enhance", sample_images, "-w", ws, "-j", "1")
    assert failed.exit_code == errors.BAD_INPUT
    assert failed.stderr.strip().splitlines()[-1] == (
        f"cmapsfm: error: {sample_images / 'zz_corrupt.jpg'}: corrupt or truncated JPEG file")
    assert "Traceback" not in failed.output
    kept = json.loads(run("enhance", "-w", ws, "--json", "--on-error", "skip").stdout)
    # the 4 good images finished before the failure were kept, not redone
    assert kept == {**kept, "images": 5, "written": 0, "skipped": 4, "failed": 1}
    assert digest_tree(sample_images) == before


def test_usage_errors_have_their_exit_codes(sample_images, tmp_path):
    assert run("enhance", sample_images, "-w", sample_images / "ws").exit_code == errors.WORKSPACE
    assert run("enhance", tmp_path / "none", "-w", tmp_path / "ws").exit_code == errors.BAD_INPUT
    assert run("enhance", sample_images, "-w", tmp_path / "ws2", "--stretch", "log").exit_code \
        == errors.USAGE
    cfg = tmp_path / "c.toml"
    cfg.write_text("[enhance]\ntiles = 3\n")
    bad = run("enhance", sample_images, "-w", tmp_path / "ws3", "-c", cfg)
    assert bad.exit_code == errors.USAGE and "unknown option 'tiles'" in bad.stderr
    assert run("colormap", "apply", sample_images, "-w", tmp_path / "ws4", "--maps", "jett"
               ).exit_code == errors.USAGE
    assert not (sample_images / "ws").exists()


def test_colormap_apply_and_list(sample_images, tmp_path):
    ws = tmp_path / "ws"
    res = run("colormap", "apply", sample_images, "-w", ws, "--maps", "jet", "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["written"] == 4
    from cmapsfm.image.colormaps import apply_tone_curve, colmap_gray, colormap_image, tone_curve

    name = sorted(p.name for p in sample_images.iterdir())[0]
    enhanced_gray = colmap_gray(read_image(ws / "enhanced" / name))
    got = read_image(ws / "colormapped" / "jet" / name).astype(int)
    # A JPEG (4:4:4) copy of C(gray(enhanced)); the gray the extractor sees is the tone curve's.
    assert np.abs(got - colormap_image(enhanced_gray, "jet")).mean() < 4
    seen = colmap_gray(got.astype(np.uint8)).astype(int)
    assert np.abs(seen - apply_tone_curve(enhanced_gray, tone_curve("jet"))).mean() < 2
    listed = json.loads(run("colormap", "list", "--json").stdout)
    assert len(listed) == 22


def test_colormap_preview_sheet(sample_images, tmp_path):
    out = tmp_path / "sheet.png"
    res = run("colormap", "preview", sorted(sample_images.iterdir())[0], "-o", out, "--json",
              "--max-size", "512")
    assert res.exit_code == 0, res.output
    counts = json.loads(res.stdout)["keypoints"]
    assert len(counts) == 24 and all(v > 0 for v in counts.values())
    sheet = read_image(out)
    assert sheet.shape[1] == 6 * 320 and sheet.shape[0] > 3 * 150


def test_real_subprocess_and_png_after_pycolmap(sample_images, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    proc = subprocess.run([sys.executable, "-m", "cmapsfm.cli", "enhance", str(sample_images),
                           "-w", str(tmp_path / "ws"), "--json"], capture_output=True, text=True,
                          env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["written"] == 4
    # zlib clash regression: PNG writing after pycolmap is imported must not abort.
    code = ("import cmapsfm.core.colmap, cv2, numpy as np, zlib;"
            "assert cv2.imwrite(%r, np.zeros((64, 64, 3), np.uint8));"
            "zlib.compress(b'x' * 1000); print('ok')") % str(tmp_path / "z.png")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


def test_select_colormap_json_in_parallel_and_single_image_error(sample_images, tmp_path):
    ws = tmp_path / "ws"
    out = run("select-colormap", sample_images, "-w", ws, "--json", "-j", "2", "--max-size", "400",
              "--candidates", "original,enhanced,bone,jet", "--seed", "5")
    assert out.exit_code == 0, out.output
    summary = json.loads(out.stdout)
    assert set(summary) == {"winner", "verdict", "ranking", "rounds", "seconds"}
    assert summary["rounds"] == 3 and summary["winner"] == summary["ranking"][0]["name"]
    assert [r["name"] for r in summary["ranking"]][-1] == "jet"
    record = json.loads((ws / "selection" / "ranking.json").read_text())
    assert record["options"]["seed"] == 5 and record["winner"] == summary["winner"]
    assert record["verdict"] == summary["verdict"] and summary["verdict"]
    assert "[select]" in (ws / "options.toml").read_text()

    single = tmp_path / "single"
    single.mkdir()
    (single / "a.jpg").write_bytes(next(sample_images.iterdir()).read_bytes())
    bad = run("select-colormap", single, "-w", tmp_path / "ws1")
    assert bad.exit_code == errors.BAD_INPUT
    assert "need at least 2 images to compare colormaps, found 1" in bad.stderr
    usage = run("select-colormap", "-w", ws, "--candidates", "bone,jett")
    assert usage.exit_code == errors.USAGE and "unknown colormap 'jett'" in usage.stderr


@pytest.mark.slow
def test_run_end_to_end_on_the_samples_then_resume(tmp_path):
    from conftest import SAMPLES

    config = tmp_path / "small.toml"
    config.write_text('[select]\nmax_size = 400\ncandidates = "original,enhanced,bone,jet"\n')
    ws = tmp_path / "ws"
    before = digest_tree(SAMPLES)
    out = run("run", SAMPLES, "-w", ws, "-c", config, "--max-image-size", "640", "--json")
    assert out.exit_code == 0, out.output
    summary = json.loads(out.stdout)
    assert set(summary) >= {"images", "registered_images", "models", "points3D",
                            "features_per_image", "inlier_matches", "mean_track_length",
                            "mean_reprojection_error", "seconds", "variant"}
    # The samples give one model of all 12 frames (no split for the repair to mend).
    assert summary["images"] == 12 and summary["models"] == [12]
    assert summary["registered_images"] == 12
    # Frames of one video share a camera; with a camera each, the model had 12 images but only
    # 45 points (see features.camera_groups).
    assert summary["points3D"] > 50 * summary["registered_images"]
    assert summary["variant"] == json.loads((ws / "selection/ranking.json").read_text())["winner"]
    assert (ws / "sparse/0/points3D.ply").exists() and (ws / "reports/report.md").exists()
    assert (ws / "logs/colmap.log").resolve().is_file()
    assert digest_tree(SAMPLES) == before

    again = run("reconstruct", "-w", ws, "--max-image-size", "640", "--json")
    assert again.exit_code == 0, again.output
    report = json.loads((ws / "reports/report.json").read_text())
    assert "mapping" not in report["stages"]  # resumed: the models were kept
    assert json.loads(again.stdout)["points3D"] == summary["points3D"]
