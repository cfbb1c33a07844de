"""Atomic file writes: a reader (or a rerun after a kill) never sees a half-written file."""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

from .errors import WorkspaceError


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``.

    The temporary name keeps the suffix (some writers choose the format by it) and starts with
    ``.tmp-`` so listings skip it. On error it is removed and ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o644)
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (flushed to disk before the rename)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def write_text(path: str | Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))


def write_json(path: str | Path, data: dict) -> None:
    """Write ``data`` as indented JSON with sorted keys, atomically."""
    write_text(path, json.dumps(data, indent=1, sort_keys=True) + "\n")


def read_json(path: str | Path) -> dict:
    """The JSON object at ``path``; ``{}`` when there is no file (nothing done yet).

    Raises
    ------
    WorkspaceError
        The file exists but cannot be read or is not a JSON object: a record of finished work
        is never guessed at (read as empty, it would throw finished work away).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as err:
        raise damaged(path, err) from None
    if not isinstance(data, dict):
        raise damaged(path, "not a JSON object")
    return data


def damaged(path: Path, why: object) -> WorkspaceError:
    """The error for a workspace record that cannot be trusted."""
    reason = getattr(why, "strerror", None) or str(why).splitlines()[0]
    return WorkspaceError(f"workspace state damaged ({reason}); delete {path} to rebuild", path)


def replace_dir(new: Path, final: Path) -> None:
    """Put the folder ``new`` where ``final`` is, so that a reader (or a rerun after a kill)
    finds the old folder or the new one there, never neither and never a mix.

    On Linux the two are exchanged in one step (``renameat2`` with ``RENAME_EXCHANGE``) and the
    old one is then deleted; where that is not available, ``final`` is moved aside first and
    :func:`recover_dir` puts it back if a kill came between the two renames.
    """
    new, final = Path(new), Path(final)
    if not final.exists():
        os.rename(new, final)
    elif _exchange(new, final):
        shutil.rmtree(new)  # it holds the old folder now
    else:
        aside = _aside(final)
        shutil.rmtree(aside, ignore_errors=True)
        os.rename(final, aside)
        os.rename(new, final)
        shutil.rmtree(aside)


def recover_dir(final: Path) -> None:
    """Undo a :func:`replace_dir` that was killed between its two renames."""
    final = Path(final)
    aside = _aside(final)
    if aside.exists():
        if final.exists():
            shutil.rmtree(aside)
        else:
            os.rename(aside, final)


def _aside(final: Path) -> Path:
    return final.with_name(f".tmp-old-{final.name}")


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux 3.15+, glibc 2.28+); ``False`` where not supported."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    return renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b),
                     _RENAME_EXCHANGE) == 0
