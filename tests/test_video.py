"""Video in: keyframes picked from videos made here from the sample frames (held frames,
motion-blurred ones, a black lead-in), bad videos named with exit 3, the frames guarded."""

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import SAMPLES

from cmapsfm.core.errors import InputError, WorkspaceError
from cmapsfm.core.options import FramesOptions
from cmapsfm.core.workspace import Workspace, write_guard
from cmapsfm.image.imageio import read_image
from cmapsfm.video.decode import Frame, read_frames
from cmapsfm.video.keyframes import pick_keyframes
from cmapsfm.video.stage import extract_frames

#: The sample frames are 1 s apart on a slow crawler: 1-2 % of the width between them.
SAMPLE_MOTION = FramesOptions(min_motion=0.005)


def motion_blur(img: np.ndarray, length: int = 31) -> np.ndarray:
    kernel = np.zeros((1, length), np.float32)
    kernel[0] = 1 / length
    return cv2.filter2D(img, -1, kernel)


def dive(count: int, size: tuple[int, int] = (640, 360)) -> tuple[list[np.ndarray], list[str]]:
    """A dive made of ``count`` sample frames: 6 black frames, then each frame held 3 times,
    a motion-blurred copy of the next frame before each but the first. Returns the BGR frames
    and what each one is (``black``, ``blur<i>``, ``f<i>``)."""
    distinct = [cv2.resize(cv2.imread(str(p)), size, interpolation=cv2.INTER_AREA)
                for p in sorted(SAMPLES.glob("*.jpg"))[:count]]
    frames, labels = [np.zeros_like(distinct[0])] * 6, ["black"] * 6
    for i, img in enumerate(distinct):
        if i:
            frames.append(motion_blur(img))
            labels.append(f"blur{i}")
        frames += [img] * 3
        labels += [f"f{i}"] * 3
    return frames, labels


def write_video(path: Path, frames: list[np.ndarray], fourcc: str, fps: float = 10) -> Path:
    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (width, height))
    assert writer.isOpened(), f"OpenCV cannot write {fourcc}"
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path


@pytest.mark.parametrize("fourcc,suffix", [("MJPG", ".avi"), ("mp4v", ".mp4")])
def test_the_keyframes_are_the_distinct_sharp_frames_each_once(tmp_path, fourcc, suffix):
    frames, labels = dive(6)
    video = write_video(tmp_path / f"dive{suffix}", frames, fourcc)
    decisions = sorted(pick_keyframes(read_frames(video), SAMPLE_MOTION),
                       key=lambda d: d.frame.index)
    assert [d.frame.index for d in decisions] == list(range(len(frames)))
    kept = [labels[d.frame.index] for d in decisions if d.kept]
    assert kept == [f"f{i}" for i in range(6)]
    for d in decisions:
        label = labels[d.frame.index]
        if label == "black":
            assert d.reason == "blank"
        elif label.startswith("blur"):
            assert d.reason == "blurred"
        elif not d.kept:
            assert d.reason == "duplicate" and d.motion < SAMPLE_MOTION.min_motion


def test_the_picker_holds_only_its_look_ahead(tmp_path):
    frames, _ = dive(4)
    pulled = []

    def stream():
        for i, pixels in enumerate(frames):
            pulled.append(i)
            yield Frame(i, i / 10, pixels)

    opts = FramesOptions(min_motion=0.005, blur_window=3)
    most_ahead = 0
    for decided, _ in enumerate(pick_keyframes(stream(), opts), 1):
        most_ahead = max(most_ahead, len(pulled) - decided)
    assert len(pulled) == len(frames)
    # The look-ahead, the frame being decided and the one held back: no more.
    assert most_ahead <= opts.blur_window + 2


def test_consecutive_keyframes_keep_the_overlap_target(tmp_path):
    """A slow pan across one wide picture, with a motion target the overlap reaches first:
    each keyframe still shares the target with the one before."""
    wide = cv2.imread(str(sorted(SAMPLES.glob("*.jpg"))[0]))
    wide = cv2.resize(wide, (1600, 900))
    frames = [np.ascontiguousarray(wide[200:560, x:x + 640]) for x in range(0, 960, 12)]
    opts = FramesOptions(min_motion=0.9, min_overlap=0.6)
    keyframes = sorted((d for d in pick_keyframes(
        (Frame(i, i / 25, f) for i, f in enumerate(frames)), opts) if d.kept),
        key=lambda d: d.frame.index)
    assert len(keyframes) >= 3  # the pan crosses the picture 1.5 times
    assert all(d.shared >= opts.min_overlap for d in keyframes[1:])
    assert all(not d.note for d in keyframes)


def test_a_video_that_moves_too_fast_keeps_its_frames_and_says_so(tmp_path):
    far_apart = [cv2.resize(cv2.imread(str(p)), (640, 360), interpolation=cv2.INTER_AREA)
                 for p in sorted(SAMPLES.glob("*.jpg"))[::4]]
    decisions = list(pick_keyframes((Frame(i, i, f) for i, f in enumerate(far_apart)),
                                    SAMPLE_MOTION))
    kept = [d for d in decisions if d.kept]
    assert len(kept) == len(far_apart)  # nothing better to keep: every frame, connected
    weak = [d for d in kept[1:] if d.shared < SAMPLE_MOTION.min_overlap]
    assert weak and all("target 50%" in d.note for d in weak)


