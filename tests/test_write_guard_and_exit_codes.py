"""Nothing lost: no path the tool writes or deletes can touch the inputs, and every failure is
filed under its exit code with one line saying what happened."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import ROOT, SAMPLES
from conftest import digest_tree as checksums

from cmapsfm.cli import main
from cmapsfm.core import errors
from cmapsfm.core.errors import InputError, WorkspaceError
from cmapsfm.core.ply import vertex_count
from cmapsfm.core.workspace import Ledger, Workspace, write_guard
from cmapsfm.image.imageio import write_image
from cmapsfm.model.groundtruth import load_ground_truth

ENV = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
FRAMES = sorted(SAMPLES.iterdir())


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def one_line(result) -> str:
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    return lines[0]


def photos(tmp_path: Path, count: int = 2) -> Path:
    folder = tmp_path / "photos"
    folder.mkdir()
    for src in FRAMES[:count]:
        shutil.copy2(src, folder / src.name)
    return folder


# -- one guard for every write -----------------------------------------------------------------
def test_guard_refuses_the_input_folder_what_is_inside_it_and_what_contains_it(tmp_path):
    inputs = tmp_path / "in" / "photos"
    inputs.mkdir(parents=True)
    (tmp_path / "out").mkdir()
    for path in (inputs, inputs / "a.jpg", inputs / "sub" / "b.png", tmp_path / "in", tmp_path):
        with pytest.raises(WorkspaceError, match="overlaps the input folder"):
            write_guard(path, inputs)
    assert write_guard(tmp_path / "out" / "a.jpg", inputs) == tmp_path / "out" / "a.jpg"
    assert write_guard(tmp_path / "in" / "other", inputs) == tmp_path / "in" / "other"
    (tmp_path / "out" / "link").symlink_to(inputs)  # a symlink is followed before comparing
    with pytest.raises(WorkspaceError):
        write_guard(tmp_path / "out" / "link" / "a.jpg", inputs)


def test_preview_never_overwrites_a_photo(tmp_path):
    folder = photos(tmp_path, 1)
    (folder / "sub").mkdir()
    image = folder / "sub" / "a.jpg"
    shutil.copy2(FRAMES[1], image)
    photo = folder / "b.jpg"
    shutil.copy2(FRAMES[2], photo)
    before = checksums(folder)
    refused = run("colormap", "preview", image, "-o", photo, "--no-count-keypoints")
    assert refused.exit_code == errors.WORKSPACE
    assert "refusing to overwrite a file cmapsfm did not write" in one_line(refused)
    inside = run("colormap", "preview", image, "-o", folder / "sub" / "sheet.png")
    assert inside.exit_code == errors.WORKSPACE and "overlaps the input folder" in one_line(inside)
    assert checksums(folder) == before
    sheet = tmp_path / "sheets" / "sheet.png"
    for _ in range(2):  # a sheet cmapsfm wrote may be written again
        assert run("colormap", "preview", image, "-o", sheet, "--no-count-keypoints"
                   ).exit_code == 0
    other = tmp_path / "elsewhere.jpg"
    shutil.copy2(FRAMES[3], other)
    assert run("colormap", "preview", image, "-o", other, "--no-count-keypoints").exit_code \
        == errors.WORKSPACE
    assert run("colormap", "preview", image, "-o", other, "--no-count-keypoints", "--force"
               ).exit_code == 0
    assert checksums(folder) == before


def test_input_folder_inside_what_the_workspace_writes_is_refused(tmp_path):
    ws = tmp_path / "ws"
    assert run("enhance", photos(tmp_path), "-w", ws).exit_code == 0
    before = checksums(ws / "enhanced")
    refused = run("enhance", ws / "enhanced", "-w", ws)
    assert refused.exit_code == errors.WORKSPACE and "enhanced" in one_line(refused)
    assert checksums(ws / "enhanced") == before
    dense_inputs = tmp_path / "ws2" / "dense" / "images"
    shutil.copytree(tmp_path / "photos", dense_inputs)
    before = checksums(dense_inputs)
    assert run("enhance", dense_inputs, "-w", tmp_path / "ws2").exit_code == errors.WORKSPACE
    assert checksums(dense_inputs) == before
    # a folder of its own inside the workspace is fine: nothing writes there
    mine = tmp_path / "ws3" / "photos"
    shutil.copytree(tmp_path / "photos", mine)
    assert run("enhance", mine, "-w", tmp_path / "ws3").exit_code == 0
    assert checksums(mine) == checksums(tmp_path / "photos")


def test_an_output_folder_linked_into_the_inputs_is_refused(tmp_path):
    folder = photos(tmp_path)
    ws = Workspace.create(tmp_path / "ws", folder)
    (ws.root / "enhanced").symlink_to(folder)
    before = checksums(folder)
    refused = run("enhance", "-w", ws.root, "-q")
    assert refused.exit_code == errors.WORKSPACE and "overlaps the input folder" in one_line(
        refused)
    assert checksums(folder) == before


# -- errors filed under their codes ------------------------------------------------------------
def test_compare_with_every_variant_failing_exits_5_with_a_line_each(tmp_path):
    noise = tmp_path / "noise"
    noise.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        write_image(noise / f"n{i}.png", rng.integers(0, 256, (240, 320, 3)).astype(np.uint8))
    result = run("compare", noise, "-w", tmp_path / "ws", "--variants", "original,enhanced",
                 "--max-image-size", "320", "--repair", "off", "-q")
    assert result.exit_code == errors.TOO_FEW_MATCHES
    lines = result.stderr.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("cmapsfm: error:"))
    assert "no variant could be reconstructed" in lines[start]
    assert [ln.split(":")[0].strip() for ln in lines[start + 1:]] == ["original", "enhanced"]


def test_user_files_colmap_would_choke_on_are_usage_or_input_errors(tmp_path):
    tree = tmp_path / "tree.bin"
    tree.write_bytes(np.random.default_rng(0).bytes(4096))
    bad_tree = run("reconstruct", photos(tmp_path), "-w", tmp_path / "ws", "--variant",
                   "original", "--max-image-size", "320", "--matcher", "vocabtree",
                   "--vocab-tree", tree, "-q")
    assert bad_tree.exit_code == errors.USAGE
    assert "not a vocabulary tree COLMAP 4 can read" in one_line(bad_tree)
    loop = run("reconstruct", "-w", tmp_path / "ws", "--loop-detection")
    assert loop.exit_code == errors.USAGE and "sequential" in one_line(loop)
    model = tmp_path / "gt"
    model.mkdir()
    for name in ("cameras.bin", "images.bin", "points3D.bin"):
        (model / name).write_bytes(b"\x07" * 64)
    with pytest.raises(InputError, match="not a readable COLMAP model"):
        load_ground_truth(model)
    par = tmp_path / "x_par.txt"
    par.write_text("1\nimg.png " + " ".join(["a"] * 21) + "\n")
    with pytest.raises(InputError, match="not a number"):
        load_ground_truth(par)
    ply = tmp_path / "fused.ply"
    ply.write_bytes(b"not a ply at all")
    with pytest.raises(WorkspaceError, match="not a PLY"):
        vertex_count(ply)
    with pytest.raises(WorkspaceError, match="cannot read"):
        vertex_count(tmp_path / "missing.ply")


def test_damaged_state_is_reported_not_read_as_empty(tmp_path):
    ws = tmp_path / "ws"
    args = ("reconstruct", photos(tmp_path, 4), "-w", ws, "--variant", "original",
            "--max-image-size", "320", "--repair", "off")
    first = run(*args)
    assert first.exit_code in (0, errors.TOO_FEW_MATCHES), first.stderr
    database = ws / "database.db"
    size = database.stat().st_size
    (ws / "state" / "reconstruct.json").write_text('{"features": {"variant"')
    damaged = run(*args, "-q")
    assert damaged.exit_code == errors.WORKSPACE
    assert "workspace state damaged" in one_line(damaged) and "reconstruct.json" in damaged.stderr
    assert database.stat().st_size == size  # not deleted as if nothing had been done
    ledger = Ledger(tmp_path / "l.jsonl")
    ledger.append([{"key": "a"}, {"key": "b"}])
    with open(ledger.path, "a") as f:
        f.write('{"key": "c", "tor')  # a torn last line is what a kill leaves: ignored
    assert set(ledger.load()) == {"a", "b"}
    ledger.path.write_text('{"key": "a"}\ngarbage\n{"key": "b"}\n')
    with pytest.raises(WorkspaceError, match="line 2 is not a record"):
        ledger.load()


def test_a_bug_is_exit_1_in_one_line_with_the_traceback_only_with_v(tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise ZeroDivisionError("deliberate")

    monkeypatch.setattr("cmapsfm.image.stages.enhance", broken)
    result = run("enhance", photos(tmp_path), "-w", tmp_path / "ws", "-q")
    assert result.exit_code == errors.INTERNAL
    assert one_line(result).startswith("cmapsfm: internal error: ZeroDivisionError: deliberate")
    verbose = run("enhance", "-w", tmp_path / "ws", "-v")
    assert verbose.exit_code == errors.INTERNAL and "Traceback" in verbose.stderr


@pytest.mark.slow
def test_sigint_exits_130_and_the_rerun_resumes(tmp_path):
    ws = tmp_path / "ws"
    # All 24 candidates: about 200 scores, so most are still to come at the first one.
    cmd = [sys.executable, "-m", "cmapsfm.cli", "select-colormap", str(SAMPLES), "-w", str(ws),
           "--max-size", "320", "-j", "2"]
    # As a terminal starts it: a shell without job control (a CI job run with `&`) starts its
    # children with SIGINT ignored, and Python then keeps it ignored, as it should.
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    ledger = ws / "state" / "select.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if ledger.exists() and ledger.read_text().count("\n") >= 1:  # one score recorded
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the selection finished before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C sends: the whole foreground group
    _, err = proc.communicate(timeout=120)
    # The run's own log says what it was doing when the signal came.
    assert proc.returncode == errors.INTERRUPTED, err.decode()[-3000:]
    assert err.decode().strip().splitlines()[-1] == \
        "cmapsfm: interrupted; rerun the same command to resume"
    scored = len(Ledger(ws / "state" / "select.jsonl").load())
    assert scored > 0
    done = subprocess.run(cmd + ["--json"], env=ENV, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    import json

    timing = json.loads((ws / "selection" / "ranking.json").read_text())["timing"]
    assert timing["pairs_reused"] >= scored


def test_a_closed_stdout_pipe_is_not_an_error():
    proc = subprocess.Popen([sys.executable, "-m", "cmapsfm.cli", "colormap", "list", "--json"],
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # like `| head -c0`: the reader is gone before anything is written
    err = proc.stderr.read()
    assert proc.wait() == 0 and err == b""


# -- a result is a usable model or an error ------------------------------------------------------
def _open_water(root: Path) -> Path:
    """12 frames that share almost nothing: 3 neighbouring views of the ray-cast test scene (a
    small cluster that can make a 3-image model) among 9 frames of unrelated noise (open water
    with sensor noise)."""
    from cmapsfm.testing import make_scene

    views, _, _ = make_scene(root / "scene", views=3, angles=[-6.0, 0.0, 6.0])
    rendered = sorted(views.iterdir())
    frames = root / "frames"
    frames.mkdir()
    rng = np.random.default_rng(1)
    for i in range(12):
        if i in (4, 5, 6):
            shutil.copy2(rendered[i - 4], frames / f"frame{i:02d}.png")
        else:
            water = rng.normal(110, 25, (480, 640, 3)).clip(0, 255).astype(np.uint8)
            write_image(frames / f"frame{i:02d}.png", water)
    return frames


@pytest.mark.slow
def test_a_set_that_cannot_make_a_model_is_exit_5_before_mapping(tmp_path):
    """3 of 12 frames share a view, every pair was matched: no mapping or repair can make a
    6-image model, so none runs, and the one line says why in numbers."""
    frames = _open_water(tmp_path)
    ws = tmp_path / "ws"
    start = time.monotonic()
    result = run("reconstruct", frames, "-w", ws, "--variant", "original",
                 "--max-image-size", "640", "-q")
    assert result.exit_code == errors.TOO_FEW_MATCHES, result.stderr
    line = one_line(result)
    assert "too few matches: not mapped, since the match graph's largest connected part has " \
        "3 of 12 images, fewer than a usable model needs (6), and every pair was matched" \
        in line, line
    assert not (ws / "sparse" / "0").exists()  # nothing passes for a result
    assert not (ws / "fragments").exists()  # the mapper never ran: it made not even a scrap
    assert time.monotonic() - start < 120


# -- --on-error on every command that reads images ----------------------------------------------
def _with_a_broken_frame(tmp_path: Path) -> Path:
    folder = photos(tmp_path, 4)
    data = FRAMES[5].read_bytes()
    (folder / "zz_broken.jpg").write_bytes(data[: len(data) // 3])  # a transfer cut short
    return folder


@pytest.mark.parametrize("command", [
    ("select-colormap", "--max-size", "320", "--candidates", "original,enhanced,pink"),
    pytest.param(("reconstruct", "--variant", "original", "--max-image-size", "640"),
                 marks=pytest.mark.slow),
])
def test_on_error_skip_goes_on_without_the_bad_image_and_still_exits_3(tmp_path, command):
    folder = _with_a_broken_frame(tmp_path)
    stop = run(command[0], folder, "-w", tmp_path / "stop", *command[1:], "-q")
    assert stop.exit_code == errors.BAD_INPUT
    assert "zz_broken.jpg: corrupt or truncated JPEG file" in one_line(stop)
    ws = tmp_path / "skip"
    skip = run(command[0], folder, "-w", ws, *command[1:], "--on-error", "skip")
    assert skip.exit_code == errors.BAD_INPUT, skip.stderr
    assert "skipped: " in skip.stderr and "zz_broken.jpg" in skip.stderr
    if command[0] == "select-colormap":
        ranking = json.loads((ws / "selection" / "ranking.json").read_text())
        assert ranking["images"] == 4
    else:
        report = json.loads((ws / "reports" / "report.json").read_text())
        assert report["images"] == 4 and list(report["unreadable"]) == ["zz_broken.jpg"]
        assert "**Left out:** zz_broken.jpg" in (ws / "reports" / "report.md").read_text()
