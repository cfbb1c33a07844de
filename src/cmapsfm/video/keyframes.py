"""Which frames of a video become keyframes, decided in one pass with a short look-ahead.

A frame is dropped when it is

- **blank**: its gray levels hardly vary (a black lead-in, a lens cap, a flash-out);
- **blurred**: its sharpness (variance of the Laplacian) is below ``blur_ratio`` times the
  median of its ``blur_window`` neighbours on each side, so a murky stretch of the dive is
  judged against itself, not against one global threshold;
- **featureless**: fewer than :data:`MIN_TRACKS` corners to follow;
- a **near-duplicate**: the corners of the last keyframe, followed frame to frame (pyramidal
  Lucas-Kanade with a forward-backward check), moved less than ``min_motion`` of the long side.

A frame that moved enough becomes the next keyframe. Before the share of the last keyframe's
corners still followed falls below ``min_overlap`` the last frame above it is kept instead,
so consecutive keyframes share enough to verify. Memory holds the look-ahead (``blur_window``
frames) and one held-back frame, whatever the video's length.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Iterable, Iterator

import cv2
import numpy as np

from ..core.options import FramesOptions
from .decode import Frame

#: Fewest corners a keyframe needs for its successors' motion to be measured.
MIN_TRACKS = 20
#: Corners followed from each keyframe.
MAX_TRACKS = 500
#: Largest forward-backward disagreement (analysis pixels) of a followed corner.
MAX_ROUND_TRIP = 1.0
_LK = dict(winSize=(21, 21), maxLevel=4,
           criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))


@dataclass(frozen=True)
class Decision:
    """What became of one frame: ``reason`` is ``keyframe``, ``blank``, ``blurred``,
    ``featureless`` or ``duplicate``; ``shared`` and ``motion`` are measured against the
    previous keyframe (``None`` where not measured); ``note`` explains a keyframe kept below
    the overlap target."""

    frame: Frame
    reason: str
    shared: float | None = None
    motion: float | None = None
    note: str = ""

    @property
    def kept(self) -> bool:
        return self.reason == "keyframe"


def analysis_gray(pixels: np.ndarray, long_side: int) -> np.ndarray:
    """``pixels`` (H x W x 3 BGR or H x W, ``uint8``) as gray ``uint8`` with its long side at
    most ``long_side`` (area interpolation)."""
    if pixels.dtype != np.uint8 or pixels.ndim not in (2, 3):
        raise ValueError(f"expected an H x W (x 3) uint8 image, got {pixels.dtype} "
                         f"{pixels.shape}")
    if long_side < 1:
        raise ValueError(f"long_side must be >= 1, got {long_side}")
    gray = cv2.cvtColor(pixels, cv2.COLOR_BGR2GRAY) if pixels.ndim == 3 else pixels
    scale = long_side / max(gray.shape)
    if scale < 1:
        size = (max(1, round(gray.shape[1] * scale)), max(1, round(gray.shape[0] * scale)))
        gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
    return gray


def sharpness(gray: np.ndarray) -> float:
    """Variance of the Laplacian of a gray ``uint8`` image (higher is sharper)."""
    if gray.ndim != 2:
        raise ValueError(f"expected a gray H x W image, got shape {gray.shape}")
    return float(cv2.Laplacian(gray, cv2.CV_32F).var())


class Tracker:
    """The corners of one keyframe, followed through the frames after it."""

    def __init__(self, gray: np.ndarray) -> None:
        corners = cv2.goodFeaturesToTrack(gray, MAX_TRACKS, 0.01, 8)
        self.origin = corners if corners is not None else np.zeros((0, 1, 2), np.float32)
        self.current = self.origin.copy()
        self.initial = len(self.origin)
        self._gray = gray
        self._long_side = max(gray.shape)

    def follow(self, gray: np.ndarray) -> tuple[float, float]:
        """Follow the corners into ``gray``: ``(share of the keyframe's corners still
        followed, their median displacement from the keyframe as a fraction of the long
        side)``."""
        if len(self.current):
            ahead, found, _ = cv2.calcOpticalFlowPyrLK(self._gray, gray, self.current, None,
                                                       **_LK)
            back, found_back, _ = cv2.calcOpticalFlowPyrLK(gray, self._gray, ahead, None,
                                                           **_LK)
            ok = (found[:, 0] == 1) & (found_back[:, 0] == 1) & (
                np.linalg.norm(back - self.current, axis=2)[:, 0] < MAX_ROUND_TRIP)
            self.origin, self.current = self.origin[ok], ahead[ok]
        self._gray = gray
        if not len(self.current):
            return 0.0, 0.0
        moved = np.linalg.norm(self.current - self.origin, axis=2)[:, 0]
        return len(self.current) / self.initial, float(np.median(moved)) / self._long_side


@dataclass
class _Seen:
    frame: Frame
    gray: np.ndarray
    sharpness: float
    blank: bool


class _Chooser:
    """The motion and overlap rules over the sharp frames, in order."""

    def __init__(self, opts: FramesOptions) -> None:
        self.opts = opts
        self.tracker: Tracker | None = None
        self.held: tuple[_Seen, float, float] | None = None  # the last near-duplicate

    def take(self, seen: _Seen) -> Iterator[Decision]:
        if self.tracker is None:
            yield self._keep(seen)
            return
        shared, motion = self.tracker.follow(seen.gray)
        if shared < self.opts.min_overlap:
            if self.held is not None:  # the last frame above the target goes first
                held, held_shared, held_motion = self.held
                self.held = None
                decision = self._keep(held, held_shared, held_motion)
                yield decision
                if decision.kept:
                    shared, motion = self.tracker.follow(seen.gray)
            if shared < self.opts.min_overlap:
                yield self._keep(seen, shared, motion,
                                 f"shares {shared:.0%} of the previous keyframe's tracked "
                                 f"features (target {self.opts.min_overlap:.0%})")
                return
        if motion >= self.opts.min_motion:
            if self.held is not None:
                yield Decision(self.held[0].frame, "duplicate", self.held[1], self.held[2])
                self.held = None
            yield self._keep(seen, shared, motion)
            return
        if self.held is not None:
            yield Decision(self.held[0].frame, "duplicate", self.held[1], self.held[2])
        self.held = (seen, shared, motion)

    def finish(self) -> Iterator[Decision]:
        """The held-back frame: a near-duplicate of the last keyframe, so dropped."""
        if self.held is not None:
            yield Decision(self.held[0].frame, "duplicate", self.held[1], self.held[2])
            self.held = None

    def _keep(self, seen: _Seen, shared: float | None = None, motion: float | None = None,
              note: str = "") -> Decision:
        tracker = Tracker(seen.gray)
        if tracker.initial < MIN_TRACKS:
            return Decision(seen.frame, "featureless", shared, motion)
        self.tracker = tracker
        return Decision(seen.frame, "keyframe", shared, motion, note)


def pick_keyframes(frames: Iterable[Frame], opts: FramesOptions | None = None
                   ) -> Iterator[Decision]:
    """Which frames of a video to keep, in one streaming pass.

    Parameters
    ----------
    frames : iterable of Frame
        In capture order (:func:`cmapsfm.video.decode.read_frames`); only ``opts.blur_window``
        frames ahead and the last keyframe are held.
    opts : FramesOptions, optional
        Blank, blur, motion and overlap thresholds.

    Yields
    ------
    Decision
        One per frame, kept or dropped with why, in order of decision (which may differ from
        capture order by the look-ahead).
    """
    opts = opts or FramesOptions()
    window = opts.blur_window
    ahead: deque[_Seen] = deque()
    behind: deque[float] = deque(maxlen=window)  # sharpness of recent non-blank frames
    chooser = _Chooser(opts)

    def decide(seen: _Seen) -> Iterator[Decision]:
        if seen.blank:
            yield Decision(seen.frame, "blank")
            return
        around = list(behind) + [s.sharpness for s in list(ahead)[:window] if not s.blank]
        behind.append(seen.sharpness)
        if around and seen.sharpness < opts.blur_ratio * float(np.median(around)):
            yield Decision(seen.frame, "blurred")
            return
        yield from chooser.take(seen)

    for frame in frames:
        gray = analysis_gray(frame.pixels, opts.analysis_size)
        ahead.append(_Seen(frame, gray, sharpness(gray), float(gray.std()) < opts.blank_std))
        if len(ahead) > window:
            yield from decide(ahead.popleft())
    while ahead:
        yield from decide(ahead.popleft())
    yield from chooser.finish()
