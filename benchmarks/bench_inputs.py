"""Input folders shared by the dataset benchmarks (``selection_validity.py``, ``repair.py``,
``per_image.py``)."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Iterator

from cmapsfm.imageio import scan_images
from cmapsfm.selection import sequence_order

ROOT = Path(__file__).resolve().parents[1]
DATASETS = ROOT.parent / "shared" / "datasets"


def images_of(name: str) -> Path:
    """``samples`` (the shipped frames) or a shared dataset's images folder."""
    return ROOT / "data/samples/images" if name == "samples" else DATASETS / name / "images"


def first_images(folder: Path, count: int, into: Path) -> Path:
    """The first ``count`` images (natural order) of ``folder``, linked into ``into``."""
    into.mkdir(parents=True)
    for name in sequence_order(scan_images(folder).names, None)[:count]:
        (into / Path(name).name).symlink_to(folder / name)
    return into


def each_dataset(names: list[str], max_images: int) -> Iterator[tuple[str, Path, Path]]:
    """``(name, images, scratch)`` for each dataset found: its first ``max_images`` images
    linked into ``images``, and a temporary folder of its own for workspaces. A dataset that is
    not there is reported and skipped."""
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            source = images_of(name)
            if not source.is_dir():
                print(f"{name}: not found, skipped")
                continue
            scratch = Path(tmp) / name
            yield name, first_images(source, max_images, scratch / "images"), scratch
