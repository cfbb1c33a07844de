"""Hostile input, generated, beyond images: videos cut and flipped, config files of garbage or
of the right keys with wrong values, and workspaces whose records, ledgers, database or models
something outside the tool damaged.

Whatever the damage: an exit code the CLI documents, a failure in one line naming the file,
never a traceback or an internal error, never a hang (each run has a time limit), and the
inputs unchanged. A damaged workspace either recovers on a rerun (the damage made a step's
record stale, and the step is redone) or is named, exit 4, with what to do.
"""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import pytest
from click.testing import CliRunner
from conftest import SAMPLES, copy_samples, digest_tree, examples
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cmapsfm.cli import main
from cmapsfm.core import errors

SETTINGS = {"deadline": None, "derandomize": True, "database": None,
            "suppress_health_check": [HealthCheck.function_scoped_fixture,
                                      HealthCheck.too_slow]}


def _cli(*args, timeout: float = 300) -> subprocess.CompletedProcess:
    """The real command in its own process, stopped (a failed test) if it hangs."""
    return subprocess.run([sys.executable, "-m", "cmapsfm.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


@st.composite
def damaged(draw, data: bytes) -> bytes:
    """``data`` cut short, bits flipped, a span overwritten, emptied, or replaced by noise."""
    out = bytearray(data)
    kind = draw(st.sampled_from(["truncate", "flip", "overwrite", "empty", "noise"]))
    if kind == "truncate":
        out = out[:draw(st.integers(0, max(len(out) - 1, 0)))]
    elif kind == "flip" and out:
        for _ in range(draw(st.integers(1, 32))):
            i = draw(st.integers(0, len(out) - 1))
            out[i] ^= 1 << draw(st.integers(0, 7))
    elif kind == "overwrite" and out:
        start = draw(st.integers(0, len(out) - 1))
        span = draw(st.binary(min_size=1, max_size=64))
        out[start:start + len(span)] = span
    elif kind == "noise":
        out = bytearray(draw(st.binary(min_size=1, max_size=4096)))
    else:
        out = bytearray()
    return bytes(out)


def _no_trace(done) -> None:
    stderr = done.stderr
    assert "Traceback" not in stderr and "internal error" not in stderr, stderr


def _one_line_naming(done, path: Path) -> None:
    lines = [ln for ln in done.stderr.strip().splitlines() if ln.startswith("cmapsfm: error")]
    assert len(lines) == 1 and str(path) in lines[0], done.stderr


# -- videos ----------------------------------------------------------------------------------------
def _video(path: Path) -> bytes:
    """A 16-frame MJPG clip of the sample frames, 160 x 90, each held twice."""
    frames = [cv2.resize(cv2.imread(str(p)), (160, 90), interpolation=cv2.INTER_AREA)
              for p in sorted(SAMPLES.glob("*.jpg"))[:8]]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 5, (160, 90))
    for frame in frames:
        writer.write(frame)
        writer.write(frame)
    writer.release()
    return path.read_bytes()


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> bytes:
    return _video(tmp_path_factory.mktemp("clip") / "clip.avi")


@settings(max_examples=examples(6, 150), **SETTINGS)
@given(data=st.data())
def test_frames_survives_damaged_videos(tmp_path_factory, clip, data):
    root = tmp_path_factory.mktemp("video")
    video = root / "dive.avi"
    video.write_bytes(data.draw(damaged(clip)))
    before = hashlib.sha256(video.read_bytes()).hexdigest()
    done = _cli("frames", video, "-w", root / "ws", "-q", "--json")
    assert done.returncode in (errors.OK, errors.BAD_INPUT, errors.TOO_FEW_MATCHES), done.stderr
    _no_trace(done)
    if done.returncode != errors.OK:
        _one_line_naming(done, video)
    assert hashlib.sha256(video.read_bytes()).hexdigest() == before


# -- config files --------------------------------------------------------------------------------
GOOD_CONFIG = """[enhance]
clip_limit = 2.0
tiles = 4

[input]
on_error = "skip"
"""
KEYS = st.sampled_from(["clip_limit", "tiles", "max_size", "on_error", "jobs", "mapper",
                        "min_features", "executor", "nonsense", ""])
VALUES = st.one_of(st.integers(-10**12, 10**12), st.floats(allow_nan=True),
                   st.text(max_size=20), st.booleans(), st.lists(st.integers(), max_size=3))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(v), repr(v))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    return str(v).lower() if not isinstance(v, list) else "[" + ", ".join(map(str, v)) + "]"


