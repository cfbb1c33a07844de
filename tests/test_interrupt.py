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
from typing import Callable

import pytest
from conftest import ROOT, SAMPLES

from cmapsfm.core import errors

pytestmark = pytest.mark.slow

ENV = {**os.environ, "PYTHONPATH": str(ROOT / "src")}


def cli(*args) -> list[str]:
    return [sys.executable, "-m", "cmapsfm.cli", *map(str, args)]


def kill_when(cmd: list[str], ready: Callable[[], bool], delay: float,
              timeout: float = 300) -> None:
    """Start ``cmd``; once ``ready()`` (the stage has made its first output), wait ``delay``
    seconds and SIGKILL its whole process group (workers too), as a batch scheduler or the OOM
    killer would. Fails unless the kill landed on a running stage."""
    proc = subprocess.Popen(cmd, start_new_session=True, env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + timeout
    try:
        while not ready():
            assert proc.poll() is None, "the command ended before its first output"
            assert time.monotonic() < deadline, "no first output in time"
            time.sleep(0.02)
        time.sleep(delay)
        assert proc.poll() is None, "the command finished before the kill"
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL


def ledger_lines(path: Path) -> int:
    return path.read_text().count("\n") if path.exists() else 0


def finish(cmd: list[str]) -> dict:
    done = subprocess.run(cmd + ["--json"], capture_output=True, text=True, env=ENV,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def digests(folder: Path, pattern: str = "*") -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.glob(pattern)) if p.is_file() and not p.name.startswith(".")}


def no_partial_files(ws: Path) -> None:
    assert not [p for p in ws.rglob("*") if ".tmp" in p.name], "a partial file was left"


#: Runs per kill point, each with its own seeded delay after the stage's first output: one in
#: the suite (CI's time), more with ``CMAPSFM_KILL_RUNS=N`` for a soak run.
SEEDS = list(range(1, 1 + int(os.environ.get("CMAPSFM_KILL_RUNS", "1"))))


@pytest.fixture(scope="module")
def many_images(tmp_path_factory) -> Path:
    """The 12 sample frames four times over (48 files): enough work to be killed part-way."""
    folder = tmp_path_factory.mktemp("many") / "images"
    folder.mkdir()
    for k in range(4):
        for src in sorted(SAMPLES.glob("*.jpg")):
            shutil.copy2(src, folder / f"copy{k}_{src.name}")
    return folder


@pytest.mark.parametrize("seed", SEEDS)
def test_killed_enhance_resumes_to_the_same_files(many_images, tmp_path, seed):
    reference = tmp_path / "reference"
    assert finish(cli("enhance", many_images, "-w", reference, "-j", "1"))["written"] == 48
    ws = tmp_path / "ws"
    cmd = cli("enhance", many_images, "-w", ws, "-j", "1")
    ledger = ws / "state" / "enhance.jsonl"
    # 48 frames take about 1.5 s: a kill within 0.4 s of the first lands mid-stage
    kill_when(cmd, lambda: ledger_lines(ledger) >= 1, random.Random(seed).uniform(0.0, 0.4))
    finished_before = digests(ws / "enhanced") if (ws / "enhanced").exists() else {}
    assert 1 <= len(finished_before) < 48  # killed mid-stage
    times = {n: (ws / "enhanced" / n).stat().st_mtime_ns for n in finished_before}
    summary = finish(cmd)
    assert summary["written"] >= 1
    assert summary["skipped"] >= len(finished_before) - 1  # at most the one being recorded
    assert summary["written"] + summary["skipped"] == 48
    redone = [n for n, t in times.items() if (ws / "enhanced" / n).stat().st_mtime_ns != t]
    assert len(redone) <= 1, redone
    assert digests(ws / "enhanced") == digests(reference / "enhanced")
    no_partial_files(ws)


@pytest.mark.parametrize("seed", SEEDS)
def test_killed_select_colormap_resumes_to_the_same_ranking(tmp_path, seed):
    images = tmp_path / "images"
    images.mkdir()
    for src in sorted(SAMPLES.glob("*.jpg"))[:5]:
        shutil.copy2(src, images / src.name)
    args = ["--max-size", "320", "--seed", "3", "-j", "2"]
    reference = finish(cli("select-colormap", images, "-w", tmp_path / "reference", *args))
    ws = tmp_path / "ws"
    cmd = cli("select-colormap", images, "-w", ws, *args)
    ledger = ws / "state" / "select.jsonl"
    kill_when(cmd, lambda: ledger_lines(ledger) >= 1, random.Random(seed).uniform(0.0, 1.0))
    scored_before = ledger_lines(ledger)
    assert not (ws / "selection" / "ranking.json").exists()  # killed mid-stage
    resumed = finish(cmd)
    assert resumed["winner"] == reference["winner"]
    assert resumed["ranking"] == reference["ranking"]
    assert resumed["rounds"] == reference["rounds"]
    # Pairs scored before the kill were kept, not scored again.
    lines = [json.loads(ln) for ln in ledger.read_text().splitlines() if ln.strip()]
    keys = [ln["key"] for ln in lines]
    assert len(keys) == len(set(keys)) and len(keys) >= scored_before
    no_partial_files(ws)


