"""The executor seam: a local pool and Dask (a LocalCluster, and a real scheduler + worker pair
on loopback) give the same outputs; bad input, lost workers and reruns behave as locally."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, SAMPLES, digest_tree

from cmapsfm.core import errors
from cmapsfm.core.colmap import pycolmap
from cmapsfm.core.errors import ClusterError, InputError
from cmapsfm.core.executor import IN_FLIGHT_PER_WORKER, DaskExecutor, LocalExecutor
from cmapsfm.core.options import (
    EnhanceOptions,
    ExecutorOptions,
    ReconstructOptions,
    SelectOptions,
)
from cmapsfm.core.workspace import Workspace
from cmapsfm.image.stages import enhance
from cmapsfm.match.matching import batches, walk_order
from cmapsfm.select.selection import select_colormap
from cmapsfm.sfm.reconstruct import build_model

SELECT = dict(candidates="original,enhanced,jet,bone,pink", max_size=512, max_features=2048,
              seed=3)
RECONSTRUCT = ReconstructOptions(max_image_size=640, max_features=4096, repair="off")


@pytest.fixture(scope="module")
def cluster():
    """A Dask LocalCluster of 2 single-thread worker processes, shared by the module."""
    with DaskExecutor("", jobs=2, timeout=60) as executor:
        yield executor


# -- the pieces ----------------------------------------------------------------------------------
class _Square:
    def __call__(self, x: int) -> int:
        if x < 0:
            raise InputError("negative", f"item{x}")
        if x == 99:
            raise RuntimeError("a bug")
        return x * x


@pytest.mark.parametrize("jobs", [1, 2])
def test_local_executor_returns_every_outcome_and_user_errors(jobs):
    with LocalExecutor(jobs) as ex:
        outcomes = sorted(ex.map(_Square(), [3, -1, 4, 0]), key=lambda o: o.index)
        assert [o.value for o in outcomes] == [9, None, 16, 0]
        assert isinstance(outcomes[1].error, InputError)
        assert str(outcomes[1].error) == "item-1: negative"
        with pytest.raises(InputError, match="item-1: negative"):
            outcomes[1].get()
        with pytest.raises(RuntimeError, match="a bug"):  # not a user error: raised
            list(ex.map(_Square(), [1, 99, 2]))
        assert sorted(o.value for o in ex.map(_Square(), [5, 6])) == [25, 36]  # still usable


def test_dask_executor_returns_every_outcome_and_user_errors(cluster):
    outcomes = sorted(cluster.map(_Square(), [3, -1, 4, 0]), key=lambda o: o.index)
    assert [o.value for o in outcomes] == [9, None, 16, 0]
    assert str(outcomes[1].error) == "item-1: negative"
    assert cluster.workers == 2


def _reads_items_lazily(executor) -> None:
    produced = []

    def items():
        for i in range(40):
            produced.append(i)
            yield i

    outcomes = executor.map(_Square(), items())
    first = next(outcomes)
    # Only a window of items exists before the first result (a matching batch is megabytes).
    assert len(produced) <= IN_FLIGHT_PER_WORKER * executor.workers + 1
    values = [first.value] + [o.value for o in outcomes]
    assert sorted(values) == [i * i for i in range(40)]


def test_local_executor_reads_items_lazily():
    with LocalExecutor(2) as ex:
        _reads_items_lazily(ex)


def test_dask_executor_reads_items_lazily(cluster):
    _reads_items_lazily(cluster)


class _DieOnce:
    """Kills its worker process the first time (a lost worker), then answers."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __call__(self, x: int) -> int:
        if not self.marker.exists():
            self.marker.write_text(str(os.getpid()))
            os._exit(1)
        return x + 1


def test_dask_retries_a_task_whose_worker_died(cluster, tmp_path):
    marker = tmp_path / "died"
    outcomes = list(cluster.map(_DieOnce(marker), [41]))
    assert marker.exists(), "the task never ran"
    assert [o.value for o in outcomes] == [42]
    cluster.client.wait_for_workers(2, timeout=60)  # the nanny brought the worker back


