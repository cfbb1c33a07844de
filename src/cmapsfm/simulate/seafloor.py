"""The seafloor: a height field of several scales, and the boards laid on it.

Heights are metres above the plot's mean floor (z up) on a regular grid: ``heights[row, col]``
at ``x = x0 + col * cell``, ``y = y0 + row * cell`` (rows run north, towards +y).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Seafloor:
    """A height field: ``heights`` ``(rows, cols)`` float32 metres, its south-west grid
    point at ``(x0, y0)``, ``cell`` metres between grid points."""

    heights: np.ndarray
    x0: float
    y0: float
    cell: float

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the grid points."""
        rows, cols = self.heights.shape
        return self.x0, self.y0, self.x0 + (cols - 1) * self.cell, \
            self.y0 + (rows - 1) * self.cell

    def height_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear height at world ``(x, y)`` (clamped to the grid)."""
        from scipy.ndimage import map_coordinates

        cols = (np.asarray(x, np.float64) - self.x0) / self.cell
        rows = (np.asarray(y, np.float64) - self.y0) / self.cell
        return map_coordinates(self.heights, [rows.ravel(), cols.ravel()], order=1,
                               mode="nearest").reshape(np.shape(x))

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """The surface as triangles: ``(vertices (V, 3) float32, faces (F, 3) int32)``, two
        per grid cell."""
        rows, cols = self.heights.shape
        y, x = np.mgrid[0:rows, 0:cols].astype(np.float32)
        vertices = np.stack([self.x0 + x.ravel() * self.cell, self.y0 + y.ravel() * self.cell,
                             self.heights.ravel()], 1).astype(np.float32)
        grid = np.arange(rows * cols, dtype=np.int32).reshape(rows, cols)
        a, b = grid[:-1, :-1].ravel(), grid[:-1, 1:].ravel()
        c, d = grid[1:, 1:].ravel(), grid[1:, :-1].ravel()
        # counter-clockwise seen from above: normals point up
        faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
        return vertices, faces

    def raycasting_scene(self):
        """The surface in an Open3D ray-casting scene (rays cast, distances to it)."""
        import open3d as o3d

        vertices, faces = self.mesh()
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(vertices), o3d.core.Tensor(faces.astype(np.uint32)))
        return scene


def noise(shape: tuple[int, int], cells: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth noise of unit standard deviation whose features are about ``cells`` grid cells
    across, ``shape`` float32."""
    coarse = (max(2, int(shape[0] / cells) + 2), max(2, int(shape[1] / cells) + 2))
    field = cv2.resize(rng.standard_normal(coarse).astype(np.float32), shape[::-1],
                       interpolation=cv2.INTER_CUBIC)
    return (field - field.mean()) / max(float(field.std()), 1e-6)


def make_seafloor(extent: tuple[float, float, float, float], cell: float, seed: int, *,
                  wreck: bool = False) -> Seafloor:
    """A reef floor over ``extent`` (``x_min, y_min, x_max, y_max`` metres): gentle
    undulation (metres), rubble (centimetres), coral heads (decimetres, domed), a few ledges
    with steep faces, and optionally a wreck-like hull."""
    rng = np.random.default_rng(seed)
    x_min, y_min, x_max, y_max = extent
    cols = int(np.ceil((x_max - x_min) / cell)) + 1
    rows = int(np.ceil((y_max - y_min) / cell)) + 1
    shape = (rows, cols)
    per_m = 1 / cell
    h = 0.12 * noise(shape, 3.0 * per_m, rng) + 0.04 * noise(shape, 0.6 * per_m, rng)
    h += 0.018 * np.abs(noise(shape, 0.06 * per_m, rng)) + 0.006 * noise(shape, 0.02 * per_m,
                                                                          rng)
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float32)
    x, y = x_min + x * cell, y_min + y * cell
    _ledges(h, x, y, rng)
    _coral_heads(h, x_min, y_min, cell, rng)
    if wreck:
        _wreck(h, x, y, (x_min + x_max) / 2, (y_min + y_max) / 2, rng)
    return Seafloor(h.astype(np.float32), x_min, y_min, cell)


