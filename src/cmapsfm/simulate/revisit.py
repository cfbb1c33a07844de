"""The same site again: an earlier simulation's floor, albedo and markers, read back from its
truth, with coral heads grown, added and removed between the surveys by known volumes."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..core import atomic
from ..core.errors import InputError
from ..core.workspace import TruthPaths
from .seafloor import BOARD_MARGIN, Board, Seafloor, domed
from .truth import read_albedo, read_height, read_markers

#: Coral heads stand this high (metres) over the floor an opening of :data:`HEAD_RADIUS_M`
#: leaves: what is narrower and taller is a head that can grow or go.
HEAD_RELIEF_M, HEAD_RADIUS_M = 0.04, 0.5
#: What stands less than this (m³) is rubble, not a head.
MIN_HEAD_M3 = 0.005
#: A grown head stands this share taller; an added one is this tall for its radius.
GROWTH, ADDED_SHAPE = 0.5, 0.8
#: Changes keep inside the plots both surveys cover (whose edges the frames see beyond), and
#: this far (metres) from the markers.
MARKER_CLEARANCE_M = 0.2
KINDS = ("grow", "add", "remove")


@dataclass(frozen=True)
class Site:
    """What an earlier simulation left of its site: the floor, its albedo (texel, as
    :func:`read_albedo`), the boards and the plot's centre and side."""

    floor: Seafloor
    albedo: np.ndarray
    texel: float
    boards: list[Board]
    centre: tuple[float, float]
    side: float


@dataclass(frozen=True)
class Change:
    """A coral head changed between the surveys: ``volume`` m³ gained (> 0) or lost (< 0)
    within ``radius`` metres of ``(x, y)``."""

    change_id: int
    kind: str
    x: float
    y: float
    radius: float
    volume: float


def site_truth(folder: str | Path) -> TruthPaths:
    """The truth of the simulation in ``folder`` (the simulation's folder or its ``truth/``).

    Raises
    ------
    InputError
        ``folder`` holds no finished simulation.
    """
    root = Path(folder)
    truth = TruthPaths(root / "truth" if (root / "truth").is_dir() else root)
    if not truth.is_truth:
        raise InputError("not a finished simulation (no truth/survey.json): simulate the "
                         "site first", root)
    return truth


def site_digest(folder: str | Path) -> str:
    """What tells the site's simulation from another made in its folder later."""
    return hashlib.sha256(site_truth(folder).manifest.read_bytes()).hexdigest()[:16]


def read_site(folder: str | Path) -> Site:
    """The site of the simulation in ``folder`` (see :func:`site_truth`)."""
    truth = site_truth(folder)
    survey = atomic.read_json(truth.manifest)
    albedo, texel, _, _ = read_albedo(truth)
    x_min, y_min, x_max, y_max = survey["plot"]
    return Site(read_height(truth.height), albedo, texel, read_markers(truth.markers),
                ((x_min + x_max) / 2, (y_min + y_max) / 2), float(survey["plot_m"]))


def change_corals(floor: Seafloor, count: int, within: tuple[float, float, float, float],
                  boards: list[Board], rng: np.random.Generator
                  ) -> tuple[Seafloor, list[Change]]:
    """``floor`` with ``count`` changes inside ``within`` (``x_min, y_min, x_max, y_max``),
    kinds in turn :data:`KINDS`: a head grown by :data:`GROWTH` of its relief, a head added
    on open floor, a head removed down to the floor around it. Each change's volume is the
    height it made times the cells' area, summed over its footprint."""
    h = floor.heights.astype(np.float64)
    base = _opened(h, floor.cell)
    relief = h - base
    free = _free_cells(floor, within, boards)
    heads = _heads(relief, free, floor.cell)
    changes = []
    for k in range(count):
        kind = KINDS[k % len(KINDS)]
        if kind == "add":
            change = _add(h, free, floor, rng)
        else:
            while heads and not free[heads[-1]].all():  # under an earlier change
                heads.pop()
            mask = heads.pop() if heads else None
            change = None if mask is None else _reshape(h, relief, mask, kind)
        if change is None:
            raise InputError(f"the site has no room for {count} changes inside its plot "
                             f"(made {len(changes)}): fewer --changes, or a larger plot")
        delta, footprint = change
        rows, cols = np.nonzero(footprint)
        x = floor.x0 + cols.mean() * floor.cell
        y = floor.y0 + rows.mean() * floor.cell
        radius = float(np.sqrt(footprint.sum() / np.pi)) * floor.cell
        changes.append(Change(k + 1, kind, float(x), float(y), radius,
                              float(delta[footprint].sum() * floor.cell ** 2)))
        h += delta
        free &= ~cv2.dilate(footprint.astype(np.uint8), np.ones((15, 15), np.uint8)
                            ).astype(bool)
    return Seafloor(h.astype(np.float32), floor.x0, floor.y0, floor.cell), changes