def test_batches_cover_each_pair_once_in_bounded_tiles():
    ids = list(range(1, 31))
    pairs = list(combinations(ids, 2))
    for tile in (0, 4, 8):
        cut = batches(pairs, tile)
        flat = [p for b in cut for p in b]
        assert sorted(flat) == sorted(pairs) and len(flat) == len(pairs)
        side = tile or 8  # 30 images: a quarter is 8 (the minimum)
        for b in cut:
            assert len(b) <= side * side
            assert len({i for p in b for i in p}) <= 2 * side
        assert batches(pairs, tile) == cut  # the same cut every time
    sequential = [(i, j) for i in ids for j in ids if 0 < j - i <= 3]
    assert sorted(p for b in batches(sequential) for p in b) == sorted(sequential)


def test_a_chain_of_pairs_at_one_step_shares_its_batches():
    """The pairs at +8 of a 220-frame sequence are 8 chains (0, 8, 16, ...): cut along the
    chains, a batch's images are about as many as its pairs; in name order, twice as many."""
    pairs = [(i, i + 8) for i in range(212)]
    cut = batches(pairs)
    images = sum(len({i for p in b for i in p}) for b in cut)
    assert sorted(p for b in cut for p in b) == pairs
    assert images < 1.1 * len(pairs)
    assert walk_order([(1, 9), (9, 17), (2, 10)]) == [1, 9, 17, 2, 10]
    assert walk_order([(i, i + 1) for i in range(5)]) == list(range(6))  # a band: name order


def test_executor_options_come_from_config_and_environment(tmp_path):
    from cmapsfm.core.options import load_config, resolve

    cfg = tmp_path / "c.toml"
    cfg.write_text('[executor]\nkind = "dask"\nscheduler = "tcp://10.0.0.1:8786"\n')
    opts = resolve("executor", load_config(cfg), environ={"CMAPSFM_EXECUTOR_RETRIES": "4"})
    assert opts == ExecutorOptions(kind="dask", scheduler="tcp://10.0.0.1:8786", retries=4)
    with pytest.raises(errors.OptionsError, match="kind"):
        resolve("executor", {"executor": {"kind": "slurm"}})


# -- stages: Dask gives what the local pool gives -----------------------------------------------
def test_enhance_on_dask_equals_local_and_resumes(cluster, sample_images, tmp_path):
    before = digest_tree(sample_images)
    local = Workspace.create(tmp_path / "local", sample_images)
    on_dask = Workspace.create(tmp_path / "dask", sample_images)
    enhance(local, EnhanceOptions())
    result = enhance(on_dask, EnhanceOptions(), executor=cluster)
    assert result.written == 4
    assert digest_tree(on_dask.enhanced_dir) == digest_tree(local.enhanced_dir)
    again = enhance(on_dask, EnhanceOptions(), executor=cluster)
    assert (again.written, again.skipped) == (0, 4)
    assert digest_tree(sample_images) == before