def _ledges(h: np.ndarray, x: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> None:
    """Steps of 15-35 cm across the floor, each a face of 60-75 degrees."""
    side = max(float(x.max() - x.min()), float(y.max() - y.min()))
    for _ in range(max(1, int(round(side / 8)))):
        angle = rng.uniform(0, np.pi)
        normal = np.array([np.cos(angle), np.sin(angle)], np.float32)
        through = rng.uniform([x.min(), y.min()], [x.max(), y.max()])
        distance = (x - through[0]) * normal[0] + (y - through[1]) * normal[1]
        step, width = rng.uniform(0.15, 0.35), rng.uniform(0.03, 0.05)
        h += step * 0.5 * (1 + np.tanh(distance / (2 * width)))  # a logistic step


def _coral_heads(h: np.ndarray, x0: float, y0: float, cell: float,
                 rng: np.random.Generator) -> None:
    """Lumpy domes, 15-50 cm across and up to about as tall, a quarter of them per m²."""
    rows, cols = h.shape
    area = rows * cols * cell * cell
    for _ in range(int(area * 0.25)):
        radius = rng.uniform(0.15, 0.5)
        tall = radius * rng.uniform(0.4, 1.1)
        r = int(np.ceil(radius / cell))
        cr, cc = int(rng.integers(rows)), int(rng.integers(cols))
        r0, r1, c0, c1 = max(cr - r, 0), min(cr + r + 1, rows), max(cc - r, 0), \
            min(cc + r + 1, cols)
        if r1 - r0 < 3 or c1 - c0 < 3:
            continue
        yy, xx = np.mgrid[r0:r1, c0:c1]
        rho = np.hypot(yy - cr, xx - cc) * cell / radius
        h[r0:r1, c0:c1] = domed(h[r0:r1, c0:c1], rho, tall, cell, rng)


def domed(patch: np.ndarray, rho: np.ndarray, tall: float, cell: float,
          rng: np.random.Generator) -> np.ndarray:
    """``patch`` (heights on a grid ``cell`` metres apart) with a lumpy dome ``tall`` metres
    over its median, ``rho`` each cell's distance from the dome's centre over its radius
    (both of ``patch``'s shape); where the floor stands higher, the floor."""
    lumps = 1 + 0.2 * noise(rho.shape, max(2.0, 0.08 / cell), rng)
    dome = tall * np.sqrt(np.clip(1 - rho ** 2, 0, 1)) * lumps
    return np.maximum(patch, float(np.median(patch)) + dome)


def _wreck(h: np.ndarray, x: np.ndarray, y: np.ndarray, cx: float, cy: float,
           rng: np.random.Generator) -> None:
    """A hull 4 m long, 1.4 m wide and 0.8 m high, steep-sided, at an angle."""
    angle = rng.uniform(0, np.pi)
    along = (x - cx) * np.cos(angle) + (y - cy) * np.sin(angle)
    across = -(x - cx) * np.sin(angle) + (y - cy) * np.cos(angle)
    half_length, half_width = 2.0, 0.7
    inside = (np.abs(along) / half_length) ** 6 + (np.abs(across) / half_width) ** 4
    hull = 0.8 * np.clip(1 - inside, 0, 1) ** 0.25
    h[:] = np.maximum(h, hull)


@dataclass(frozen=True)
class Board:
    """A marker lying flat on the floor: black square ``size`` metres wide, centred at
    ``(x, y, z)``, its top edge towards +y."""

    marker_id: int
    x: float
    y: float
    z: float
    size: float

    def corners(self) -> np.ndarray:
        """The black square's corners ``(4, 3)`` in OpenCV's order as seen from above
        (top-left, top-right, bottom-right, bottom-left; top towards +y)."""
        s = self.size / 2
        return np.array([[self.x - s, self.y + s, self.z], [self.x + s, self.y + s, self.z],
                         [self.x + s, self.y - s, self.z], [self.x - s, self.y - s, self.z]])


#: A marker's white margin on each side, as a fraction of its black square's side.
BOARD_MARGIN = 0.25


def lay_boards(floor: Seafloor, plot: tuple[float, float, float, float], size: float,
               rng: np.random.Generator, spacing: float = 3.0) -> list[Board]:
    """Boards on a grid over ``plot`` about ``spacing`` metres apart (at most 50, the
    dictionary's size), each on floor flattened to its median height under it."""
    x_min, y_min, x_max, y_max = plot
    inset = min(0.5, (x_max - x_min) / 4, (y_max - y_min) / 4)
    nx = max(2, int(round((x_max - x_min) / spacing)) + 1)
    ny = max(1 if y_max - y_min < 2 * size else 2, int(round((y_max - y_min) / spacing)) + 1)
    nx, ny = min(nx, 7), min(ny, 7)
    xs = np.linspace(x_min + inset, x_max - inset, nx)
    ys = np.linspace(y_min + inset, y_max - inset, ny) if ny > 1 else [(y_min + y_max) / 2]
    boards = []
    for j, y in enumerate(ys):
        for i, x in enumerate(xs):
            jitter = rng.uniform(-0.15, 0.15, 2) * spacing / 3
            boards.append(_flatten(floor, len(boards), x + jitter[0], y + jitter[1], size))
    return boards


def _flatten(floor: Seafloor, marker_id: int, x: float, y: float, size: float) -> Board:
    """Level the floor under a board (and 4 cm around it, blended) at its median height."""
    half = size * (0.5 + BOARD_MARGIN) + 0.04
    rows, cols = floor.heights.shape
    c0 = max(int((x - half - floor.x0) / floor.cell), 0)
    c1 = min(int((x + half - floor.x0) / floor.cell) + 2, cols)
    r0 = max(int((y - half - floor.y0) / floor.cell), 0)
    r1 = min(int((y + half - floor.y0) / floor.cell) + 2, rows)
    patch = floor.heights[r0:r1, c0:c1]
    level = float(np.median(patch))
    yy, xx = np.mgrid[r0:r1, c0:c1]
    dx = np.abs(floor.x0 + xx * floor.cell - x) - (half - 0.04)
    dy = np.abs(floor.y0 + yy * floor.cell - y) - (half - 0.04)
    blend = np.clip(np.maximum(dx, dy) / 0.04, 0, 1)
    patch[:] = level * (1 - blend) + patch * blend
    return Board(marker_id, float(x), float(y), level, size)