def test_frames_stage_writes_names_in_capture_order_and_resumes(tmp_path):
    frames, labels = dive(5)
    video = write_video(tmp_path / "dive.avi", frames, "MJPG")
    ws = Workspace.create(tmp_path / "ws", video)
    result = extract_frames(ws, SAMPLE_MOTION)
    assert (result.read, result.kept) == (len(frames), 5)
    assert result.dropped == {"blank": 6, "blurred": 4, "featureless": 0, "duplicate": 10}
    names = sorted(p.name for p in ws.frames_dir.iterdir())
    assert names == result.names
    indices = [labels.index(f"f{i}") for i in range(5)]
    assert names == [f"dive_{i:07d}_00-00-{i // 10:02d}.{i % 10 * 100:03d}.jpg" for i in indices]
    # Each keyframe is its distinct frame at full size (through the video's codec and JPEG).
    sources = [cv2.cvtColor(frames[i], cv2.COLOR_BGR2RGB).astype(int) for i in indices]
    for i, name in enumerate(names):
        kept = read_image(ws.frame_path(name))
        assert kept.shape == sources[i].shape
        errors = [np.abs(kept - s).mean() for s in sources]
        assert errors[i] < 8 and int(np.argmin(errors)) == i
    record = json.loads(ws.frames_report.read_text())
    assert [k["name"] for k in record["keyframes"]] == names
    stamps = {n: ws.frame_path(n).stat().st_mtime_ns for n in names}

    again = extract_frames(Workspace.open(ws.root), SAMPLE_MOTION)
    assert again.skipped and again.kept == 5
    assert {n: ws.frame_path(n).stat().st_mtime_ns for n in names} == stamps

    fewer = extract_frames(ws, FramesOptions(min_motion=0.03))  # other options: picked again
    assert not fewer.skipped and fewer.kept < 5
    assert sorted(p.name for p in ws.frames_dir.iterdir()) == fewer.names


def test_the_video_and_its_frames_are_inputs_to_every_other_writer(tmp_path):
    frames, _ = dive(3)
    root = tmp_path / "ws"
    root.mkdir()
    video = write_video(root / "dive.avi", frames, "MJPG")  # beside the outputs: allowed
    ws = Workspace.create(root, video)
    assert ws.source == root / "frames"
    extract_frames(ws, SAMPLE_MOTION)
    with pytest.raises(WorkspaceError):
        write_guard(root / "dive.avi", *ws.inputs)
    with pytest.raises(WorkspaceError):
        write_guard(ws.source / "x.jpg", *ws.models().inputs)
    with pytest.raises(WorkspaceError):  # the workspace's root holds the video
        write_guard(root, *ws.inputs)
    ws.enhanced_dir.mkdir()  # the other outputs are free
    other = tmp_path / "other"
    (other / "frames").mkdir(parents=True)
    inside = other / "frames" / "clip.avi"
    inside.write_bytes(video.read_bytes())
    with pytest.raises(WorkspaceError, match="lies in the workspace's frames"):
        Workspace.create(other, inside)
    with pytest.raises(WorkspaceError, match="made for"):
        Workspace.create(root, SAMPLES)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cmapsfm.cli", *args], capture_output=True,
                          text=True, env={**os.environ, "CMAPSFM_FRAMES_MIN_MOTION": "0.005"})


@pytest.mark.parametrize("damage", ["random", "truncated", "missing"])
def test_a_bad_video_is_one_line_naming_it_and_exit_3(tmp_path, damage):
    frames, _ = dive(4)
    good = write_video(tmp_path / "good.avi", frames, "MJPG")
    bad = tmp_path / "bad.avi"
    if damage == "random":
        bad.write_bytes(np.random.default_rng(0).bytes(200_000))
    elif damage == "truncated":
        bad.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    proc = _cli("frames", str(bad), "-w", str(tmp_path / "ws"), "-q")
    assert proc.returncode == 3, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"cmapsfm: error: {bad}:"), proc.stderr
    with pytest.raises(InputError):
        list(read_frames(bad))


@pytest.mark.slow
def test_run_on_a_video_registers_every_keyframe(tmp_path):
    frames, _ = dive(8, size=(1280, 720))
    video = write_video(tmp_path / "dive.mp4", frames, "mp4v", fps=5)
    ws = tmp_path / "ws"
    # The frames stage and the pipeline after it are under test, not the race: no selection.
    proc = _cli("run", str(video), "-w", str(ws), "--json", "--variant", "original",
                "--max-image-size", "960")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["frames"]["kept"] == 8
    assert summary["frames"]["dropped"]["blurred"] == 7
    assert summary["registered_images"] == 8 == summary["images"]
