"""Frames of a video, one at a time, through OpenCV's FFmpeg backend.

Only the frame being looked at is in memory. A file OpenCV cannot open as a video, one with no
frame, and one that ends well before the frame count its container declares (a truncated
copy) are :class:`~cmapsfm.core.errors.InputError` naming the file.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from ..core.errors import InputError

# FFmpeg's own messages ("overread", "invalid data") would precede the one-line error; it reads
# this before it first opens a file. A value the user set is left alone.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

#: Frames a video may end short of its declared count before it counts as truncated: containers
#: round their count (variable frame rates, edit lists).
COUNT_SLACK = 0.02


@dataclass(frozen=True)
class Frame:
    """One decoded frame: its index in the video, its time in seconds, its BGR ``uint8``
    pixels (H x W x 3)."""

    index: int
    seconds: float
    pixels: np.ndarray


@dataclass(frozen=True)
class VideoInfo:
    """What the container says: frames (0 when unknown), frames per second (0 when unknown),
    width and height in pixels."""

    frames: int
    fps: float
    width: int
    height: int


@contextlib.contextmanager
def _errors_only():
    """OpenCV's warnings off (a failed open warns before it returns), restored after."""
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(min(level, cv2.utils.logging.LOG_LEVEL_ERROR))
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(level)


def _open(path: Path) -> cv2.VideoCapture:
    if not path.is_file():
        raise InputError("no such video file", path)
    with _errors_only():
        capture = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not capture.isOpened():
        capture.release()
        raise InputError("cannot open as a video (not a video, corrupt, or a codec OpenCV's "
                         "FFmpeg does not decode)", path)
    return capture


def probe(path: str | Path) -> VideoInfo:
    """The container's frame count, frame rate and size, without decoding.

    Parameters
    ----------
    path : str or Path
        A video file OpenCV's FFmpeg backend reads.

    Returns
    -------
    VideoInfo

    Raises
    ------
    InputError
        OpenCV cannot open it (the message names the file).
    """
    capture = _open(Path(path))
    try:
        return _info(capture)
    finally:
        capture.release()


def _info(capture: cv2.VideoCapture) -> VideoInfo:
    frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    fps = float(capture.get(cv2.CAP_PROP_FPS))
    return VideoInfo(max(frames, 0), fps if np.isfinite(fps) and fps > 0 else 0.0,
                     int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
                     int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))


def read_frames(path: str | Path, step: int = 1) -> Iterator[Frame]:
    """Every ``step``-th frame of the video at ``path``, in order, one at a time.

    Frames in between are grabbed without being converted.

    Parameters
    ----------
    path : str or Path
    step : int
        At least 1.

    Yields
    ------
    Frame
        Its index, timestamp (s) and pixels, shape (H, W, 3), dtype uint8, BGR.

    Raises
    ------
    InputError
        The file cannot be opened, holds no frame, or ends more than :data:`COUNT_SLACK` short
        of its declared frame count (truncated).
    ValueError
        ``step`` below 1.
    """
    if step < 1:
        raise ValueError(f"step must be >= 1, got {step}")
    path = Path(path)
    capture = _open(path)
    try:
        info = _info(capture)
        index = 0
        while True:
            if not capture.grab():
                break
            if index % step == 0:
                ok, pixels = capture.retrieve()
                if not ok or pixels is None:
                    break
                seconds = (index / info.fps if info.fps
                           else capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0)
                yield Frame(index, seconds, _as_bgr8(pixels))
            index += 1
    finally:
        capture.release()
    if index == 0:
        raise InputError("the video holds no frame OpenCV can decode", path)
    if info.frames and index < info.frames * (1 - COUNT_SLACK) - 1:
        raise InputError(f"truncated or corrupt video: {index} of the {info.frames} frames "
                         "its container declares could be decoded", path)


def _as_bgr8(pixels: np.ndarray) -> np.ndarray:
    if pixels.dtype != np.uint8:
        pixels = (pixels >> 8).astype(np.uint8) if pixels.dtype == np.uint16 \
            else cv2.convertScaleAbs(pixels)
    if pixels.ndim == 2:
        return cv2.cvtColor(pixels, cv2.COLOR_GRAY2BGR)
    if pixels.shape[2] == 4:
        return cv2.cvtColor(pixels, cv2.COLOR_BGRA2BGR)
    return pixels
