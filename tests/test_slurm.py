"""The SLURM examples on a real SLURM: slurmctld and one slurmd on loopback (Debian's
slurm-wlm and munge; .ci/run installs them), both examples submitted with ``sbatch`` on sample
frames, their exit codes and workspaces checked."""

import json
import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest
from conftest import ROOT, SAMPLES

pytestmark = pytest.mark.slow

DAEMONS = ("slurmctld", "slurmd", "munged", "sbatch", "scontrol", "sinfo")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _conf(root: Path, host: str) -> str:
    return f"""ClusterName=cmapsfm-test
SlurmctldHost={host}(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
SlurmctldPort={_free_port()}
SlurmdPort={_free_port()}
StateSaveLocation={root}/state
SlurmdSpoolDir={root}/spool
SlurmctldPidFile={root}/slurmctld.pid
SlurmdPidFile={root}/slurmd.pid
SlurmctldLogFile={root}/slurmctld.log
SlurmdLogFile={root}/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
MpiDefault=none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MinJobAge=900
NodeName={host} NodeAddr=127.0.0.1 CPUs={os.cpu_count()} RealMemory=4000 State=UNKNOWN
PartitionName=test Nodes={host} Default=YES MaxTime=INFINITE State=UP
"""


@pytest.fixture(scope="module")
def slurm(tmp_path_factory):
    """A one-node SLURM cluster; yields the environment its commands need."""
    missing = [d for d in DAEMONS if shutil.which(d) is None]
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"CI must install slurm-wlm and munge (.ci/run does): {missing}")
        pytest.skip(f"no {', '.join(missing)} (Debian: apt-get install slurm-wlm munge)")
    if os.geteuid() != 0:
        pytest.skip("starting slurmd needs root")
    if subprocess.run(["munge", "-n"], capture_output=True).returncode != 0:
        Path("/run/munge").mkdir(exist_ok=True)
        shutil.chown("/run/munge", "munge", "munge")
        subprocess.run(["munged", "--force"], check=True, capture_output=True)
    root = tmp_path_factory.mktemp("slurm")
    for sub in ("state", "spool"):
        (root / sub).mkdir()
    (root / "slurm.conf").write_text(_conf(root, socket.gethostname().split(".")[0]))
    env = {**os.environ, "SLURM_CONF": str(root / "slurm.conf"),
           "PATH": f"{ROOT / '.venv' / 'bin'}:{os.environ['PATH']}",
           # small sizes keep each job near a minute; the examples pass them on unchanged
           "CMAPSFM_SELECT_MAX_SIZE": "400", "CMAPSFM_RECONSTRUCT_MAX_IMAGE_SIZE": "640"}
    for daemon in ("slurmctld", "slurmd"):
        subprocess.run([daemon, "-f", env["SLURM_CONF"]], env=env, check=True)
    for _ in range(60):
        state = subprocess.run(["sinfo", "-h", "-o", "%t"], env=env, capture_output=True,
                               text=True).stdout.strip()
        if state == "idle":
            break
        time.sleep(0.5)
    else:
        pytest.fail(f"the node did not come up: {state!r}\n"
                    + (root / "slurmd.log").read_text()[-2000:])
    yield env
    subprocess.run(["scontrol", "shutdown"], env=env, capture_output=True)
    for pid_file in ("slurmctld.pid", "slurmd.pid"):
        path = root / pid_file
        for _ in range(40):
            if not path.exists():
                break
            time.sleep(0.25)


def _frames(folder: Path, first: int, count: int) -> Path:
    folder.mkdir(parents=True)
    for src in sorted(SAMPLES.glob("*.jpg"))[first:first + count]:
        shutil.copy2(src, folder / src.name)
    return folder


def _exit_codes(env: dict, job: str) -> list[str]:
    out = subprocess.run(["scontrol", "show", "job", job], env=env, capture_output=True,
                         text=True, check=True).stdout
    return [w.split("=")[1] for w in out.split() if w.startswith("ExitCode=")]


def test_the_job_array_example_reconstructs_one_dataset_per_task(slurm, tmp_path):
    dives = [_frames(tmp_path / "dives" / name, first, 5)
             for name, first in (("dive-a", 0), ("dive-b", 6))]
    listing = tmp_path / "dives.txt"
    listing.write_text("".join(f"{d}\n" for d in dives))
    work = tmp_path / "work"
    done = subprocess.run(
        ["sbatch", "--parsable", "--wait", "--array=0-1", "--cpus-per-task=1", "--mem=1500",
         f"--output={tmp_path}/array-%A_%a.out", str(ROOT / "examples/slurm-job-array.sh"),
         str(listing), str(work)], env=slurm, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr + "".join(
        p.read_text() for p in tmp_path.glob("*.out"))
    job = done.stdout.strip().split(";")[0]
    assert _exit_codes(slurm, f"{job}_0") == ["0:0"] == _exit_codes(slurm, f"{job}_1")
    for d in dives:
        summary = json.loads((work / f"{d.name}.json").read_text())
        assert summary["registered_images"] == 5 and summary["points3D"] > 500
        assert (work / d.name / "sparse" / "0" / "points3D.bin").exists()
        assert (work / d.name / "reports" / "report.html").exists()
    said = sorted(p.read_text().strip() for p in tmp_path.glob("array-*.out"))
    assert said == ["dive-a: done", "dive-b: done"]


def test_the_dask_cluster_example_runs_on_workers_started_by_srun(slurm, tmp_path):
    images = _frames(tmp_path / "images", 0, 5)
    work = tmp_path / "work"
    done = subprocess.run(
        ["sbatch", "--parsable", "--wait", "--nodes=1", f"--cpus-per-task={os.cpu_count()}",
         "--mem=3000", f"--output={tmp_path}/dask-%j.out",
         str(ROOT / "examples/slurm-dask-cluster.sh"), str(images), str(work)],
        env=slurm, capture_output=True, text=True, timeout=900)
    out = "".join(p.read_text() for p in tmp_path.glob("dask-*.out"))
    assert done.returncode == 0, done.stderr + out + (work / "run.log").read_text()
    assert _exit_codes(slurm, done.stdout.strip()) == ["0:0"]
    summary = json.loads((work / "run.json").read_text())
    assert summary["registered_images"] == 5
    assert "cmapsfm exit 0" in out
    assert not list(work.glob("dask-scheduler-*.json"))  # the example cleaned up after itself