def test_bad_image_on_dask_is_reported_like_locally(cluster, sample_images, tmp_path):
    (sample_images / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    local = enhance(Workspace.create(tmp_path / "local", sample_images),
                    EnhanceOptions(), on_error="skip")
    ws = Workspace.create(tmp_path / "dask", sample_images)
    skipped = enhance(ws, EnhanceOptions(), on_error="skip", executor=cluster)
    assert skipped.failures == local.failures and list(skipped.failures) == ["broken.jpg"]
    assert skipped.written == 4
    with pytest.raises(InputError, match="broken.jpg"):
        enhance(Workspace.create(tmp_path / "fail", sample_images), EnhanceOptions(),
                executor=cluster)


@pytest.mark.slow
def test_select_colormap_on_dask_equals_local(cluster, sample_images, tmp_path):
    opts = SelectOptions(**SELECT)
    local = select_colormap(Workspace.create(tmp_path / "local", sample_images), opts)
    on_dask = select_colormap(Workspace.create(tmp_path / "dask", sample_images), opts,
                              executor=cluster)
    assert on_dask.ranking == local.ranking
    assert [t.to_dict() for t in on_dask.tournaments] == [t.to_dict() for t in local.tournaments]


def _database_content(database: Path) -> dict:
    with pycolmap.Database.open(str(database)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        keypoints = {n: db.read_keypoints(i) for n, i in ids.items()}
        inliers = {(a, b): len(db.read_two_view_geometry(ids[a], ids[b]).inlier_matches)
                   for a, b in combinations(sorted(ids), 2)
                   if db.exists_two_view_geometry(ids[a], ids[b])}
        matches = {(a, b): db.read_matches(ids[a], ids[b]).tolist()
                   for a, b in combinations(sorted(ids), 2)
                   if db.exists_matches(ids[a], ids[b])}
    return {"keypoints": keypoints, "inliers": inliers, "matches": matches}


@pytest.mark.slow
def test_reconstruct_on_dask_has_the_same_features_and_matches(cluster, tmp_path):
    # All 12 sample frames: on 4 of them COLMAP's mapper sometimes builds no model at all.
    local = Workspace.create(tmp_path / "local", SAMPLES)
    on_dask = Workspace.create(tmp_path / "dask", SAMPLES)
    opts = RECONSTRUCT
    a = build_model(local, "enhanced", opts, enhance_opts=EnhanceOptions())
    b = build_model(on_dask, "enhanced", opts, enhance_opts=EnhanceOptions(),
                    executor=cluster)
    da, db = (_database_content(ws.database_path) for ws in (local, on_dask))
    assert da["keypoints"].keys() == db["keypoints"].keys()
    for name in da["keypoints"]:
        np.testing.assert_array_equal(da["keypoints"][name], db["keypoints"][name])
    assert da["matches"] == db["matches"] and len(da["matches"]) == 66
    assert da["inliers"] == db["inliers"] and min(da["inliers"].values()) > 100
    # The models themselves may differ: COLMAP's multi-threaded mapper is not repeatable from
    # run to run (measured on one database: 7,339 then 7,333 points).
    assert min(a.report.registered_images, b.report.registered_images) >= 10


# -- the command line with a real scheduler and worker ------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class RealCluster:
    address: str
    worker_log: Path
    procs: list  # scheduler, worker; each leads a process group of its own

    def stop(self) -> None:
        """SIGTERM every process of the worker, then of the scheduler, as SLURM ends a job."""
        for p in reversed(self.procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait()


@pytest.fixture
def real_cluster(tmp_path):
    """``dask scheduler`` and ``dask worker`` processes on loopback (the worker preloads
    cmapsfm.core.colmap, as docs/scale-out.md says)."""
    cluster = _start_cluster(tmp_path / "cluster-logs")
    try:
        yield cluster
    finally:
        cluster.stop()


def _start_cluster(logs: Path) -> RealCluster:
    dask = Path(sys.executable).with_name("dask")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs.mkdir()
    procs = [subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port",
                               str(port), "--no-dashboard"], start_new_session=True,
                              stdout=open(logs / "scheduler.log", "w"), stderr=subprocess.STDOUT)]
    procs.append(subprocess.Popen([str(dask), "worker", address, "--nworkers", "2",
                                   "--nthreads", "1", "--no-dashboard",
                                   "--preload", "cmapsfm.core.colmap"], start_new_session=True,
                                  stdout=open(logs / "worker.log", "w"),
                                  stderr=subprocess.STDOUT))
    return RealCluster(address, logs / "worker.log", procs)


def _cmapsfm(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cmapsfm.cli", *args], capture_output=True,
                          text=True, cwd=ROOT, env={**os.environ, **(env or {})}, timeout=900)


@pytest.mark.slow
def test_run_through_a_real_scheduler_and_worker(real_cluster, tmp_path):
    sample_images = SAMPLES
    config = tmp_path / "cmapsfm.toml"
    config.write_text(
        "[select]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in SELECT.items()) +
        "[reconstruct]\nmax_image_size = 640\nmax_features = 4096\n")
    ws = tmp_path / "ws"
    done = _cmapsfm("run", str(sample_images), "-w", str(ws), "-c", str(config), "--json",
                    "--executor", "dask", "--scheduler", real_cluster.address)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["registered_images"] >= 10 and len(summary["models"]) == 1
    assert (ws / "enhanced").is_dir() and len(list((ws / "enhanced").iterdir())) == 12
    saved = (ws / "options.toml").read_text()
    assert f'scheduler = "{real_cluster.address}"' in saved and 'kind = "dask"' in saved

    local = _cmapsfm("select-colormap", str(sample_images), "-w", str(tmp_path / "local"),
                     "-c", str(config), "--json")
    assert json.loads(local.stdout)["ranking"] == summary_ranking(ws)
    # SIGTERM to every worker process: they shut down cleanly, with no glog "crash" trace.
    real_cluster.stop()
    log = real_cluster.worker_log.read_text()
    assert "End worker" in log and "stack trace" not in log, log[-2000:]


def _worker_processes(cluster: RealCluster) -> list:
    """The Dask worker processes the ``dask worker`` command's nannies keep running."""
    import psutil

    return [c for c in psutil.Process(cluster.procs[1].pid).children(recursive=True)
            if c.status() != "zombie" and "spawn" in " ".join(c.cmdline())]


def _kill_one_worker(cluster: RealCluster, killed: list) -> None:
    import psutil

    worker = _worker_processes(cluster)[0]
    worker.kill()
    psutil.wait_procs([worker], timeout=10)
    killed.append(worker.pid)


def _reconstruct_acting_on(args: list[str], acts: dict[str, object], delay: float = 0.5
                           ) -> tuple[subprocess.CompletedProcess, list[str]]:
    """``cmapsfm reconstruct ARGS``; ``delay`` s after a stderr line holding a key of
    ``acts`` (a stage starting), call its value once."""
    import threading

    proc = subprocess.Popen([sys.executable, "-m", "cmapsfm.cli", "reconstruct", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    lines, timers = [], []
    for line in proc.stderr:
        lines.append(line)
        for key in [k for k in acts if k in line]:
            timers.append(threading.Timer(delay, acts.pop(key)))
            timers[-1].start()
    out = proc.stdout.read()
    proc.wait(timeout=600)
    for t in timers:
        t.join()
    assert not acts, f"never saw {list(acts)}"
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, "".join(lines)), lines


FAULT_CONFIG = "[reconstruct]\nmax_features = 4096\nrepair = \"off\"\n"


@pytest.fixture(scope="module")
def plot40(tmp_path_factory):
    """40 simulated frames of a reef plot: more images than one matching tile holds, so the
    pairs are matched on the workers too."""
    out = tmp_path_factory.mktemp("plot40") / "plot"
    made = _cmapsfm("simulate", "-o", str(out), "--frames", "40", "--width", "480",
                    "--height", "270", "--textures", str(SAMPLES), "--seed", "2", "-q")
    assert made.returncode == 0, made.stderr
    return out / "images"


@pytest.mark.slow
def test_workers_killed_during_extraction_and_matching_change_nothing(real_cluster, plot40,
                                                                      tmp_path):
    """A Dask worker SIGKILLed while features are extracted, another while pairs are matched:
    their tasks run again elsewhere, and the database holds the features and matches of a run
    without faults."""
    config = tmp_path / "cmapsfm.toml"
    config.write_text(FAULT_CONFIG)
    common = ["--variant", "original", "-c", str(config), "--json"]
    reference = _cmapsfm("reconstruct", str(plot40), "-w", str(tmp_path / "local"), *common)
    assert reference.returncode == 0, reference.stderr
    killed: list[int] = []
    done, _ = _reconstruct_acting_on(
        [str(plot40), "-w", str(tmp_path / "dask"), *common, "--executor", "dask",
         "--scheduler", real_cluster.address],
        {"features: started": lambda: _kill_one_worker(real_cluster, killed),
         "matching: started": lambda: _kill_one_worker(real_cluster, killed)})
    assert done.returncode == 0, done.stderr
    assert len(killed) == 2 and len(set(killed)) == 2  # both kills landed, on two processes
    a, b = (_database_content(tmp_path / w / "database.db") for w in ("local", "dask"))
    assert a["keypoints"].keys() == b["keypoints"].keys()
    for name in a["keypoints"]:
        np.testing.assert_array_equal(a["keypoints"][name], b["keypoints"][name])
    assert a["matches"] == b["matches"] and a["inliers"] == b["inliers"]
    got, want = json.loads(done.stdout), json.loads(reference.stdout)
    assert got["registered_images"] == want["registered_images"] == 40


@pytest.mark.slow
def test_inputs_sent_just_after_a_worker_is_killed_reach_a_live_one(real_cluster):
    """A task's input over SCATTER_BYTES goes to a worker the scheduler still counts as
    running; sent the instant after a SIGKILL, the send to the dead one fails until the
    scheduler removes it, and is sent again rather than ending the run."""
    import psutil

    items = [np.full(3 << 20, k, np.uint8) for k in range(4)]  # 3 MiB each: scattered
    with DaskExecutor(real_cluster.address, timeout=60) as executor:
        executor.client.wait_for_workers(2, timeout=60)
        for _ in range(3):
            worker = _worker_processes(real_cluster)[0]
            worker.kill()
            got = sorted((o.index, o.get()) for o in executor.map(np.max, items))
            assert got == [(0, 0), (1, 1), (2, 2), (3, 3)]
            assert not psutil.pid_exists(worker.pid) or worker.status() == "zombie"
            executor.client.wait_for_workers(2, timeout=60)  # the nanny starts it again


def _kill_a_worker_running_a_task(cluster: RealCluster, killed: list) -> None:
    """SIGKILL the worker process that holds a task the scheduler says is running."""
    import distributed
    import psutil

    with distributed.Client(cluster.address, timeout=30) as client:
        pids = client.run(os.getpid)
        for _ in range(200):
            busy = [w for w, keys in client.processing().items() if keys]
            if busy:
                break
            time.sleep(0.05)
        assert busy, "no worker held a task"
        worker = psutil.Process(pids[busy[0]])
        worker.kill()
        psutil.wait_procs([worker], timeout=10)
        killed.append(worker.pid)


@pytest.mark.slow
def test_a_worker_killed_during_a_clusters_mapping_is_named_and_changes_nothing(
        real_cluster, plot40, tmp_path):
    """The clustered mapper maps each cluster as a task on the workers: the worker running
    one is SIGKILLed, the task runs again on another, the model still registers all 40
    frames, and the report names the task run again."""
    config = tmp_path / "cmapsfm.toml"
    config.write_text(FAULT_CONFIG + "mapper = \"clustered\"\ncluster_size = 14\n")
    common = ["--variant", "original", "-c", str(config), "--json"]
    killed: list[int] = []
    ws = tmp_path / "dask"
    done, _ = _reconstruct_acting_on(
        [str(plot40), "-w", str(ws), *common, "--executor", "dask", "--scheduler",
         real_cluster.address],
        {"mapping: started": lambda: _kill_a_worker_running_a_task(real_cluster, killed)},
        delay=0.2)
    assert done.returncode == 0, done.stderr
    assert len(killed) == 1  # the kill landed on a worker running a cluster
    assert "cluster 0:" in done.stderr and "cluster 2:" in done.stderr  # clusters were mapped
    assert json.loads(done.stdout)["registered_images"] == 40
    report = Workspace.open(ws).models().load_report()
    lost = [w for w in report["warnings"] if w.startswith("Dask worker ")]
    assert lost and "was lost holding" in lost[0] and "MapCluster task" in lost[0], report


@pytest.mark.slow
def test_a_lost_scheduler_is_one_line_and_the_rerun_keeps_what_was_finished(real_cluster,
                                                                            plot40, tmp_path):
    config = tmp_path / "cmapsfm.toml"
    config.write_text(FAULT_CONFIG)
    ws = tmp_path / "ws"
    args = [str(plot40), "-w", str(ws), "--variant", "original", "-c", str(config)]
    done, lines = _reconstruct_acting_on(
        [*args, "--executor", "dask", "--scheduler", real_cluster.address],
        {"matching: started": lambda: os.killpg(real_cluster.procs[0].pid, signal.SIGKILL)})
    assert done.returncode == errors.CLUSTER, done.stderr
    assert lines[-1].startswith(f"cmapsfm: error: {real_cluster.address}: lost the Dask "
                                "scheduler; rerun the same command to resume")
    assert not any("Traceback" in ln or "distributed" in ln for ln in lines), lines
    features = _database_content(ws / "database.db")["keypoints"]
    assert len(features) == 40
    fresh = _start_cluster(tmp_path / "fresh-cluster")
    try:
        again = _cmapsfm("reconstruct", *args, "--json", "--executor", "dask", "--scheduler",
                         fresh.address)
    finally:
        fresh.stop()
    assert again.returncode == 0, again.stderr
    assert "features: 40 of 40 images extracted before, 0 to extract" in again.stderr
    after = _database_content(ws / "database.db")
    for name, keypoints in features.items():
        np.testing.assert_array_equal(after["keypoints"][name], keypoints)
    assert json.loads(again.stdout)["registered_images"] == 40


def summary_ranking(ws: Path) -> list:
    return json.loads((ws / "selection" / "ranking.json").read_text())["ranking"]


def test_unreachable_scheduler_is_one_line_and_exit_6(sample_images, tmp_path):
    start = time.perf_counter()
    done = _cmapsfm("enhance", str(sample_images), "-w", str(tmp_path / "ws"), "--executor",
                    "dask", "--scheduler", f"tcp://127.0.0.1:{_free_port()}",
                    env={"CMAPSFM_EXECUTOR_TIMEOUT": "3"})
    assert done.returncode == errors.CLUSTER, done.stderr
    line = done.stderr.strip().splitlines()[-1]
    assert line.startswith("cmapsfm: error: ") and "Dask scheduler" in line
    assert time.perf_counter() - start < 60
    assert not (tmp_path / "ws" / "enhanced").exists() or \
        not any((tmp_path / "ws" / "enhanced").iterdir())


def test_a_worker_without_the_workspace_is_refused(cluster, tmp_path):
    with pytest.raises(ClusterError, match="cannot see this path"):
        cluster.require_paths(tmp_path / "not-there")
    cluster.require_paths(tmp_path, SAMPLES)


@pytest.mark.slow
def test_dense_on_dask_writes_the_same_depth_maps(cluster, tmp_path):
    import shutil

    from cmapsfm.core.options import DenseOptions
    from cmapsfm.dense.stage import dense
    from cmapsfm.testing import make_scene

    images, model, _ = make_scene(tmp_path / "scene", width=320, height=240, views=5)
    runs = {}
    for label, executor in (("local", None), ("dask", cluster)):
        ws = Workspace.create(tmp_path / label, images)
        shutil.copytree(model, ws.sparse_model_dir(0))
        result = dense(ws, DenseOptions(max_image_size=320, quality="quality"),
                       executor=executor)
        runs[label] = (result, digest_tree(ws.dense_paths.stereo / "depth_maps"))
    (local, local_maps), (on_dask, dask_maps) = runs["local"], runs["dask"]
    assert len(local_maps) == 10 and dask_maps == local_maps  # photometric and geometric
    assert on_dask.dense_points == local.dense_points > 1000


STOPPED_BY_SIGTERM = """
import os, signal, sys, threading, time
from cmapsfm.core import errors
from cmapsfm.core.executor import LocalExecutor

def nap(x):
    time.sleep(30)
    return x

def terminated(*_):
    raise errors.Terminated()

if __name__ == "__main__":
    signal.signal(signal.SIGTERM, terminated)
    threading.Timer(3, os.kill, (os.getpid(), signal.SIGTERM)).start()
    try:
        with LocalExecutor(jobs=2) as pool:
            for outcome in pool.map(nap, range(8)):
                outcome.get()
    except errors.Terminated:
        print("stopped", flush=True)
        sys.exit(errors.TERMINATED)
"""


def test_workers_stopped_by_sigterm_leave_no_lock_behind(tmp_path):
    """Workers ended mid-task by the main process's SIGTERM leave nothing registered with
    Python's resource tracker (numba's thread pool, once started in every worker, left a
    semaphore each, and Python warned of them at exit)."""
    script = tmp_path / "stopped.py"
    script.write_text(STOPPED_BY_SIGTERM)
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=120, env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert done.returncode == errors.TERMINATED and "stopped" in done.stdout, done.stderr
    assert "leaked" not in done.stderr, done.stderr
