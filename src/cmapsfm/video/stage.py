"""The ``frames`` stage: a video's keyframes into ``WS/frames/``, with a record of every
frame's fate in ``WS/reports/frames.json``."""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import cv2

from ..core import atomic, progress
from ..core.errors import InputError
from ..core.executor import Executor
from ..core.options import FramesOptions, to_dict
from ..core.state import StageState
from ..core.workspace import Workspace
from ..image.imageio import write_image
from .decode import VideoInfo, probe, read_frames
from .keyframes import Decision, pick_keyframes

log = logging.getLogger(__name__)

#: Why frames are dropped, in the order the report lists them.
REASONS = ("blank", "blurred", "featureless", "duplicate")


@dataclass
class FramesResult:
    """How many frames were read, kept and dropped (``dropped``: ``{reason: count}``), where
    the keyframes are, and whether this run found them already extracted."""

    video: Path
    frames_dir: Path
    read: int
    kept: int
    dropped: dict[str, int]
    weak_links: list[str]
    seconds: float
    skipped: bool = False
    names: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        return {"video": str(self.video), "frames_dir": str(self.frames_dir),
                "read": self.read, "kept": self.kept, "dropped": self.dropped,
                "weak_links": self.weak_links, "seconds": round(self.seconds, 2),
                "already_done": self.skipped}

    def message(self) -> str:
        dropped = ", ".join(f"{n} {reason}" for reason, n in self.dropped.items() if n)
        return (f"{self.video.name}: {self.read} frames read, {self.kept} kept"
                + (f", dropped {dropped}" if dropped else "")
                + (" (already extracted)" if self.skipped else f", in {self.seconds:.1f} s")
                + f" -> {self.frames_dir}")


def frame_name(decision: Decision, stem: str, suffix: str) -> str:
    """``<stem>_<index>_<HH-MM-SS.mmm>.<suffix>``: sorts in capture order, and says when."""
    return Workspace.frame_name(stem, decision.frame.index, decision.frame.seconds, suffix)


def _recipe(video: Path, opts: FramesOptions) -> dict:
    stat = video.stat()
    return {"video": str(video), "bytes": stat.st_size, "mtime_ns": stat.st_mtime_ns,
            "options": to_dict(opts)}


@progress.logged("frames")
def extract_frames(ws: Workspace, opts: FramesOptions | None = None, *,
                   executor: Executor | None = None) -> FramesResult:
    """Decode ``ws.video`` once, keep its keyframes (see :mod:`.keyframes`) in
    ``ws.frames_dir``, and record what became of every frame in ``ws.frames_report``.

    Parameters
    ----------
    ws
        A workspace made for a video (``Workspace.create(root, video_file)``).
    opts
        Which frames to keep; the defaults when ``None``.
    executor
        Unused: decoding is one sequential stream. Taken so that every stage has the same
        signature.

    Returns
    -------
    FramesResult
        Counts from this run, or from the record when the keyframes of this video with these
        options are already in place (nothing is decoded again).

    Raises
    ------
    InputError
        The video cannot be opened, holds no frame, is truncated, or yields no keyframe.
    """
    del executor
    opts = opts or FramesOptions()
    if ws.video is None:
        raise InputError("not a video: this workspace was made for a folder of images", ws.root)
    ws.save_options("frames", opts)
    state = StageState.load(ws.frames_state, ["frames"])
    recipe = _recipe(ws.video, opts)
    if state.current("frames", recipe) and ws.frames_report.exists():
        record = atomic.read_json(ws.frames_report)
        names = [k["name"] for k in record["keyframes"]]
        if all(ws.frame_path(n).exists() for n in names):
            return FramesResult(ws.video, ws.frames_dir, record["read"], len(names),
                                record["dropped"], record["weak_links"], 0.0, True, names)
    state.invalidate("frames")
    start = time.perf_counter()
    info = probe(ws.video)
    frames_dir = ws.frames_dir
    frames_dir.mkdir(parents=True, exist_ok=True)
    ws.clear_partial(frames_dir)
    read, kept, reasons, weak = _pick_and_write(ws, opts, info)
    names = {k["name"] for k in kept}
    for stale in sorted(frames_dir.iterdir()):  # keyframes of earlier options
        if stale.name not in names and stale.is_file():
            ws.frame_path(stale.name).unlink()
    dropped = {reason: reasons.get(reason, 0) for reason in REASONS}
    atomic.write_json(ws.frames_report, {
        "video": str(ws.video), "fps": info.fps, "width": info.width, "height": info.height,
        "declared_frames": info.frames, "step": opts.step, "read": read, "kept": len(kept),
        "dropped": dropped, "weak_links": weak, "keyframes": kept})
    state.record("frames", recipe)
    for line in weak:
        log.warning("weak link: %s", line)
    return FramesResult(ws.video, frames_dir, read, len(kept), dropped, weak,
                        time.perf_counter() - start, False, [k["name"] for k in kept])


def _pick_and_write(ws: Workspace, opts: FramesOptions, info: VideoInfo
                    ) -> tuple[int, list[dict], Counter, list[str]]:
    """Decode once, writing each keyframe as it is chosen: ``(frames read, keyframe records
    in capture order, {reason: frames dropped}, weak links)``."""
    kept: list[dict] = []
    reasons: Counter[str] = Counter()
    weak: list[str] = []
    read = 0
    total = (info.frames + opts.step - 1) // opts.step if info.frames else None
    with progress.bar("frames", total) as advance:
        for decision in pick_keyframes(read_frames(ws.video, opts.step), opts):
            read += 1
            advance(1)
            if not decision.kept:
                reasons[decision.reason] += 1
                continue
            name = frame_name(decision, ws.video.stem, opts.format)
            path = ws.frame_path(name)
            if not path.exists():  # names are fixed by the video: a rerun's are the same
                write_image(path, cv2.cvtColor(decision.frame.pixels, cv2.COLOR_BGR2RGB),
                            jpeg_quality=opts.jpeg_quality)
            kept.append({"name": name, "index": decision.frame.index,
                         "seconds": round(decision.frame.seconds, 3),
                         "shared": _rounded(decision.shared),
                         "motion": _rounded(decision.motion)})
            if decision.note:
                weak.append(f"{name}: {decision.note}")
    if not kept:
        raise InputError(f"no keyframe in {read} frames ({_dropped_words(reasons)})", ws.video)
    return read, sorted(kept, key=lambda k: k["index"]), reasons, weak


def _rounded(value: float | None) -> float | None:
    return None if value is None else round(value, 4)


def _dropped_words(reasons: Counter) -> str:
    return ", ".join(f"{n} {r}" for r, n in reasons.items()) or "none decoded"