@pytest.mark.parametrize("seed", SEEDS)
def test_killed_dense_resumes_to_the_same_cloud(tmp_path, seed):
    from cmapsfm.core.ply import vertex_count
    from cmapsfm.core.workspace import Workspace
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
    d = workspaces["ws"].dense_paths
    maps = d.stereo / "depth_maps"
    kill_when(cmd, lambda: maps.exists() and any(maps.glob("*.bin")),
              random.Random(seed).uniform(0.0, 0.6))
    done_before = digests(maps, "*.bin")
    assert 1 <= len(done_before) and not d.fused.exists()  # killed mid-stage
    resumed = finish(cmd)
    assert resumed["depth_maps_skipped"] >= len(done_before)
    assert digests(maps) == digests(workspaces["reference"].dense_paths.stereo / "depth_maps")
    assert resumed["dense_points"] == reference["dense_points"] == vertex_count(d.fused)
    no_partial_files(workspaces["ws"].root)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """10 rendered views of pycolmap's synthetic scene, and their reconstruction in one run."""
    from cmapsfm.core.colmap import pycolmap

    root = tmp_path_factory.mktemp("rendered")
    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs, options.num_cameras_per_rig, options.num_frames_per_rig = 1, 1, 10
    truth = pycolmap.synthesize_dataset(options)
    (root / "images").mkdir()
    pycolmap.synthesize_images(pycolmap.SyntheticImageOptions(), truth, root / "images")
    args = ["--variant", "original", "--max-image-size", "1024", "-j", "2", "-q"]
    reference = finish(cli("reconstruct", root / "images", "-w", root / "reference", *args))
    return root / "images", args, reference


def _recorded(ws: Path, step: str) -> Callable[[], bool]:
    state = ws / "state" / "reconstruct.json"

    def ready() -> bool:
        try:
            return step in json.loads(state.read_text())
        except (OSError, ValueError):
            return False

    return ready


#: Where reconstruct is killed: while extracting (the database exists), while matching (the
#: features are recorded), while mapping (the matches are recorded).
KILL_POINTS = {"features": lambda ws: (lambda: (ws / "database.db").exists()),
               "matching": lambda ws: _recorded(ws, "features"),
               "mapping": lambda ws: _recorded(ws, "matching")}


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("point", list(KILL_POINTS))
def test_killed_reconstruct_resumes_to_the_same_model(rendered, tmp_path, point, seed):
    images, args, reference = rendered
    ws = tmp_path / "ws"
    cmd = cli("reconstruct", images, "-w", ws, *args)
    offset = list(KILL_POINTS).index(point)  # each point its own delay, also with one run
    kill_when(cmd, KILL_POINTS[point](ws), random.Random(seed + offset).uniform(0.0, 0.3))
    assert not (ws / "reports" / "report.json").exists()  # killed mid-stage
    got = finish(cmd)
    for key in ("images", "registered_images", "features_per_image"):
        assert got[key] == reference[key], key
    # COLMAP seeds RANSAC once per verifier thread, not per pair: pairs verified after the
    # resume draw other samples than in one run, so a few inliers and the points triangulated
    # from them may differ (measured: 1 in 6,986; on a loaded 2-core CI machine 62 in 7,978,
    # a re-verified pair settling on another geometry). Losing a pair's matches would cost
    # more: 45 pairs hold about 2.2% of the inliers each.
    for key in ("inlier_matches", "points3D"):
        assert abs(got[key] - reference[key]) <= 0.015 * reference[key], key
    no_partial_files(ws)


def test_sigterm_to_the_main_process_alone_stops_its_workers(tmp_path):
    """``kill PID`` (not the process group): the run unwinds as on Ctrl-C, its worker
    processes end with it, and it exits 143; a rerun finishes what was left."""
    import psutil

    images = tmp_path / "images"
    images.mkdir()
    frames = sorted(SAMPLES.glob("*.jpg"))
    for k in range(48):
        shutil.copy2(frames[k % len(frames)], images / f"f{k:03d}.jpg")
    cmd = cli("enhance", images, "-w", tmp_path / "ws", "-j", "2", "-q")
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=ENV)
    main = psutil.Process(proc.pid)
    for _ in range(600):  # until both workers run
        workers = [c for c in main.children(recursive=True) if c.status() != "zombie"]
        if len(workers) >= 3:  # the forkserver and its two workers
            break
        time.sleep(0.05)
    else:
        proc.kill()
        pytest.fail("no workers started")
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=60)
        _, alive = psutil.wait_procs(workers, timeout=15)
    finally:  # a failed run must not leave its processes behind
        if proc.poll() is None:
            proc.kill()
        for worker in workers:
            if worker.is_running() and worker.status() != "zombie":
                worker.kill()
    assert proc.returncode == errors.TERMINATED, err
    assert "terminated; rerun the same command to resume" in err
    assert not alive, [p.pid for p in alive]
    again = subprocess.run(cmd[:-1] + ["--json"], capture_output=True, text=True, timeout=300,
                           env=ENV)
    assert again.returncode == 0, again.stderr
    summary = json.loads(again.stdout)
    assert summary["written"] + summary["skipped"] == 48 and summary["failed"] == 0
    assert len(list((tmp_path / "ws" / "enhanced").glob("*.jpg"))) == 48


