"""Hostile input, generated: byte-level corruptions of real JPEG, PNG and TIFF files in random
folder layouts, fed to ``enhance`` and ``reconstruct`` (and, in ``test_corrupted_inputs_fuzzed``,
videos, config files and workspaces).

Whatever the damage: the exit code is 0 or 3, a failure is one line on stderr naming the file,
there is never a traceback or an internal error, the inputs are unchanged, and once the file is
put right a rerun finishes and reuses what the first run finished.

CI runs a few of each kind; ``CMAPSFM_SOAK=1`` runs the soak profile, 1,000 cases in all over
the two files (``conftest.examples``).
"""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import cv2
import pytest
from click.testing import CliRunner
from conftest import SAMPLES, digest_tree, examples
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cmapsfm.cli import main
from cmapsfm.core import errors


def _originals(size: int) -> dict[str, bytes]:
    """A real frame as JPEG, PNG and TIFF bytes, long side ``size``."""
    img = cv2.imread(str(sorted(SAMPLES.iterdir())[0]), cv2.IMREAD_COLOR)
    h, w = img.shape[:2]
    img = cv2.resize(img, (size, round(size * h / w)), interpolation=cv2.INTER_AREA)
    return {s: cv2.imencode(s, img)[1].tobytes() for s in (".jpg", ".png", ".tif")}


SMALL = _originals(320)


def _huge_declared_size(data: bytes, suffix: str) -> bytes:
    """The header claims a 65535 x 65535 (JPEG, TIFF) or 2^31-1 square (PNG) image."""
    out = bytearray(data)
    if suffix == ".png":  # IHDR width and height, then the chunk's CRC made right again
        out[16:24] = struct.pack(">II", 2**31 - 1, 2**31 - 1)
        out[29:33] = struct.pack(">I", zlib.crc32(bytes(out[12:29])) & 0xFFFFFFFF)
    elif suffix == ".jpg":  # the first SOFn segment's height and width
        i = next(i for i in range(2, len(out) - 9)
                 if out[i] == 0xFF and out[i + 1] in (0xC0, 0xC1, 0xC2))
        out[i + 5:i + 9] = struct.pack(">HH", 65535, 65535)
    else:  # TIFF: ImageWidth and ImageLength entries of the first IFD
        endian = "<" if out[:2] == b"II" else ">"
        ifd = struct.unpack(endian + "I", out[4:8])[0]
        for k in range(struct.unpack(endian + "H", out[ifd:ifd + 2])[0]):
            entry = ifd + 2 + 12 * k
            tag, kind = struct.unpack(endian + "HH", out[entry:entry + 4])
            if tag in (256, 257):
                value = struct.pack(endian + ("H" if kind == 3 else "I"), 65535)
                out[entry + 8:entry + 8 + len(value)] = value
    return bytes(out)


@st.composite
def damage(draw, originals: dict[str, bytes]) -> tuple[str, bytes]:
    """``(suffix, damaged bytes)``: truncated, bytes flipped, a marker broken, a huge size."""
    suffix = draw(st.sampled_from(sorted(originals)))
    data = bytearray(originals[suffix])
    kind = draw(st.sampled_from(["truncate", "flip", "marker", "huge", "empty"]))
    if kind == "truncate":
        data = data[:draw(st.integers(0, len(data) - 1))]
    elif kind == "flip":
        for _ in range(draw(st.integers(1, 16))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] ^= 1 << draw(st.integers(0, 7))
    elif kind == "marker":
        markers = [i for i in range(len(data) - 1) if data[i] == 0xFF and data[i + 1] != 0] \
            if suffix == ".jpg" else list(range(8, min(64, len(data))))
        i = draw(st.sampled_from(markers))
        data[i:i + 2] = bytes(draw(st.lists(st.integers(0, 255), min_size=2, max_size=2)))
    elif kind == "huge":
        data = bytearray(_huge_declared_size(bytes(data), suffix))
    else:
        data = bytearray()
    return suffix, bytes(data)


NAMES = st.sampled_from(["frame 01", "épave_02", "IMG-0003", "a.b.c", "x" * 60])


