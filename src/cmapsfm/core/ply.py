"""PLY files as COLMAP writes them (binary little-endian or ASCII): the vertex table read, and
scaled."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import WorkspaceError
from .similarity import Similarity

_TYPES = {"float": "f4", "float32": "f4", "double": "f8", "float64": "f8", "uchar": "u1",
          "uint8": "u1", "char": "i1", "int8": "i1", "ushort": "u2", "uint16": "u2",
          "short": "i2", "int16": "i2", "uint": "u4", "uint32": "u4", "int": "i4", "int32": "i4"}


def _header(path: Path) -> tuple[str, int, list[tuple[str, str]], int]:
    """(format, vertex count, vertex properties, header length in bytes)."""
    fmt, counts, props, end = _elements(path)
    return fmt, counts.get("vertex", 0), props, end


def _elements(path: Path) -> tuple[str, dict[str, int], list[tuple[str, str]], int]:
    """(format, the count of each element, vertex properties, header length in bytes)."""
    with open(path, "rb") as f:
        head = f.read(65536)
    end = head.index(b"end_header") + len(b"end_header")
    end += 2 if head[end:end + 2] == b"\r\n" else 1
    fmt, counts, props, in_vertex = "ascii", {}, [], False
    for line in head[:end].decode("ascii", "replace").splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            in_vertex = parts[1] == "vertex"
            counts[parts[1]] = int(parts[2])
        elif parts[0] == "property" and in_vertex and parts[1] != "list":
            props.append((parts[2], _TYPES[parts[1]]))
    return fmt, counts, props, end


def vertex_count(path: str | Path) -> int:
    """Vertices declared in the header.

    Raises
    ------
    WorkspaceError
        The file is missing, unreadable or not a PLY.
    """
    return _counts(path).get("vertex", 0)


def face_count(path: str | Path) -> int:
    """Faces declared in the header (0 for a point cloud); raises as :func:`vertex_count`."""
    return _counts(path).get("face", 0)


def _counts(path: str | Path) -> dict[str, int]:
    try:
        return _elements(Path(path))[1]
    except OSError as err:
        raise WorkspaceError(f"cannot read point cloud: {err.strerror}", path) from None
    except (ValueError, KeyError, IndexError):
        raise WorkspaceError("not a PLY point cloud (damaged?)", path) from None


def read_vertices(path: str | Path) -> np.ndarray:
    """The vertex table as a structured array (fields ``x, y, z``, and colours if present)."""
    path = Path(path)
    fmt, count, props, offset = _header(path)
    if fmt == "ascii":
        header_lines = len(open(path, "rb").read(offset).splitlines())
        table = np.loadtxt(path, skiprows=header_lines, max_rows=count, dtype=float, ndmin=2)
        out = np.zeros(count, dtype=[(n, t) for n, t in props])
        for k, (n, _) in enumerate(props):
            out[n] = table[:, k]
        return out
    return np.fromfile(path, dtype=_binary_dtype(fmt, props), count=count, offset=offset)


def read_cloud(path: str | Path, grey: int = 160) -> tuple[np.ndarray, np.ndarray]:
    """A point cloud's ``(xyz, rgb)``: (N, 3) float64 and (N, 3) uint8, ``grey`` where the file
    has no colours."""
    v = read_vertices(path)
    xyz = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    if {"red", "green", "blue"} <= set(v.dtype.names):
        return xyz, np.stack([v["red"], v["green"], v["blue"]], axis=1).astype(np.uint8)
    return xyz, np.full((len(v), 3), grey, np.uint8)


def _binary_dtype(fmt: str, props: list[tuple[str, str]]) -> np.dtype:
    """A binary PLY's vertex record, in the file's byte order."""
    endian = "<" if fmt == "binary_little_endian" else ">"
    return np.dtype([(n, endian + t) for n, t in props])


def transform_vertices(path: str | Path, move: Similarity, out: str | Path) -> int:
    """Write ``path`` to ``out`` with every vertex's ``x, y, z`` moved by ``move`` and its
    normal ``nx, ny, nz`` (if any) turned (colours, faces and the header unchanged); the
    vertices moved.

    Raises
    ------
    WorkspaceError
        The file is not a PLY with ``x, y, z`` vertex properties.
    """
    path = Path(path)
    try:
        fmt, count, props, offset = _header(path)
    except (ValueError, KeyError, IndexError):
        raise WorkspaceError("not a PLY file (damaged?)", path) from None
    names = [n for n, _ in props]
    if not {"x", "y", "z"} <= set(names):
        raise WorkspaceError("PLY vertices have no x, y, z", path)
    normals = ("nx", "ny", "nz") if {"nx", "ny", "nz"} <= set(names) else None
    data = path.read_bytes()
    if fmt == "ascii":
        lines = data[offset:].decode("ascii").splitlines(keepends=True)
        table = np.array([ln.split() for ln in lines[:count]], dtype=object).reshape(count, -1)
        for cols, fn in ((("x", "y", "z"), move.points), (normals, move.directions)):
            if cols:
                at = [names.index(c) for c in cols]
                table[:, at] = [[repr(float(v)) for v in row]
                                for row in fn(table[:, at].astype(float))]
        body = "".join(" ".join(row) + "\n" for row in table).encode("ascii") \
            + "".join(lines[count:]).encode("ascii")
    else:
        dtype = _binary_dtype(fmt, props)
        vertices = np.frombuffer(data, dtype, count, offset).copy()
        for cols, fn in ((("x", "y", "z"), move.points), (normals, move.directions)):
            if cols:
                moved = fn(np.column_stack([vertices[c] for c in cols]))
                for k, c in enumerate(cols):
                    vertices[c] = moved[:, k]
        body = vertices.tobytes() + data[offset + count * dtype.itemsize:]
    with open(out, "wb") as f:
        f.write(data[:offset] + body)
    return count
