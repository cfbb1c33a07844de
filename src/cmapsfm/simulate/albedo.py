"""The floor's albedo seen from above: crops of real photos, recoloured to neutral, with
coral heads tinted, and the markers' boards painted on."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..image.imageio import read_image, scan_images
from .seafloor import BOARD_MARGIN, Board, Seafloor, noise


def load_photos(folder: Path | None, rng: np.random.Generator, *, limit: int = 40,
                size: int = 768) -> list[np.ndarray]:
    """Up to ``limit`` photos of ``folder`` (chosen at random), each ``(h, w, 3)`` float32
    in [0, 1] with its long side ``size``, recoloured to a neutral mean (gray world) and a
    common contrast: the water, not the photo, gives the frames their colour. ``None``:
    band-limited noise in their place."""
    if folder is None:
        return [_noise_photo(rng, size) for _ in range(8)]
    names = scan_images(folder).names
    chosen = rng.choice(len(names), min(limit, len(names)), replace=False)
    photos = []
    for k in sorted(chosen):
        image = read_image(folder / names[k], at_least=size)
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, 2)
        image = image[..., :3].astype(np.float32) / (65535.0 if image.dtype == np.uint16
                                                       else 255.0)
        scale = size / max(image.shape[:2])
        image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        photos.append(_neutral(image))
    return photos


def _neutral(image: np.ndarray) -> np.ndarray:
    """Each channel to the same mean (0.4), the gray level's spread to 0.14."""
    image = image / np.maximum(image.reshape(-1, 3).mean(0), 1e-3) * 0.4
    gray = image.mean(2, keepdims=True)
    return np.clip(0.4 + (image - 0.4) * 0.14 / max(float(gray.std()), 1e-3), 0.02, 1.0)


def _noise_photo(rng: np.random.Generator, size: int) -> np.ndarray:
    gray = sum(w * noise((size, size), cells, rng) for w, cells in
               ((1.0, 96), (0.6, 24), (0.4, 6), (0.3, 2)))
    tint = rng.uniform(0.85, 1.15, 3).astype(np.float32)
    return _neutral(np.clip(0.4 + 0.1 * gray[..., None] * tint, 0.02, 1.0))


def make_albedo(floor: Seafloor, texel: float, photos: list[np.ndarray],
                rng: np.random.Generator, *, patch_m: float = 0.7) -> np.ndarray:
    """The albedo over ``floor``'s extent, ``texel`` metres a pixel: ``(rows, cols, 3)``
    uint8 sRGB, row 0 at the south edge (``y_min``), like ``floor.heights``."""
    x_min, y_min, x_max, y_max = floor.extent
    cols, rows = int(np.ceil((x_max - x_min) / texel)) + 1, \
        int(np.ceil((y_max - y_min) / texel)) + 1
    acc = np.zeros((rows, cols, 3), np.float32)
    weight = np.zeros((rows, cols), np.float32)
    side = int(round(patch_m / texel))
    window = np.outer(*(2 * [np.sin(np.linspace(0, np.pi, side + 2)[1:-1]) ** 2 + 1e-3]))
    step = int(side * 0.6)
    for r in range(-side // 2, rows, step):
        for c in range(-side // 2, cols, step):
            patch = _patch(photos[int(rng.integers(len(photos)))], side, rng)
            r0, c0 = max(r, 0), max(c, 0)
            r1, c1 = min(r + side, rows), min(c + side, cols)
            if r1 <= r0 or c1 <= c0:
                continue
            w = window[r0 - r:r1 - r, c0 - c:c1 - c].astype(np.float32)
            acc[r0:r1, c0:c1] += patch[r0 - r:r1 - r, c0 - c:c1 - c] * w[..., None]
            weight[r0:r1, c0:c1] += w
    albedo = acc / np.maximum(weight, 1e-6)[..., None]
    albedo *= _coral_tint(floor, (rows, cols), rng)
    return np.clip(albedo * 255 + 0.5, 0, 255).astype(np.uint8)


def _patch(photo: np.ndarray, side: int, rng: np.random.Generator) -> np.ndarray:
    """A random crop of ``photo``, turned and scaled to ``side`` x ``side``, a little
    recoloured."""
    h, w = photo.shape[:2]
    crop = int(min(h, w) * rng.uniform(0.35, 0.7))
    y, x = int(rng.integers(h - crop + 1)), int(rng.integers(w - crop + 1))
    turn = cv2.getRotationMatrix2D((crop / 2, crop / 2), rng.uniform(0, 360), 1.0)
    piece = cv2.warpAffine(photo[y:y + crop, x:x + crop], turn, (crop, crop),
                           borderMode=cv2.BORDER_REFLECT)
    piece = cv2.resize(piece, (side, side), interpolation=cv2.INTER_AREA if crop > side
                       else cv2.INTER_LINEAR)
    return piece * rng.uniform(0.85, 1.15, 3).astype(np.float32)


def _coral_tint(floor: Seafloor, shape: tuple[int, int], rng: np.random.Generator
                ) -> np.ndarray:
    """Per-texel colour factors: what stands above the local floor (coral heads, ledges'
    tops) tinted warm, the hollows a little paler (sand)."""
    h = floor.heights
    base = cv2.GaussianBlur(h, (0, 0), 0.5 / floor.cell)
    relief = cv2.resize(h - base, shape[::-1], interpolation=cv2.INTER_LINEAR)
    coral = np.clip(relief / 0.1, 0, 1)[..., None]
    sand = np.clip(-relief / 0.05, 0, 1)[..., None]
    warm = np.array(rng.choice([[1.25, 0.85, 0.8], [1.15, 1.0, 0.7], [1.1, 0.8, 1.0]]),
                    np.float32)
    return (1 + coral * (warm - 1)) * (1 + 0.25 * sand)


def paint_boards(albedo: np.ndarray, floor: Seafloor, texel: float, boards: list[Board],
                 dictionary: str = "DICT_4X4_50") -> list[Board]:
    """Paint each board (black code on white, with its white margin) into ``albedo``, its
    top towards +y (the albedo's rows run towards +y, so the code is flipped). Returns the
    boards as painted: centred on the texel grid, their size a whole number of texels
    (boards that would cross the albedo's edge are left out)."""
    aruco = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    painted = []
    for board in boards:
        inner = int(round(board.size / texel))
        margin = int(round(board.size * BOARD_MARGIN / texel))
        code = cv2.aruco.generateImageMarker(aruco, board.marker_id, inner)
        tile = np.full((inner + 2 * margin,) * 2, 240, np.uint8)
        tile[margin:margin + inner, margin:margin + inner] = np.where(code > 127, 240, 15)
        tile = tile[::-1]  # row 0 of the albedo is the south edge
        n = tile.shape[0]
        c0 = int(round((board.x - floor.x0) / texel)) - n // 2
        r0 = int(round((board.y - floor.y0) / texel)) - n // 2
        if r0 < 0 or c0 < 0 or r0 + n > albedo.shape[0] or c0 + n > albedo.shape[1]:
            continue
        albedo[r0:r0 + n, c0:c0 + n] = tile[..., None]
        # texel k's centre is at x0 + k * texel; the square's edges half a texel outside
        painted.append(Board(board.marker_id, floor.x0 + (c0 + (n - 1) / 2) * texel,
                             floor.y0 + (r0 + (n - 1) / 2) * texel, board.z, inner * texel))
    return painted
