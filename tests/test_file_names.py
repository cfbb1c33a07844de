"""Any file name a file system allows reaches every stage intact: the race, the features, the
matches handed to COLMAP, the model, the export, the report and the page.

The names are generated (spaces, brackets, quotes, ``#``, ``%``, markup, non-ASCII in NFC and
NFD, a leading dash, names near the 255-byte limit, names that differ only by case) and the
real pipeline runs on four sample frames under them.
"""

from __future__ import annotations

import html
import json
import shutil
import subprocess
import sys
import unicodedata

import pytest
from conftest import SAMPLES
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from cmapsfm.core.colmap import pycolmap

pytestmark = pytest.mark.slow

PIECES = [" ", "  ", "(1)", "[2]", "{x}", "'", '"', "#", "%20", "%", "&amp;", ";", "$HOME", "!",
          "<img src=x onerror=alert(1)>", "\\", "*", "?", ",", "=", "+", "~", "`",
          unicodedata.normalize("NFC", "épave"), unicodedata.normalize("NFD", "épave"),
          "Bild", "IMG", "GOPR0001", "ß", "日本語", "🐠", "\u200b", "\t"]
SUFFIXES = [".jpg", ".JPG", ".jpeg", ".JPEG"]
MAX_BYTES = 255


def _fit(stem: str, suffix: str) -> str:
    while len((stem + suffix).encode()) > MAX_BYTES:
        stem = stem[:-1]
    return stem + suffix


#: What each generated set holds for sure, one per name; the draws add more around them.
MUST = ["<img src=x onerror=alert(1)> 'it''s' \"quoted\" (1)",
        unicodedata.normalize("NFD", "épave ") + unicodedata.normalize("NFC", "épave ")
        + "日本語🐠",
        "-#%20 [2] $HOME; GOPR0001"]


@st.composite
def file_names(draw) -> list[str]:
    """Four distinct names: the three of ``MUST`` with drawn pieces around them (the second
    filled to the 255-byte limit), and the third's twin that differs only by case."""
    names: list[str] = []
    for k, must in enumerate(MUST):
        around = [draw(st.lists(st.sampled_from(PIECES), max_size=4)) for _ in range(2)]
        stem = "".join(around[0]) + must + "".join(around[1])
        if k == 1:
            stem += "ä" * 200  # two bytes each: past the limit, cut back to it
        names.append(_fit(f"{stem}{k}", draw(st.sampled_from(SUFFIXES))))
    names.append(names[-1].swapcase())
    return names


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cmapsfm.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=600)


@settings(max_examples=3, deadline=None, derandomize=True, database=None,
          phases=[Phase.generate],
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(names=file_names())
def test_every_stage_carries_any_file_name(names, tmp_path_factory):
    root = tmp_path_factory.mktemp("names")
    images, ws = root / "images", root / "ws"
    images.mkdir()
    for src, name in zip(sorted(SAMPLES.glob("*.jpg"))[:4], names):
        shutil.copy2(src, images / name)
    assert sorted(p.name for p in images.iterdir()) == sorted(names)  # as the disk holds them

    run = _cli("run", images, "-w", ws, "-q", "--json")
    assert run.returncode == 0, run.stderr
    assert "does not exist" not in run.stderr  # COLMAP found every image it was handed
    summary = json.loads(run.stdout)
    assert summary["registered_images"] == 4 and summary["models"] == [4], summary

    model = pycolmap.Reconstruction(str(ws / "sparse" / "0"))
    assert sorted(im.name for im in model.images.values()) == sorted(names)
    report = json.loads((ws / "reports" / "report.json").read_text(encoding="utf-8"))
    linked = {n for link in report["view_graph"]["consecutive"]["weakest"] for n in link["images"]}
    assert linked and linked <= set(names)
    page = (ws / "reports" / "report.html").read_text(encoding="utf-8")
    assert any(html.escape(n) in page or json.dumps(n)[1:-1] in page for n in linked)
    assert "<img src=x onerror" not in page  # markup in a name stays text

    export = _cli("export", "-w", ws, "-q", "--json")
    assert export.returncode == 0, export.stderr
    undistorted = ws / "export" / "images"
    assert sorted(p.name for p in undistorted.iterdir()) == sorted(names)
