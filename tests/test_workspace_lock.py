"""One run per workspace: a second writer is refused at once, naming the holder; a lock left by
a SIGKILLed holder is taken over."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path


def _cmapsfm(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cmapsfm.cli", *args], capture_output=True,
                          text=True, timeout=300)


def _wait_for_holder(lock: Path, pid: int, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if lock.exists() and f"process {pid} " in lock.read_text():
            return
        assert proc.poll() is None, "the holder ended before it took the lock"
        time.sleep(0.05)
    raise AssertionError("the holder never took the lock")


def test_a_second_run_on_the_same_workspace_is_refused_naming_the_first(sample_images,
                                                                       tmp_path):
    ws = tmp_path / "ws"
    first = subprocess.Popen([sys.executable, "-m", "cmapsfm.cli", "run", str(sample_images),
                              "-w", str(ws), "-q"], stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_holder(ws / ".lock", first.pid, first)
        second = _cmapsfm("run", str(sample_images), "-w", str(ws), "-q")
        assert first.poll() is None  # refused while the first still runs
        assert second.returncode == 4, second.stderr
        assert f"in use by process {first.pid} (" in second.stderr
        assert len(second.stderr.strip().splitlines()) == 1
    finally:
        first.send_signal(signal.SIGTERM)
        assert first.wait(timeout=120) == 143, first.stderr.read()


def test_the_lock_of_a_killed_holder_is_taken_over(sample_images, tmp_path):
    ws = tmp_path / "ws"
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time\n"
        "from cmapsfm.core.workspace import Workspace\n"
        f"Workspace.create({str(ws)!r}, {str(sample_images)!r}).lock()\n"
        "time.sleep(120)\n")])
    try:
        _wait_for_holder(ws / ".lock", holder.pid, holder)
        refused = _cmapsfm("enhance", "-w", str(ws), "-q")
        assert refused.returncode == 4 and f"process {holder.pid}" in refused.stderr
    finally:
        os.kill(holder.pid, signal.SIGKILL)
    assert holder.wait(timeout=30) == -signal.SIGKILL  # the kill landed
    assert f"process {holder.pid} " in (ws / ".lock").read_text()  # its record is left
    taken = _cmapsfm("enhance", "-w", str(ws), "-q")
    assert taken.returncode == 0, taken.stderr
    assert (ws / "enhanced").is_dir() and len(list((ws / "enhanced").iterdir())) == 4