@st.composite
def config_file(draw) -> tuple[str, bytes]:
    """``(suffix, bytes)``: a good config damaged, garbage, or known tables with wrong values."""
    kind = draw(st.sampled_from(["damaged", "tables", "yaml"]))
    if kind == "damaged":
        return draw(st.sampled_from([".toml", ".yaml"])), draw(damaged(GOOD_CONFIG.encode()))
    if kind == "yaml":
        text = draw(st.sampled_from(["- a\n- b\n", "enhance: [1, 2]\n", "a: &x [*x]\n",
                                     "enhance:\n  tiles: !!python/object:os.system x\n",
                                     "enhance: {tiles: -3}\n", ": :\n", "\t- x\n"]))
        return ".yaml", text.encode()
    tables = draw(st.dictionaries(st.sampled_from(["enhance", "select", "reconstruct", "input",
                                                   "executor", "bogus"]),
                                  st.dictionaries(KEYS, VALUES, max_size=3), max_size=3))
    lines = []
    for table, values in tables.items():
        lines.append(f"[{table}]")
        lines += [f'"{k}" = {_toml_value(v)}' for k, v in values.items()]
    return ".toml", "\n".join(lines).encode()


@pytest.fixture(scope="module")
def few_images(tmp_path_factory) -> Path:
    images = copy_samples(tmp_path_factory.mktemp("few") / "images", 2)
    for p in images.iterdir():  # small, so a config that works costs little
        cv2.imwrite(str(p), cv2.resize(cv2.imread(str(p)), (320, 180)))
    return images


@settings(max_examples=examples(20, 150), **SETTINGS)
@given(case=config_file())
def test_a_damaged_config_file_is_one_line_naming_it(tmp_path_factory, few_images, case):
    suffix, data = case
    root = tmp_path_factory.mktemp("config")
    config = root / f"cmapsfm{suffix}"
    config.write_bytes(data)
    before = digest_tree(few_images)
    done = CliRunner().invoke(main, ["enhance", str(few_images), "-w", str(root / "ws"),
                                     "-c", str(config), "-j", "1", "-q"])
    assert done.exit_code in (errors.OK, errors.USAGE), (done.stderr, done.exception)
    _no_trace(done)
    if done.exit_code == errors.USAGE:
        _one_line_naming(done, config)
    assert digest_tree(few_images) == before and config.read_bytes() == data


# -- workspaces ----------------------------------------------------------------------------------
RECONSTRUCT = ("--variant", "original", "--max-image-size", "320", "--repair", "off", "-j", "1",
               "-q")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A finished reconstruction of 4 sample frames at 320 px, and every file it wrote."""
    root = tmp_path_factory.mktemp("built")
    images = copy_samples(root / "images", 4)
    ws = root / "ws"
    done = _cli("reconstruct", images, "-w", ws, *RECONSTRUCT)
    assert done.returncode == 0, done.stderr
    files = sorted(str(p.relative_to(ws)) for p in ws.rglob("*")
                   if p.is_file() and p.name != ".lock")
    return images, ws, files


@pytest.mark.slow
@settings(max_examples=examples(6, 100), **SETTINGS)
@given(data=st.data())
def test_a_damaged_workspace_recovers_or_is_named(tmp_path_factory, built, data):
    images, ws0, files = built
    ws = tmp_path_factory.mktemp("damaged") / "ws"
    shutil.copytree(ws0, ws)
    target = ws / data.draw(st.sampled_from(files))
    if data.draw(st.booleans()):
        target.write_bytes(data.draw(damaged(target.read_bytes())))
    else:
        target.unlink()
    before = digest_tree(images)
    done = _cli("reconstruct", "-w", ws, *RECONSTRUCT)
    assert done.returncode in (errors.OK, errors.WORKSPACE, errors.TOO_FEW_MATCHES), done.stderr
    _no_trace(done)
    if done.returncode == errors.WORKSPACE:
        lines = [ln for ln in done.stderr.strip().splitlines() if ln.startswith("cmapsfm: error")]
        assert len(lines) == 1 and str(ws) in lines[0], done.stderr
    assert digest_tree(images) == before