def _opened(h: np.ndarray, cell: float) -> np.ndarray:
    """The floor with what is narrower than a head taken off (a grey opening by a disk)."""
    r = max(int(HEAD_RADIUS_M / cell), 1)
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.morphologyEx(h.astype(np.float32), cv2.MORPH_OPEN, disk).astype(np.float64)


def _free_cells(floor: Seafloor, within: tuple[float, float, float, float],
                boards: list[Board]) -> np.ndarray:
    """Cells inside ``within``, and not near a board."""
    rows, cols = floor.heights.shape
    y, x = np.mgrid[0:rows, 0:cols]
    x, y = floor.x0 + x * floor.cell, floor.y0 + y * floor.cell
    x_min, y_min, x_max, y_max = within
    free = (x > x_min) & (x < x_max) & (y > y_min) & (y < y_max)
    for b in boards:
        reach = b.size * (0.5 + BOARD_MARGIN) + MARKER_CLEARANCE_M
        free &= (np.abs(x - b.x) > reach) | (np.abs(y - b.y) > reach)
    return free


def _heads(relief: np.ndarray, free: np.ndarray, cell: float) -> list[np.ndarray]:
    """The footprints of the heads wholly on free cells, largest last (by the volume they
    stand over the opened floor)."""
    standing = (relief > HEAD_RELIEF_M).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(standing, connectivity=8)
    heads = []
    for k in range(1, count):
        if stats[k, cv2.CC_STAT_AREA] * cell * cell < 0.01:
            continue
        x, y, w, h = stats[k, :4]
        if not free[y:y + h, x:x + w].all():
            continue
        grown = cv2.dilate((labels == k).astype(np.uint8), np.ones((5, 5), np.uint8))
        footprint = grown.astype(bool)
        volume = float(relief[footprint].sum()) * cell * cell
        if volume >= MIN_HEAD_M3:
            heads.append((volume, footprint))
    return [footprint for _, footprint in sorted(heads, key=lambda vh: vh[0])]


def _reshape(h: np.ndarray, relief: np.ndarray, mask: np.ndarray, kind: str
             ) -> tuple[np.ndarray, np.ndarray]:
    """A head grown (its relief raised by :data:`GROWTH`) or removed (its relief taken)."""
    delta = np.zeros_like(h)
    delta[mask] = relief[mask] * (GROWTH if kind == "grow" else -1.0)
    return delta, mask & (np.abs(delta) > 0)


def _add(h: np.ndarray, free: np.ndarray, floor: Seafloor, rng: np.random.Generator
         ) -> tuple[np.ndarray, np.ndarray] | None:
    """A lumpy dome 20-35 cm in radius on free floor, over what stands there."""
    cell = floor.cell
    radius = float(rng.uniform(0.2, 0.35))
    r = int(np.ceil(radius / cell))
    open_floor = cv2.erode(free.astype(np.uint8), np.ones((2 * r + 1,) * 2, np.uint8)
                           ).astype(bool)
    rows, cols = np.nonzero(open_floor)
    if not len(rows):
        return None
    pick = int(rng.integers(len(rows)))
    cr, cc = int(rows[pick]), int(cols[pick])
    yy, xx = np.mgrid[cr - r:cr + r + 1, cc - r:cc + r + 1]
    rho = np.hypot(yy - cr, xx - cc) * cell / radius
    patch = h[cr - r:cr + r + 1, cc - r:cc + r + 1]
    delta = np.zeros_like(h)
    delta[cr - r:cr + r + 1, cc - r:cc + r + 1] = \
        domed(patch, rho, radius * ADDED_SHAPE, cell, rng) - patch
    return delta, delta > 0


def write_changes(path: Path, changes: list[Change]) -> None:
    """One row per change: id, kind, centre and radius (metres), volume (m³, signed)."""
    rows = ["change_id,kind,x,y,radius,volume_m3"]
    rows += [f"{c.change_id},{c.kind},{c.x:.6f},{c.y:.6f},{c.radius:.6f},{c.volume:.9f}"
             for c in changes]
    atomic.write_text(path, "\n".join(rows) + "\n")


def read_changes(path: Path) -> list[Change]:
    """The changes :func:`write_changes` wrote."""
    out = []
    for row in path.read_text(encoding="utf-8").splitlines()[1:]:
        k, kind, x, y, radius, volume = row.split(",")
        out.append(Change(int(k), kind, float(x), float(y), float(radius), float(volume)))
    return out
