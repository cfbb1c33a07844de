"""The bad-input suite: each case with its exit code and message, inputs byte-identical after.

Every case builds its own input folder, runs a real command through the CLI and checks:
the exit code; for errors, a single line on stderr that names the file (or folder) and the
problem, with no traceback; and that no input file was changed, added or removed.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import SAMPLES
from PIL import Image

from cmapsfm.cli import main
from cmapsfm.core import errors
from cmapsfm.image.imageio import read_image

JPEGS = sorted(SAMPLES.glob("*.jpg"))


def snapshot(folder: Path) -> dict[str, str]:
    """Every entry below ``folder`` (links not followed): file digests, link targets, modes."""
    out = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            p = Path(root) / name
            rel = str(p.relative_to(folder))
            if p.is_symlink():
                out[rel] = "-> " + os.readlink(p)
            elif p.is_file():
                try:
                    out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
                except OSError as err:  # the unreadable-file case
                    out[rel] = f"unreadable {err.errno}"
                out[rel] += f" {p.stat().st_mode:o}"
    return out


def rng_image(shape, dtype=np.uint8, seed=0) -> np.ndarray:
    """Smooth random texture (compresses well, has SIFT features)."""
    rng = np.random.default_rng(seed)
    h, w = shape[:2]
    small = rng.random((h // 8 + 1, w // 8 + 1) + shape[2:]).astype(np.float32)
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    img = img if img.ndim == len(shape) else img[..., None]
    top = np.iinfo(dtype).max
    return (np.clip(img, 0, 1) * top).astype(dtype)


def samples(folder: Path, count: int = 2) -> None:
    for src in JPEGS[:count]:
        shutil.copy2(src, folder / src.name)


@dataclass
class Case:
    id: str
    build: Callable[[Path], None]     # fills the input folder
    command: tuple[str, ...]          # {images}, {ws}, {cfg} are filled in
    code: int
    message: str | None = None        # expected in the error line (errors only)
    check: Callable[[Path, Path, object], None] | None = None  # (images, ws, result) -> asserts


# -- builders ----------------------------------------------------------------------------------
def corrupt_jpeg(d):
    samples(d, 1)
    data = bytearray(JPEGS[0].read_bytes())
    data[4:600] = bytes(596)  # header segments gone; the SOI marker stays
    (d / "corrupt.jpg").write_bytes(bytes(data))


def truncated_jpeg(d):
    samples(d, 1)
    data = JPEGS[1].read_bytes()
    (d / "truncated.jpg").write_bytes(data[: len(data) * 3 // 4])  # decodable, bottom missing


def empty_file(d):
    samples(d, 1)
    (d / "empty.jpg").write_bytes(b"")


def text_as_jpeg(d):
    samples(d, 1)
    (d / "notes.jpg").write_text("dive log, site 4\n")


def unsupported_only(d):
    cv2.imwrite(str(d / "frame.bmp"), rng_image((64, 64, 3)))


def unsupported_among_good(d):
    samples(d, 2)
    cv2.imwrite(str(d / "frame.bmp"), rng_image((64, 64, 3)))


def truncated_png(d):
    samples(d, 1)
    ok, buf = cv2.imencode(".png", rng_image((200, 300, 3)))
    (d / "cut.png").write_bytes(buf.tobytes()[: len(buf) // 2])


def png16(d):
    cv2.imwrite(str(d / "deep.png"), rng_image((120, 160, 3), np.uint16))


def tiff16(d):
    cv2.imwrite(str(d / "deep.tif"), rng_image((120, 160, 3), np.uint16))


def gray(d):
    cv2.imwrite(str(d / "gray.jpg"), rng_image((120, 160, 1))[..., 0])


def rgba(d):
    img = rng_image((120, 160, 4))
    img[..., 3] = np.arange(160, dtype=np.uint8)[None, :]
    Image.fromarray(img, "RGBA").save(d / "alpha.png")


def palette(d):
    Image.fromarray(rng_image((120, 160, 3))).convert("P", palette=Image.ADAPTIVE).save(
        d / "palette.png")


def exif_rotated(d):
    im = Image.fromarray(rng_image((120, 160, 3)))
    exif = im.getexif()
    exif[0x0112] = 6  # "rotate 90 CW to display"
    im.save(d / "rotated.jpg", exif=exif, quality=95)


def mixed_sizes(d):
    samples(d, 1)
    cv2.imwrite(str(d / "small.jpg"), rng_image((240, 320, 3)))
    cv2.imwrite(str(d / "tall.png"), rng_image((400, 200, 3)))


def one_image(d):
    samples(d, 1)


def nothing(d):
    pass


def only_non_images(d):
    (d / "notes.txt").write_text("no pictures today\n")
    (d / "track.csv").write_text("t,x,y\n0,0,0\n")


def odd_names(d):
    shutil.copy2(JPEGS[0], d / "dive 04 frame.jpg")
    shutil.copy2(JPEGS[1], d / "épave_été_ß.jpg")


def case_twins(d):
    shutil.copy2(JPEGS[0], d / "IMG_0001.jpg")
    shutil.copy2(JPEGS[1], d / "img_0001.JPG")


def symlink_loop(d):
    samples(d, 2)
    (d / "sub").mkdir()
    (d / "sub" / "up").symlink_to("..", target_is_directory=True)  # a folder loop
    (d / "self.jpg").symlink_to("self.jpg")                           # a file loop


def unreadable(d):
    samples(d, 1)
    (d / "locked.jpg").symlink_to("/proc/self/mem")  # reading it fails with EIO, even for root


def no_shared_content(d):
    for i in range(4):
        noise = np.random.default_rng(i).integers(0, 256, (240, 320), np.uint8)
        cv2.imwrite(str(d / f"noise{i}.png"), cv2.GaussianBlur(noise, (0, 0), 1.5))


def huge(d):
    samples(d, 1)
    cv2.imwrite(str(d / "huge.jpg"), rng_image((8000, 12000, 3)), [cv2.IMWRITE_JPEG_QUALITY, 80])


def good_pair(d):
    samples(d, 2)


# -- checks ------------------------------------------------------------------------------------
def same_names_and_shapes(images, ws, result):
    for src in images.iterdir():
        if src.is_file() and not src.is_symlink():
            out = read_image(ws / "enhanced" / src.name)
            ref = read_image(src)
            assert out.shape == ref.shape and out.dtype == ref.dtype, src.name


def palette_becomes_rgb(images, ws, result):
    assert read_image(ws / "enhanced" / "palette.png").shape == (120, 160, 3)


def alpha_kept(images, ws, result):
    out = read_image(ws / "enhanced" / "alpha.png")
    np.testing.assert_array_equal(out[..., 3], read_image(images / "alpha.png")[..., 3])


def stored_pixels_not_rotated(images, ws, result):
    out = ws / "enhanced" / "rotated.jpg"
    assert read_image(out).shape == (120, 160, 3)  # as stored, like COLMAP
    assert Image.open(out).getexif()[0x0112] == 6  # orientation tag carried over


def json_counts(**expected):
    def check(images, ws, result):
        summary = json.loads(result.stdout)
        assert {k: summary[k] for k in expected} == expected, summary
    return check


def selected(images, ws, result):
    from cmapsfm.core.workspace import Workspace
    from cmapsfm.select.selection import read_ranking

    assert read_ranking(Workspace.open(ws))


CASES = [
    Case("corrupt_jpeg", corrupt_jpeg, ("enhance", "{images}", "-w", "{ws}"),
         errors.BAD_INPUT, "corrupt.jpg: corrupt or truncated JPEG file"),
    Case("truncated_jpeg", truncated_jpeg, ("enhance", "{images}", "-w", "{ws}"),
         errors.BAD_INPUT, "truncated.jpg: corrupt or truncated JPEG file"),
    Case("zero_bytes", empty_file, ("enhance", "{images}", "-w", "{ws}"),
         errors.BAD_INPUT, "empty.jpg: empty file (0 bytes)"),
    Case("text_named_jpg", text_as_jpeg, ("enhance", "{images}", "-w", "{ws}"),
         errors.BAD_INPUT, "notes.jpg: not a JPEG, PNG or TIFF image"),
    Case("unsupported_format_only", unsupported_only, ("enhance", "{images}", "-w", "{ws}"),
         errors.BAD_INPUT, "frame.bmp: unsupported format .bmp"),
    Case("unsupported_format_among_good", unsupported_among_good,
         ("enhance", "{images}", "-w", "{ws}"), errors.BAD_INPUT,
         "frame.bmp: unsupported format .bmp"),
    Case("truncated_png", truncated_png, ("enhance", "{images}", "-w", "{ws}"),
         errors.BAD_INPUT, "cut.png: corrupt or truncated PNG file"),
    Case("png_16bit", png16, ("enhance", "{images}", "-w", "{ws}"), errors.OK,
         check=same_names_and_shapes),
    Case("tiff_16bit", tiff16, ("enhance", "{images}", "-w", "{ws}"), errors.OK,
         check=same_names_and_shapes),
    Case("gray", gray, ("enhance", "{images}", "-w", "{ws}"), errors.OK,
         check=same_names_and_shapes),
    Case("rgba", rgba, ("enhance", "{images}", "-w", "{ws}"), errors.OK, check=alpha_kept),
    Case("palette_png", palette, ("enhance", "{images}", "-w", "{ws}"), errors.OK,
         check=palette_becomes_rgb),
    Case("exif_rotated", exif_rotated, ("enhance", "{images}", "-w", "{ws}"), errors.OK,
         check=stored_pixels_not_rotated),
    Case("mixed_sizes", mixed_sizes, ("enhance", "{images}", "-w", "{ws}"), errors.OK,
         check=same_names_and_shapes),
    Case("one_image_select", one_image, ("select-colormap", "{images}", "-w", "{ws}"),
         errors.BAD_INPUT, "need at least 2 images to compare colormaps, found 1"),
    Case("one_image_reconstruct", one_image,
         ("reconstruct", "{images}", "-w", "{ws}", "--variant", "original"),
         errors.BAD_INPUT, "need at least 2 images to reconstruct, found 1"),
    Case("empty_folder", nothing, ("enhance", "{images}", "-w", "{ws}"),
         errors.BAD_INPUT, "no JPEG, PNG or TIFF images found"),
    Case("only_non_images", only_non_images, ("enhance", "{images}", "-w", "{ws}"),
         errors.BAD_INPUT, "no JPEG, PNG or TIFF images found"),
    Case("spaces_and_non_ascii_names", odd_names, ("enhance", "{images}", "-w", "{ws}"),
         errors.OK, check=same_names_and_shapes),
    Case("names_differ_by_case", case_twins, ("enhance", "{images}", "-w", "{ws}"),
         errors.OK, check=same_names_and_shapes),  # two images where the workspace keeps both
    Case("symlink_loops", symlink_loop, ("enhance", "{images}", "-w", "{ws}"),
         errors.BAD_INPUT, "self.jpg: broken or looping symbolic link"),
    Case("unreadable_file", unreadable, ("enhance", "{images}", "-w", "{ws}"),
         errors.BAD_INPUT, "locked.jpg: cannot read"),
    Case("read_only_workspace", good_pair, ("enhance", "{images}", "-w", "/sys/cmapsfm-ws"),
         errors.WORKSPACE, "cannot create workspace"),
    Case("workspace_is_a_file", good_pair, ("enhance", "{images}", "-w", "{images}/../file"),
         errors.WORKSPACE, "file: cannot create workspace"),
    Case("workspace_is_input_folder", good_pair, ("enhance", "{images}", "-w", "{images}"),
         errors.WORKSPACE, "workspace is inside the input folder"),
    Case("workspace_inside_input_folder", good_pair,
         ("enhance", "{images}", "-w", "{images}/out"),
         errors.WORKSPACE, "workspace is inside the input folder"),
    Case("missing_input_folder", nothing, ("enhance", "{images}/nope", "-w", "{ws}"),
         errors.BAD_INPUT, "nope: input folder does not exist"),
    Case("no_shared_content", no_shared_content,
         ("reconstruct", "{images}", "-w", "{ws}", "--variant", "original",
          "--max-image-size", "320"),
         errors.TOO_FEW_MATCHES, "too few matches: "),
    Case("huge_image_select", huge,
         ("select-colormap", "{images}", "-w", "{ws}", "--max-size", "320", "--candidates",
          "original,enhanced,jet", "--jobs", "1"), errors.OK, check=selected),
    Case("unknown_config_key", good_pair, ("enhance", "{images}", "-w", "{ws}", "-c", "{cfg}"),
         errors.USAGE, "unknown option 'tiles'"),
    Case("unknown_colormap", good_pair,
         ("colormap", "apply", "{images}", "-w", "{ws}", "--maps", "jett"),
         errors.USAGE, "unknown colormap 'jett'"),
    Case("bad_environment_value", good_pair, ("enhance", "{images}", "-w", "{ws}"),
         errors.USAGE, "CMAPSFM_ENHANCE_CLAHE_TILES"),
]


#: Cases heavy enough for the slow suite (a 96 MP image).
SLOW_CASES = {"huge_image_select"}


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c.id in SLOW_CASES
                                  else c for c in CASES], ids=[c.id for c in CASES])
def test_bad_input(case: Case, tmp_path: Path):
    images = tmp_path / "input" / "images"
    images.mkdir(parents=True)
    case.build(images)
    (tmp_path / "input" / "file").write_text("a file where a folder should be\n")
    cfg = tmp_path / "config.toml"
    cfg.write_text("[enhance]\ntiles = 3\n")
    env = {"CMAPSFM_ENHANCE_CLAHE_TILES": "many"} if case.id == "bad_environment_value" else {}
    before = snapshot(tmp_path / "input")
    ws = tmp_path / "ws"
    argv = [a.format(images=images, ws=ws, cfg=cfg) for a in case.command]
    result = CliRunner().invoke(main, argv, env=env)
    assert result.exit_code == case.code, result.output
    if case.code != errors.OK:
        lines = result.stderr.strip().splitlines()
        assert "Traceback" not in result.output
        assert lines and lines[-1].startswith("cmapsfm: error: "), result.stderr
        assert case.message in lines[-1], lines[-1]
        errors_printed = [ln for ln in lines if ln.startswith("cmapsfm: error: ")]
        assert len(errors_printed) == 1, result.stderr
    if case.check:
        case.check(images, ws, result)
    assert snapshot(tmp_path / "input") == before


def test_skip_goes_past_bad_files_but_exits_3(tmp_path):
    """--on-error skip: the good images are written (a folder loop lists them once), each bad
    file is named on stderr, the JSON counts are true, and the exit code still says 3."""
    images = tmp_path / "images"
    images.mkdir()
    symlink_loop(images)
    empty_file(images)
    before = snapshot(images)
    result = CliRunner().invoke(main, ["enhance", str(images), "-w", str(tmp_path / "ws"),
                                       "--json", "--on-error", "skip"])
    assert result.exit_code == errors.BAD_INPUT, result.output
    summary = json.loads(result.stdout)
    assert (summary["written"], summary["failed"]) == (2, 2), summary
    assert sorted(p.name for p in (tmp_path / "ws" / "enhanced").iterdir()) == \
        sorted(p.name for p in JPEGS[:2])
    assert "self.jpg: broken or looping symbolic link" in result.stderr
    assert "empty.jpg: empty file (0 bytes)" in result.stderr
    assert snapshot(images) == before


def test_interrupted_previous_run_is_resumed_not_redone(tmp_path):
    """A killed run leaves a half-written temporary file and a torn ledger line: the rerun
    ignores both, keeps the finished outputs and does the rest."""
    images = tmp_path / "images"
    images.mkdir()
    samples(images, 3)
    before = snapshot(images)
    ws = tmp_path / "ws"
    runner = CliRunner()
    first = runner.invoke(main, ["enhance", str(images), "-w", str(ws), "--json"])
    assert first.exit_code == 0, first.output
    done = ws / "enhanced" / JPEGS[0].name
    stamp = done.stat().st_mtime_ns
    # What a SIGKILL in the middle of the second and third image leaves behind:
    (ws / "enhanced" / JPEGS[1].name).unlink()
    (ws / "enhanced" / JPEGS[2].name).unlink()
    (ws / "enhanced" / f".{JPEGS[1].name}.tmp-1234").write_bytes(b"\xff\xd8\xff half")
    ledger = ws / "state" / "enhance.jsonl"
    ledger.write_text(ledger.read_text() + '{"key": "' + JPEGS[2].name + '", "sig')
    again = runner.invoke(main, ["enhance", str(images), "-w", str(ws), "--json"])
    assert again.exit_code == 0, again.output
    summary = json.loads(again.stdout)
    assert summary["written"] == 2 and summary["skipped"] == 1
    assert done.stat().st_mtime_ns == stamp
    for src in JPEGS[:3]:
        assert read_image(ws / "enhanced" / src.name).shape == read_image(src).shape
    assert snapshot(images) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores file permissions")
def test_read_only_existing_workspace(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    samples(images, 2)
    ws = tmp_path / "ws"
    ws.mkdir()
    ws.chmod(0o500)
    try:
        result = CliRunner().invoke(main, ["enhance", str(images), "-w", str(ws)])
    finally:
        ws.chmod(0o700)
    assert result.exit_code == errors.WORKSPACE
    assert "not writable" in result.stderr


PEAK = ("def peak_kb():\n    for line in open('/proc/self/status'):\n"
        "        if line.startswith('VmHWM:'):\n            return int(line.split()[1])")


@pytest.mark.slow
def test_huge_image_memory_is_bounded_by_max_size(tmp_path):
    """select-colormap decodes a 96 MP JPEG at 1/8 scale: the run peaks within 100 MB of the
    same run on two ordinary frames, although the image's full RGB decode alone is 288 MB."""
    import subprocess
    import sys

    from conftest import ROOT

    # VmHWM, not ru_maxrss: a child inherits its parent's ru_maxrss across exec on Linux.
    code = ("import sys; from cmapsfm.cli import main; sys.argv[1:] = %r\n" + PEAK + "\n"
            "try:\n    main()\nexcept SystemExit as e:\n    print('peak', peak_kb(), e.code)")
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    peaks = {}
    for label, build in (("ordinary", lambda d: samples(d, 2)), ("huge", huge)):
        images = tmp_path / label
        images.mkdir()
        build(images)
        if label == "huge":
            shutil.copy2(JPEGS[1], images / JPEGS[1].name)
        args = ["select-colormap", str(images), "-w", str(tmp_path / f"ws-{label}"),
                "--max-size", "320", "--candidates", "original,enhanced,jet", "--jobs", "1", "-q"]
        proc = subprocess.run([sys.executable, "-c", code % args], capture_output=True,
                              text=True, env=env, timeout=300)
        last = proc.stdout.strip().splitlines()[-1].split()
        assert last[0] == "peak" and last[2] == "0", proc.stderr
        peaks[label] = int(last[1]) / 1024
    assert peaks["huge"] - peaks["ordinary"] < 100, peaks


def test_a_run_on_an_empty_folder_leaves_the_workspace_free_for_the_right_one(tmp_path):
    empty, right = tmp_path / "empty", tmp_path / "right"
    empty.mkdir()
    right.mkdir()
    shutil.copy2(sorted(SAMPLES.glob("*.jpg"))[0], right / "a.jpg")
    ws = tmp_path / "ws"
    failed = CliRunner().invoke(main, ["enhance", str(empty), "-w", str(ws)])
    assert failed.exit_code == errors.BAD_INPUT, failed.output
    assert not (ws / "workspace.json").exists()
    again = CliRunner().invoke(main, ["enhance", str(right), "-w", str(ws)])
    assert again.exit_code == errors.OK, again.output
