"""Small drawing helpers shared by the contact sheet and the HTML report."""

from __future__ import annotations

import cv2
import numpy as np


def as_rgb8(img: np.ndarray) -> np.ndarray:
    """An 8-bit RGB copy of ``img`` (H, W), (H, W, 3) or (H, W, 4), uint8 or uint16."""
    if img.dtype == np.uint16:
        img = (img // 257).astype(np.uint8)
    if img.dtype != np.uint8:
        raise ValueError(f"expected uint8 or uint16, got {img.dtype}")
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    return np.ascontiguousarray(img[..., :3])


def label(tile: np.ndarray, text: str, scale: float = 0.45) -> None:
    """Write ``text`` in white on a black box in ``tile``'s top-left corner (in place)."""
    font, thick = cv2.FONT_HERSHEY_SIMPLEX, 1
    (tw, th), base = cv2.getTextSize(text, font, scale, thick)
    cv2.rectangle(tile, (0, 0), (tw + 8, th + base + 6), (0, 0, 0), -1)
    cv2.putText(tile, text, (4, th + 4), font, scale, (255, 255, 255), thick, cv2.LINE_AA)
