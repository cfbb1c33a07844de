"""Input folders shared by the dataset benchmarks (``selection_validity.py``, ``repair.py``)."""

from __future__ import annotations

from pathlib import Path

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
