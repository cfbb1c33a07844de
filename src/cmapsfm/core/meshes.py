"""Textured mesh files (Wavefront OBJ, binary glTF) with their vertex positions scaled; every
other byte (texture coordinates, faces, materials, images) kept."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from .errors import WorkspaceError

_GLB_MAGIC, _JSON_CHUNK, _BIN_CHUNK, _FLOAT = 0x46546C67, 0x4E4F534A, 0x004E4942, 5126


def scale_obj(path: str | Path, factor: float, out: str | Path) -> None:
    """``path`` into ``out`` with each ``v x y z`` line's position times ``factor``."""
    lines = Path(path).read_text(encoding="utf-8").splitlines(keepends=True)
    for k, line in enumerate(lines):
        if line.startswith("v "):
            values = line.split()
            values[1:4] = (repr(float(v) * factor) for v in values[1:4])
            lines[k] = " ".join(values) + "\n"
    Path(out).write_text("".join(lines), encoding="utf-8")


def scale_glb(path: str | Path, factor: float, out: str | Path) -> None:
    """``path`` (binary glTF 2) into ``out`` with every mesh's ``POSITION`` values, and their
    accessors' bounds, times ``factor`` (> 0).

    Raises
    ------
    WorkspaceError
        Not a binary glTF, or positions that are not tightly packed float triples.
    """
    if factor <= 0:
        raise ValueError(f"factor must be > 0, got {factor}")
    data = Path(path).read_bytes()
    magic, version, _ = struct.unpack_from("<III", data)
    if magic != _GLB_MAGIC or version != 2:
        raise WorkspaceError("not a binary glTF 2 file", path)
    json_length, kind = struct.unpack_from("<II", data, 12)
    bin_at = 20 + json_length
    bin_length, bin_kind = struct.unpack_from("<II", data, bin_at)
    if kind != _JSON_CHUNK or bin_kind != _BIN_CHUNK:
        raise WorkspaceError("binary glTF without a JSON and a BIN chunk", path)
    gltf = json.loads(data[20:bin_at])
    body = bytearray(data[bin_at + 8:bin_at + 8 + bin_length])
    positions = {p["attributes"]["POSITION"] for m in gltf.get("meshes", [])
                 for p in m["primitives"] if "POSITION" in p["attributes"]}
    for index in positions:
        accessor = gltf["accessors"][index]
        view = gltf["bufferViews"][accessor["bufferView"]]
        if accessor["componentType"] != _FLOAT or accessor["type"] != "VEC3" or \
                view.get("byteStride", 12) != 12:
            raise WorkspaceError("glTF positions are not packed float triples", path)
        start = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
        values = np.frombuffer(body, "<f4", 3 * accessor["count"], start) * np.float32(factor)
        body[start:start + values.nbytes] = values.astype("<f4").tobytes()
        for bound in ("min", "max"):  # factor > 0: the bounds stay the bounds
            if bound in accessor:
                accessor[bound] = [v * factor for v in accessor[bound]]
    text = json.dumps(gltf, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    chunks = (struct.pack("<II", len(text), _JSON_CHUNK) + text
              + struct.pack("<II", len(body), _BIN_CHUNK) + bytes(body))
    Path(out).write_bytes(struct.pack("<III", _GLB_MAGIC, 2, 12 + len(chunks)) + chunks)
