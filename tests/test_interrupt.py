"""SIGKILL each stage at a random point, rerun, and get what an uninterrupted run gives.

The whole process group is killed (workers too), as a batch scheduler or the OOM killer would.
The rerun must finish, must not redo finished work, and must leave no partial file that looks
finished. reconstruct's own kill tests are in test_reconstruct.py.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, SAMPLES

pytestmark = pytest.mark.slow

ENV = {**os.environ, "PYTHONPATH": str(ROOT / "src")}


def cli(*args) -> list[str]:
    return [sys.executable, "-m", "cmapsfm.cli", *map(str, args)]


def kill_part_way(cmd: list[str], seconds: float) -> bool:
    """Start ``cmd``, SIGKILL its process group after ``seconds``; True if it was still running."""
    proc = subprocess.Popen(cmd, start_new_session=True, env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    time.sleep(seconds)
    alive = proc.poll() is None
    if alive:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    return alive


def finish(cmd: list[str]) -> dict:
    done = subprocess.run(cmd + ["--json"], capture_output=True, text=True, env=ENV,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def digests(folder: Path, pattern: str = "*") -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.glob(pattern)) if p.is_file()}


def no_partial_files(ws: Path) -> None:
    assert not [p for p in ws.rglob("*") if ".tmp" in p.name], "a partial file was left"


@pytest.fixture(scope="module")
def many_images(tmp_path_factory) -> Path:
    """The 12 sample frames four times over (48 files): enough work to be killed part-way."""
    folder = tmp_path_factory.mktemp("many") / "images"
    folder.mkdir()
    for k in range(4):
        for src in sorted(SAMPLES.glob("*.jpg")):
            shutil.copy2(src, folder / f"copy{k}_{src.name}")
    return folder


@pytest.mark.parametrize("seed", [1, 2])
def test_killed_enhance_resumes_to_the_same_files(many_images, tmp_path, seed):
    reference = tmp_path / "reference"
    assert finish(cli("enhance", many_images, "-w", reference, "-j", "1"))["written"] == 48
    ws = tmp_path / "ws"
    cmd = cli("enhance", many_images, "-w", ws, "-j", "1")
    kill_part_way(cmd, random.Random(seed).uniform(1.5, 3.5))
    finished_before = digests(ws / "enhanced") if (ws / "enhanced").exists() else {}
    times = {n: (ws / "enhanced" / n).stat().st_mtime_ns for n in finished_before}
    summary = finish(cmd)
    assert summary["skipped"] >= len(finished_before) - 1  # at most the one being recorded
    assert summary["written"] + summary["skipped"] == 48
    redone = [n for n, t in times.items() if (ws / "enhanced" / n).stat().st_mtime_ns != t]
    assert len(redone) <= 1, redone
    assert digests(ws / "enhanced") == digests(reference / "enhanced")
    no_partial_files(ws)


def test_killed_select_colormap_resumes_to_the_same_ranking(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    for src in sorted(SAMPLES.glob("*.jpg"))[:5]:
        shutil.copy2(src, images / src.name)
    args = ["--max-size", "320", "--seed", "3", "-j", "2"]
    reference = finish(cli("select-colormap", images, "-w", tmp_path / "reference", *args))
    ws = tmp_path / "ws"
    cmd = cli("select-colormap", images, "-w", ws, *args)
    kill_part_way(cmd, random.Random(7).uniform(4.0, 8.0))
    ledger = ws / "state" / "select.jsonl"
    scored_before = len(ledger.read_text().splitlines()) if ledger.exists() else 0
    resumed = finish(cmd)
    assert resumed["winner"] == reference["winner"]
    assert resumed["ranking"] == reference["ranking"]
    assert resumed["rounds"] == reference["rounds"]
    # Pairs scored before the kill were kept, not scored again.
    lines = [json.loads(ln) for ln in ledger.read_text().splitlines() if ln.strip()]
    keys = [ln["key"] for ln in lines]
    assert len(keys) == len(set(keys)) and len(keys) >= scored_before
    no_partial_files(ws)


def test_killed_dense_resumes_to_the_same_cloud(tmp_path):
    from cmapsfm.core.workspace import Workspace
    from cmapsfm.dense.ply import vertex_count
    from cmapsfm.testing import make_scene

    images, model, _ = make_scene(tmp_path / "scene", width=640, height=480, views=6)
    workspaces = {}
    for name in ("reference", "ws"):
        ws = Workspace.create(tmp_path / name, images)
        shutil.copytree(model, ws.sparse_model_dir(0))
        workspaces[name] = ws
    args = ["--max-image-size", "640", "-j", "2"]
    reference = finish(cli("dense", "-w", workspaces["reference"].root, *args))
    cmd = cli("dense", "-w", workspaces["ws"].root, *args)
    kill_part_way(cmd, random.Random(5).uniform(3.0, 6.0))
    d = workspaces["ws"].dense_paths
    maps = d.stereo / "depth_maps"
    done_before = digests(maps) if maps.exists() else {}
    resumed = finish(cmd)
    assert resumed["depth_maps_skipped"] >= len(done_before)
    assert digests(maps) == digests(workspaces["reference"].dense_paths.stereo / "depth_maps")
    assert resumed["dense_points"] == reference["dense_points"] == vertex_count(d.fused)
    no_partial_files(workspaces["ws"].root)
