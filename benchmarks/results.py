"""The benchmarks' result rows: one JSON object a line in ``benchmarks/results/<name>.jsonl``.

A benchmark that measures a target appends each row as it finishes (:func:`append`), stamped
with the day, the commit, the cores and the load it ended under, so that a row says when and
on what it was measured. ``docs/make_performance.py`` writes the performance
page's table of today's figures from these files alone; rows that came before the stamp are
dated by the commit that added them.
"""

from __future__ import annotations

import datetime
import json
import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def _git(*args: str) -> str:
    done = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True)
    return done.stdout.strip() if done.returncode == 0 else ""


def today() -> str:
    """The UTC day, ``YYYY-MM-DD``."""
    return datetime.datetime.now(datetime.timezone.utc).date().isoformat()


def stamp() -> dict:
    """When and where a row is measured: the UTC day, the commit (``+`` when the package's
    sources differ from it), the cores, and the 1-minute load average as the row ends (the
    benchmark's own work included). A row measured beside other work is marked by hand with
    ``"contended"``, saying what ran beside it."""
    commit = _git("rev-parse", "--short", "HEAD")
    if commit and _git("status", "--porcelain", "--", "src"):
        commit += "+"
    return {"date": today(), "commit": commit, "cores": os.cpu_count(),
            "load": round(os.getloadavg()[0], 2)}


def path_of(name: str) -> Path:
    return RESULTS / f"{name}.jsonl"


def append(path: Path, row: dict) -> dict:
    """Append ``row`` with its :func:`stamp` to ``path`` (one line, flushed); the row written."""
    row = {**row, **stamp()}
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", encoding="utf-8") as f:
        f.write(json.dumps(row, default=str) + "\n")
    return row


def read(path: Path) -> list[dict]:
    """The rows of ``path`` in the order they were written (none when it does not exist)."""
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