def test_ctrl_c_to_the_process_group_is_one_clean_line_and_no_worker_traceback(tmp_path):
    """A terminal's Ctrl-C reaches every process of the group: the workers leave it to the
    main process, which stops them and says one line (exit 130)."""
    import psutil

    images = tmp_path / "images"
    images.mkdir()
    frames = sorted(SAMPLES.glob("*.jpg"))
    for k in range(400):  # seconds of work: the signal must land while it runs
        shutil.copy2(frames[k % len(frames)], images / f"f{k:03d}.jpg")
    # A shell's background job (a CI script, nohup) ignores SIGINT, and a child inherits that:
    # give the run a terminal's default, as a user's Ctrl-C meets it.
    proc = subprocess.Popen(cli("enhance", images, "-w", tmp_path / "ws", "-j", "2", "-q"),
                            stderr=subprocess.PIPE, text=True, env=ENV, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    main = psutil.Process(proc.pid)
    for _ in range(600):
        workers = [c for c in main.children(recursive=True) if c.status() != "zombie"]
        if len(workers) >= 3 and list((tmp_path / "ws").glob("enhanced/*.jpg")):
            break
        time.sleep(0.05)
    else:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("no workers at work")
    done = len(list((tmp_path / "ws").glob("enhanced/*.jpg")))
    assert proc.poll() is None and done < 200, f"{done} of 400 done before the signal"
    os.killpg(proc.pid, signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=60)
        _, alive = psutil.wait_procs(workers, timeout=15)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == errors.INTERRUPTED, err
    assert err.strip() == "cmapsfm: interrupted; rerun the same command to resume", err
    assert not alive, [p.pid for p in alive]


def test_sigkill_to_the_main_process_alone_leaves_no_worker_behind(tmp_path):
    """The main process SIGKILLed alone (the OOM killer picks one process): it cannot stop its
    pool, so the workers, the forkserver and its resource tracker must end by themselves."""
    import psutil

    images = tmp_path / "images"
    images.mkdir()
    frames = sorted(SAMPLES.glob("*.jpg"))
    for k in range(48):
        shutil.copy2(frames[k % len(frames)], images / f"f{k:03d}.jpg")
    proc = subprocess.Popen(cli("enhance", images, "-w", tmp_path / "ws", "-j", "2", "-q"),
                            stderr=subprocess.DEVNULL, env=ENV)
    main = psutil.Process(proc.pid)
    for _ in range(600):
        helpers = [c for c in main.children(recursive=True) if c.status() != "zombie"]
        if len(helpers) >= 4:  # the resource tracker, the forkserver and its two workers
            break
        time.sleep(0.05)
    else:
        proc.kill()
        pytest.fail("no workers started")
    proc.kill()
    try:
        assert proc.wait(timeout=30) == -signal.SIGKILL  # the kill landed
        _, alive = psutil.wait_procs(helpers, timeout=20)
    finally:
        for helper in helpers:
            if helper.is_running() and helper.status() != "zombie":
                helper.kill()
    assert not alive, [(p.pid, p.cmdline()[-1][:60]) for p in alive]


def test_sigterm_while_pycolmap_loads_ends_the_process_without_a_crash_trace():
    """pycolmap installs glog's crash handler as it loads; SIGTERM in that window once hung a
    worker in the handler (it is not async-signal safe) and so the run that stopped it. Sweep
    the signal over the import: every process ends by SIGTERM, at once, with no crash trace."""
    code = "import cmapsfm.core.colmap\nimport time\ntime.sleep(60)"
    start = time.monotonic()
    subprocess.run([sys.executable, "-c", code.split("\n")[0]], env=ENV, check=True)
    load = time.monotonic() - start
    for k in range(40):
        proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE,
                                text=True, env=ENV)
        time.sleep(load * 1.2 * k / 40)
        proc.send_signal(signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            pytest.fail(f"hung after SIGTERM {load * 1.2 * k / 40:.3f} s into its start")
        assert proc.returncode == -signal.SIGTERM, err
        assert "SIGTERM" not in err, err
