"""Input folders shared by the dataset benchmarks (``selection_validity.py``, ``repair.py``,
``per_image.py``), and the spread they print over repeated runs."""

from __future__ import annotations

import statistics
import tempfile
from pathlib import Path
from typing import Iterator

from cmapsfm.image.imageio import scan_images, sequence_order

ROOT = Path(__file__).resolve().parents[1]
DATASETS = ROOT.parent / "shared" / "datasets"


def images_of(name: str) -> Path:
    """``samples`` (the shipped frames) or a shared dataset's images folder."""
    return ROOT / "data/samples/images" if name == "samples" else DATASETS / name / "images"


def dive_count(name: str) -> int | None:
    """N for ``diveN``: the first N of every 3rd frame of subvo_full (a diver's video at a
    third of its rate, 1280 x 720), see :func:`sequence_of`; else ``None``."""
    return int(name[4:]) if name.startswith("dive") and name[4:].isdigit() else None


def sequence_of(name: str, scratch: Path) -> Path:
    """:func:`images_of`, or for ``diveN`` every 3rd frame of subvo_full linked under
    ``scratch`` (the caller takes the first N)."""
    full = images_of("subvo_full")
    if dive_count(name) is not None and full.is_dir():
        return every_nth(full, 3, scratch / "every3")
    return images_of(name)


def first_images(folder: Path, count: int, into: Path, gap: int = 0) -> Path:
    """The first ``count`` images (natural order) of ``folder``, linked into ``into``; with
    ``gap``, the ``gap`` images after the first half are left out (and ``count`` taken from
    the rest), a stand-in for a stretch the camera skipped."""
    into.mkdir(parents=True)
    names = sequence_order(scan_images(folder).names, None)[:count + gap]
    half = min(count, len(names)) // 2
    for name in names[:half] + names[half + gap:]:
        (into / Path(name).name).symlink_to(folder / name)
    return into


def every_nth(folder: Path, step: int, into: Path) -> Path:
    """Every ``step``-th image (natural order) of ``folder``, linked into ``into``: a sequence
    at ``1 / step`` of its frame rate (``subvo_full``: 55, 110, 220 frames)."""
    into.mkdir(parents=True)
    for name in sequence_order(scan_images(folder).names, None)[::step]:
        (into / Path(name).name).symlink_to(folder / name)
    return into


def each_dataset(names: list[str], max_images: int, gap: int = 0, into: Path | None = None
                 ) -> Iterator[tuple[str, Path, Path]]:
    """``(name, images, scratch)`` for each dataset found: its first ``max_images`` images
    (with a ``gap`` in the middle, see :func:`first_images`) linked into ``images``, and a
    folder of its own for workspaces: temporary, or ``into / name``, kept, whose images are
    taken as they are when linked there before (so the workspaces' ledgers match next time).
    A dataset that is not there is reported and skipped."""
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            scratch = (into or Path(tmp)) / name
            if into is not None and (scratch / "images").is_dir():
                yield name, scratch / "images", scratch
                continue
            scratch.mkdir(parents=True, exist_ok=True)
            source = sequence_of(name, scratch)
            if not source.is_dir():
                print(f"{name}: not found, skipped")
                continue
            count = min(max_images, dive_count(name) or max_images)
            yield name, first_images(source, count, scratch / "images", gap), scratch


def fountain_crops(count: int, into: Path, size: int = 1500) -> Path:
    """``count`` JPEG frames of ``size`` x ``size`` px cut from fountain-P11 (3072x2048), in an
    order where each frame overlaps the next: the 11 views at one crop window, then back
    through them at the next window, the window sliding across the image. A stand-in for a
    dive's frames at the issue's size; consecutive pairs are real multi-view pairs (or one
    view at two nearby windows where the sweep turns)."""
    import cv2
    import numpy as np

    from cmapsfm.image.imageio import read_image

    folder = DATASETS / "strecha_fountain-P11" / "images"
    views = sequence_order(scan_images(folder).names, None)
    windows = -(-count // len(views))
    into.mkdir(parents=True)
    pictures = [read_image(folder / v) for v in views]
    height, width = pictures[0].shape[:2]
    for k in range(count):
        w, i = divmod(k, len(views))
        view = i if w % 2 == 0 else len(views) - 1 - i
        t = w / max(windows - 1, 1)
        x = round(t * (width - size))
        y = round((height - size) * (0.5 + 0.5 * np.sin(2 * np.pi * t)))
        crop = np.ascontiguousarray(pictures[view][y:y + size, x:x + size, ::-1])
        if not cv2.imwrite(str(into / f"frame_{k:04d}.jpg"), crop,
                           [cv2.IMWRITE_JPEG_QUALITY, 92]):
            raise OSError(f"cannot write {into}")
    return into


def spread(values: list[float], digits: int) -> str:
    """``min / median / max`` of ``values`` with ``digits`` decimals; ``n/a`` when empty."""
    if not values:
        return "n/a"
    return " / ".join(f"{f(values):,.{digits}f}" for f in (min, statistics.median, max))
