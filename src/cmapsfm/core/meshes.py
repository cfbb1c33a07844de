"""Textured mesh files (Wavefront OBJ, binary glTF) with their vertex positions moved by a
similarity and their normals turned; every other byte (texture coordinates, faces, materials,
images) kept."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from .errors import WorkspaceError
from .similarity import Similarity

_GLB_MAGIC, _JSON_CHUNK, _BIN_CHUNK, _FLOAT = 0x46546C67, 0x4E4F534A, 0x004E4942, 5126


def transform_obj(path: str | Path, move: Similarity, out: str | Path) -> None:
    """``path`` into ``out`` with each ``v x y z`` line moved and each ``vn`` line turned."""
    lines = Path(path).read_text(encoding="utf-8").splitlines(keepends=True)
    for kind, fn in (("v ", move.points), ("vn ", move.directions)):
        at = [k for k, line in enumerate(lines) if line.startswith(kind)]
        if not at:
            continue
        values = [lines[k].split() for k in at]
        moved = fn(np.array([v[1:4] for v in values], float))
        for k, v, xyz in zip(at, values, moved):
            lines[k] = " ".join([v[0], *(repr(float(c)) for c in xyz), *v[4:]]) + "\n"
    Path(out).write_text("".join(lines), encoding="utf-8")


def transform_glb(path: str | Path, move: Similarity, out: str | Path) -> None:
    """``path`` (binary glTF 2) into ``out`` with every mesh's ``POSITION`` values moved (their
    accessors' bounds made again) and its ``NORMAL`` values turned.

    Raises
    ------
    WorkspaceError
        Not a binary glTF, or positions or normals that are not packed float triples.
    """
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
    for attribute, fn in (("POSITION", move.points), ("NORMAL", move.directions)):
        for index in {p["attributes"][attribute] for m in gltf.get("meshes", [])
                      for p in m["primitives"] if attribute in p["attributes"]}:
            accessor = gltf["accessors"][index]
            view = gltf["bufferViews"][accessor["bufferView"]]
            if accessor["componentType"] != _FLOAT or accessor["type"] != "VEC3" or \
                    view.get("byteStride", 12) != 12:
                raise WorkspaceError(f"glTF {attribute} values are not packed float triples",
                                     path)
            start = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
            values = fn(np.frombuffer(body, "<f4", 3 * accessor["count"], start)
                        .reshape(-1, 3)).astype("<f4")
            body[start:start + values.nbytes] = values.tobytes()
            if "min" in accessor and len(values):
                accessor["min"] = values.min(axis=0).tolist()
                accessor["max"] = values.max(axis=0).tolist()
    text = json.dumps(gltf, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    chunks = (struct.pack("<II", len(text), _JSON_CHUNK) + text
              + struct.pack("<II", len(body), _BIN_CHUNK) + bytes(body))
    Path(out).write_bytes(struct.pack("<III", _GLB_MAGIC, 2, 12 + len(chunks)) + chunks)