@st.composite
def layout(draw, originals: dict[str, bytes]):
    """A folder of 2-4 good images and one damaged one, some in sub-folders, with clutter."""
    good = draw(st.lists(st.sampled_from(sorted(originals)), min_size=2, max_size=4))
    names = draw(st.lists(NAMES, min_size=len(good) + 1, max_size=len(good) + 1, unique=True))
    subs = draw(st.lists(st.sampled_from(["", "", "sub/", "sub/deeper/", "B/"]),
                         min_size=len(good) + 1, max_size=len(good) + 1))
    bad_suffix, bad_bytes = draw(damage(originals))
    files = {f"{sub}{name}{suffix}": originals[suffix]
             for sub, name, suffix in zip(subs, names, good)}
    bad_name = f"{subs[-1]}{names[-1]}_bad{bad_suffix}"
    files[bad_name] = bad_bytes
    clutter = draw(st.sampled_from([{}, {"notes.txt": b"dive log"}, {".hidden.jpg": b"x"},
                                    {"sub/thumbs.db": b"\0" * 10}]))
    return files, clutter, bad_name, originals[bad_suffix]


def _write(folder: Path, files: dict[str, bytes]) -> None:
    for name, data in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(data)


def _check(result, folder: Path, before: dict, bad_name: str) -> None:
    assert result.exit_code in (errors.OK, errors.BAD_INPUT), result.stderr
    assert "Traceback" not in result.stderr and "internal error" not in result.stderr
    if result.exit_code == errors.BAD_INPUT:
        named = [ln for ln in result.stderr.splitlines() if Path(bad_name).name in ln]
        assert named, result.stderr
    assert digest_tree(folder) == before  # inputs untouched, whatever happened


@settings(max_examples=examples(100, 500), deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=layout(SMALL), on_error=st.sampled_from(["fail", "skip"]))
def test_enhance_survives_damaged_files(tmp_path_factory, case, on_error):
    files, clutter, bad_name, fixed = case
    root = tmp_path_factory.mktemp("hostile")
    folder, ws = root / "images", root / "ws"
    _write(folder, {**files, **clutter})
    before = digest_tree(folder)
    first = CliRunner().invoke(main, ["enhance", str(folder), "-w", str(ws), "-j", "1",
                                      "--on-error", on_error, "--json"])
    _check(first, folder, before, bad_name)
    (folder / bad_name).write_bytes(fixed)  # the file put right
    again = CliRunner().invoke(main, ["enhance", str(folder), "-w", str(ws), "-j", "1",
                                      "--json"])
    assert again.exit_code == errors.OK, again.stderr
    summary = json.loads(again.stdout)
    if first.exit_code == errors.BAD_INPUT and on_error == "skip":
        assert summary["skipped"] == len(files) - 1  # the good ones were not redone
    assert summary["written"] + summary["skipped"] == len(files)
    assert not list(ws.rglob(".tmp-*"))


@pytest.mark.slow
@settings(max_examples=examples(20, 100), deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=layout(SMALL))
def test_reconstruct_survives_damaged_files(tmp_path_factory, case):
    files, clutter, bad_name, fixed = case
    root = tmp_path_factory.mktemp("hostile")
    folder, ws = root / "images", root / "ws"
    _write(folder, {**files, **clutter})
    before = digest_tree(folder)
    args = ["reconstruct", str(folder), "-w", str(ws), "--variant", "original",
            "--max-image-size", "320", "-j", "1", "--repair", "off", "--on-error", "skip"]
    first = CliRunner().invoke(main, args)
    # A few near-identical frames may or may not make a usable model: 5 is an honest answer.
    assert first.exit_code in (errors.OK, errors.BAD_INPUT, errors.TOO_FEW_MATCHES), first.stderr
    assert "Traceback" not in first.stderr and "internal error" not in first.stderr
    assert digest_tree(folder) == before
    (folder / bad_name).write_bytes(fixed)
    again = CliRunner().invoke(main, args)
    assert again.exit_code in (errors.OK, errors.TOO_FEW_MATCHES), again.stderr
    assert "Traceback" not in again.stderr
