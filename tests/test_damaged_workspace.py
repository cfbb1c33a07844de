"""A workspace damaged by something outside the tool (a crash of the machine, a copy left
unfinished): the database cut short, a model's file missing or truncated. Each is one line that
names the file and says what to do, exit 4, never a C++ trace; doing what it says recovers the
same model."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import copy_samples

from cmapsfm.core import errors

pytestmark = pytest.mark.slow


def _reconstruct(ws: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cmapsfm.cli", "reconstruct", "-w", str(ws),
                           "--variant", "original", "-j", "1", "-q", "--json"],
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("damaged")
    # one thread: mapping is then repeatable, so the recovered model must be the same one
    images = copy_samples(root / "images", 6)
    ws = root / "ws"
    done = subprocess.run([sys.executable, "-m", "cmapsfm.cli", "reconstruct", str(images),
                           "-w", str(ws), "--variant", "original", "-j", "1", "-q", "--json"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return ws, json.loads(done.stdout)


def _cut(path: Path) -> None:
    with open(path, "r+b") as f:
        f.truncate(max(1, path.stat().st_size // 3))


DAMAGES = {
    "database_truncated": lambda ws: _cut(ws / "database.db"),
    "model_file_missing": lambda ws: (ws / "sparse" / "0" / "points3D.bin").unlink(),
    "model_file_truncated": lambda ws: _cut(ws / "sparse" / "0" / "images.bin"),
}


@pytest.mark.parametrize("damage", sorted(DAMAGES))
def test_damage_is_named_in_one_line_and_doing_what_it_says_recovers(built, tmp_path, damage):
    ws0, reference = built
    ws = tmp_path / "ws"
    shutil.copytree(ws0, ws)
    (ws / ".lock").unlink(missing_ok=True)
    DAMAGES[damage](ws)
    refused = _reconstruct(ws)
    assert refused.returncode == errors.WORKSPACE, refused.stderr
    lines = refused.stderr.strip().splitlines()
    assert len(lines) == 1 and "damaged" in lines[0] and "Traceback" not in refused.stderr
    told = re.search(r"delete (\S+)", lines[0])
    assert told, lines[0]
    target = Path(told.group(1).rstrip(";,"))
    assert target.is_relative_to(ws) and target.exists()
    shutil.rmtree(target) if target.is_dir() else target.unlink()
    again = _reconstruct(ws)
    assert again.returncode == 0, again.stderr
    summary = json.loads(again.stdout)
    assert summary["registered_images"] == reference["registered_images"] == 6
    assert summary["points3D"] == reference["points3D"]
