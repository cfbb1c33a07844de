"""The sparse models on disk: ``sparse/<k>``, largest first, written all at once and read back
with a damaged folder named."""

from __future__ import annotations

import shutil
from pathlib import Path

from ..core import atomic
from ..core.colmap import pycolmap
from ..core.errors import WorkspaceError
from ..core.workspace import ModelPaths


def write_models(paths: ModelPaths, models: list) -> None:
    """Replace ``sparse/`` with ``models``, largest first (binary, text and a coloured PLY
    each), all at once: the old models stay in place until the new ones are complete."""
    staging = paths.new_sparse_dir
    shutil.rmtree(staging, ignore_errors=True)  # a killed run's unfinished set
    try:
        for k, rec in enumerate(models):
            folder = staging / str(k)
            paths.text_dir(folder).mkdir(parents=True)
            rec.write(str(folder))
            rec.write_text(str(paths.text_dir(folder)))
            rec.export_PLY(str(paths.ply(folder)))
        staging.mkdir(exist_ok=True)
        atomic.replace_dir(staging, paths.sparse_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


#: The files of a COLMAP binary model; the tool writes a model whole, so one missing or
#: unreadable was cut by something else (a crash outside the tool, a copy left unfinished).
MODEL_FILES = ("rigs.bin", "cameras.bin", "frames.bin", "images.bin", "points3D.bin")


def read_models(paths: ModelPaths) -> list:
    """The models in ``sparse/``, in order (``sparse/0`` the largest).

    Raises
    ------
    WorkspaceError
        A model folder misses a file or cannot be read: named, with the way to map again.
    """
    atomic.recover_dir(paths.sparse_dir)
    models = []
    k = 0
    while paths.has_model(k):
        models.append(_read_model(paths.model_dir(k), paths.sparse_dir))
        k += 1
    return models


def _read_model(folder: Path, sparse: Path):
    redo = f"delete {sparse} to map again (features and matches are kept)"
    missing = [name for name in MODEL_FILES if not (folder / name).is_file()]
    if missing:
        raise WorkspaceError(f"model damaged ({', '.join(missing)} missing); {redo}", folder)
    try:
        return pycolmap.Reconstruction(str(folder))
    except (ValueError, RuntimeError, MemoryError, IndexError, OverflowError) as err:
        why = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise WorkspaceError(f"model damaged, unreadable ({why}); {redo}", folder) from None
