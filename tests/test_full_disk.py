"""A disk that fills mid-stage: a workspace on a small tmpfs of its own (mounted here, removed
after). The stage stops with one line and exit 4, leaves no half-written file, and the same
command resumes once space is freed, without redoing what was finished."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import SAMPLES, copy_samples

from cmapsfm.core import errors
from cmapsfm.core.workspace import Workspace

pytestmark = pytest.mark.slow


@pytest.fixture
def small_disk(tmp_path):
    """A tmpfs mount point and a function that resizes it (MB)."""
    where = tmp_path / "disk"
    where.mkdir()

    def size(mb: int, first: bool = False) -> None:
        options = f"size={mb}m" if first else f"remount,size={mb}m"
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)],
                              capture_output=True, text=True)
        if done.returncode and first:
            pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
        assert done.returncode == 0, done.stderr

    size(3, first=True)
    yield where, size
    subprocess.run(["umount", "-l", str(where)], capture_output=True)


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cmapsfm.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=600)


def _one_line_disk_full(done: subprocess.CompletedProcess) -> None:
    assert done.returncode == errors.WORKSPACE, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "no space left on the device" in lines[0], done.stderr
    assert "rerun the same command to resume" in lines[0]


def _leftovers(folder: Path) -> list[str]:
    return [p.name for p in folder.rglob("*") if p.name.startswith(".tmp-")]


def test_enhance_stops_on_a_full_disk_and_resumes(small_disk, tmp_path):
    disk, size = small_disk
    reference = _cli("enhance", SAMPLES, "-w", tmp_path / "reference", "-q")
    assert reference.returncode == 0, reference.stderr
    full = _cli("enhance", SAMPLES, "-w", disk / "ws", "-q")
    _one_line_disk_full(full)
    kept = sorted(p.name for p in (disk / "ws" / "enhanced").iterdir())
    assert 0 < len(kept) < 12 and not _leftovers(disk / "ws")
    for name in kept:  # whole files, as a run with room writes them
        assert (disk / "ws" / "enhanced" / name).read_bytes() == \
            (tmp_path / "reference" / "enhanced" / name).read_bytes()
    # A file is renamed into place before its ledger line, so the ledger names only whole
    # files; one a worker finished as the other hit the full disk may lack its line.
    recorded = Workspace.open(disk / "ws").ledger("enhance").load()
    assert set(recorded) <= set(kept) and len(kept) - len(recorded) <= 2  # the jobs in flight
    size(100)
    again = _cli("enhance", SAMPLES, "-w", disk / "ws", "-q", "--json")
    assert again.returncode == 0, again.stderr
    summary = json.loads(again.stdout)
    assert summary["skipped"] == len(recorded) and summary["written"] == 12 - len(recorded)


def test_reconstruct_stops_on_a_full_database_and_resumes(small_disk, tmp_path):
    disk, size = small_disk
    images = copy_samples(tmp_path / "images")
    size(6)
    full = _cli("reconstruct", images, "-w", disk / "ws", "--variant", "original", "-q")
    _one_line_disk_full(full)
    assert not (disk / "ws" / "sparse" / "0").exists() and not _leftovers(disk / "ws")
    size(200)
    again = _cli("reconstruct", "-w", disk / "ws", "--variant", "original", "-q", "--json")
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["registered_images"] == 4
