"""The workspace: the one place that knows where every output lives.

Layout (all below the workspace root)::

    workspace.json            the source folder and the cmapsfm version that made it
    options.toml              resolved options of every stage run so far
    enhanced/<name>           enhanced images, same names and formats as the originals
    colormapped/<map>/<name>  colormapped copies
    selection/                tournament records (rounds.txt, rounds.json, ranking.json, ...)
    database.db               the COLMAP database
    sparse/<k>/               sparse models, largest first (text/ and points3D.ply inside)
    dense/                    undistorted images, depth maps, fused cloud, mesh
    reports/                  report.json, report.md
    compare/<variant>/        database.db, sparse/, reports/ of each variant 'compare' ran
    logs/                     colmap.log
    state/<stage>.jsonl       records of finished work, for resuming

The input folder is never written to: a workspace inside it is refused.
"""

from __future__ import annotations

import json
import os
import tempfile
import tomllib
from pathlib import Path
from typing import Any, Iterator

import tomli_w

from .. import __version__
from . import atomic
from .errors import WorkspaceError
from .options import to_dict


class Workspace:
    """An output folder for one set of input images."""

    MANIFEST = "workspace.json"

    def __init__(self, root: str | Path, source: Path) -> None:
        self.root = Path(root).resolve()
        self.source = source

    # -- opening -------------------------------------------------------------------------------
    @classmethod
    def create(cls, root: str | Path, source: str | Path) -> "Workspace":
        """Open ``root`` for the images in ``source``, making it if needed.

        Raises :class:`WorkspaceError` when ``root`` is (inside) ``source``, is not writable, or
        was made for another source folder.
        """
        root_path = Path(root).resolve()
        source_path = Path(source).resolve()
        if root_path == source_path or source_path in root_path.parents:
            raise WorkspaceError(
                "workspace is inside the input folder; choose a folder outside it "
                "(inputs are never written to)", root)
        manifest = root_path / cls.MANIFEST
        if manifest.exists():
            recorded = cls._read_manifest(manifest)
            if Path(recorded).resolve() != source_path:
                raise WorkspaceError(
                    f"workspace was made for {recorded}, not {source_path}; "
                    "use a new workspace for other images", root)
        try:
            root_path.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise WorkspaceError(f"cannot create workspace: {err.strerror}", root) from None
        ws = cls(root_path, source_path)
        ws._check_writable()
        if not manifest.exists():
            atomic.write_text(manifest, json.dumps(
                {"source": str(source_path), "cmapsfm": __version__}, indent=2) + "\n")
        return ws

    @classmethod
    def open(cls, root: str | Path) -> "Workspace":
        """Open an existing workspace; its source folder comes from its manifest."""
        root_path = Path(root).resolve()
        manifest = root_path / cls.MANIFEST
        if not manifest.exists():
            raise WorkspaceError(
                "not a cmapsfm workspace (no workspace.json); run 'cmapsfm enhance IMAGES -w WS' "
                "first or pass IMAGES", root)
        ws = cls(root_path, Path(cls._read_manifest(manifest)))
        if not ws.source.is_dir():
            raise WorkspaceError(f"its input folder {ws.source} is missing", root)
        return ws

    @staticmethod
    def _read_manifest(manifest: Path) -> str:
        try:
            return json.loads(manifest.read_text(encoding="utf-8"))["source"]
        except (OSError, ValueError, KeyError, TypeError):
            raise WorkspaceError("damaged workspace.json; use a new workspace", manifest) from None

    def _check_writable(self) -> None:
        probe = self.root / ".write-test"
        try:
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as err:
            raise WorkspaceError(f"workspace is not writable: {err.strerror}", self.root) from None

    # -- layout --------------------------------------------------------------------------------
    def input_path(self, name: str) -> Path:
        """An input image (read only, ever)."""
        return self.source / name

    @property
    def enhanced_dir(self) -> Path:
        return self.root / "enhanced"

    def enhanced_path(self, name: str) -> Path:
        return self.enhanced_dir / name

    @property
    def colormapped_root(self) -> Path:
        return self.root / "colormapped"

    def colormapped_dir(self, colormap: str) -> Path:
        return self.colormapped_root / colormap

    def colormapped_path(self, colormap: str, name: str) -> Path:
        return self.colormapped_dir(colormap) / name

    @property
    def selection_dir(self) -> Path:
        return self.root / "selection"

    def selection_file(self, filename: str) -> Path:
        """``rounds.txt``, ``rounds.json``, ``ranking.json``, ``tournament.png``, ..."""
        return self.selection_dir / filename

    def models(self, variant: str | None = None) -> "ModelPaths":
        """Where a reconstruction lives: the main one at the root, a compared variant's under
        ``compare/<variant>/``."""
        return ModelPaths(self.root if variant is None else self.compare_dir / variant)

    @property
    def database_path(self) -> Path:
        return self.models().database_path

    @property
    def sparse_dir(self) -> Path:
        return self.models().sparse_dir

    def sparse_model_dir(self, index: int) -> Path:
        return self.models().model_dir(index)

    @property
    def compare_dir(self) -> Path:
        return self.root / "compare"

    def per_image_models(self, candidate: str) -> "ModelPaths":
        """The database of one candidate of ``--variant best-per-image`` (features of every
        image, matches between sequence neighbours)."""
        return ModelPaths(self.root / "per-image" / candidate)

    @property
    def per_image_choice(self) -> Path:
        """``best-per-image``'s choice: each image's variant and the links that decided it."""
        return self.root / "per-image" / "choice.json"

    @property
    def dense_dir(self) -> Path:
        return self.root / "dense"

    @property
    def dense_paths(self) -> "DensePaths":
        return DensePaths(self.dense_dir)

    @property
    def reports_dir(self) -> Path:
        return self.root / "reports"

    @property
    def measurements_path(self) -> Path:
        """Registered images and points of every variant reconstructed here (for the safety
        check: do the originals do better?)."""
        return self.reports_dir / "measurements.json"

    @property
    def compare_md(self) -> Path:
        return self.reports_dir / "compare.md"

    @property
    def compare_csv(self) -> Path:
        return self.reports_dir / "compare.csv"

    @property
    def compare_json(self) -> Path:
        return self.reports_dir / "compare.json"

    @property
    def logs_dir(self) -> Path:
        return self.root / "logs"

    @property
    def colmap_log(self) -> Path:
        return self.logs_dir / "colmap.log"

    @property
    def options_path(self) -> Path:
        return self.root / "options.toml"

    def state_path(self, stage: str) -> Path:
        return self.root / "state" / f"{stage}.jsonl"

    # -- records -------------------------------------------------------------------------------
    def save_options(self, stage: str, opts: Any) -> Path:
        """Record the resolved options of ``stage`` in ``options.toml`` (other stages kept)."""
        data: dict[str, Any] = {}
        if self.options_path.exists():
            try:
                data = tomllib.loads(self.options_path.read_text(encoding="utf-8"))
            except (OSError, tomllib.TOMLDecodeError):
                data = {}  # a damaged record is replaced, never trusted
        data[stage] = to_dict(opts)
        atomic.write_text(self.options_path, tomli_w.dumps(data))
        return self.options_path

    def ledger(self, stage: str) -> "Ledger":
        return Ledger(self.state_path(stage))


class ModelPaths:
    """The files of one reconstruction: database, models, reports and its resume state."""

    def __init__(self, root: Path) -> None:
        self.root = root

    @property
    def database_path(self) -> Path:
        return self.root / "database.db"

    @property
    def sparse_dir(self) -> Path:
        return self.root / "sparse"

    def model_dir(self, index: int) -> Path:
        """``sparse/<index>``: COLMAP binary model; ``text/`` and ``points3D.ply`` inside."""
        return self.sparse_dir / str(index)

    def has_model(self, index: int) -> bool:
        return (self.model_dir(index) / "images.bin").exists()

    def new_staging_dir(self, label: str) -> Path:
        """A fresh ``sparse/.tmp-<label>-*`` folder: a model is built there, then renamed into
        place; a killed run's leftovers are :meth:`stale_staging_dirs`."""
        self.sparse_dir.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=f".tmp-{label}-", dir=self.sparse_dir))

    def stale_staging_dirs(self) -> list[Path]:
        return sorted(self.sparse_dir.glob(".tmp-*"))

    @staticmethod
    def text_dir(model_dir: Path) -> Path:
        """A model folder's ``text/`` copy (COLMAP's text format)."""
        return model_dir / "text"

    @staticmethod
    def ply(model_dir: Path) -> Path:
        """A model folder's coloured sparse cloud."""
        return model_dir / "points3D.ply"

    @property
    def reports_dir(self) -> Path:
        return self.root / "reports"

    @property
    def report_json(self) -> Path:
        return self.reports_dir / "report.json"

    @property
    def report_md(self) -> Path:
        return self.reports_dir / "report.md"

    @property
    def state_file(self) -> Path:
        """What the database and models were made from (a changed recipe starts them over)."""
        return self.root / "state" / "reconstruct.json"

    def remove_database(self) -> None:
        """Delete the database with its SQLite journal files (all three go together)."""
        for suffix in ("", "-wal", "-shm", "-journal"):
            Path(str(self.database_path) + suffix).unlink(missing_ok=True)


class DensePaths:
    """The dense workspace, in COLMAP's layout so COLMAP's tools can read it too."""

    def __init__(self, root: Path) -> None:
        self.root = root

    @property
    def images(self) -> Path:
        """Undistorted ORIGINAL images."""
        return self.root / "images"

    @property
    def sparse(self) -> Path:
        """The undistorted sparse model (PINHOLE cameras)."""
        return self.root / "sparse"

    @property
    def stereo(self) -> Path:
        return self.root / "stereo"

    @property
    def undistorted(self) -> tuple[Path, Path, Path]:
        """What ``undistort_images`` writes (and a new undistortion replaces)."""
        return self.images, self.sparse, self.stereo

    @property
    def depth_maps_dir(self) -> Path:
        return self.stereo / "depth_maps"

    @property
    def normal_maps_dir(self) -> Path:
        return self.stereo / "normal_maps"

    @property
    def fusion_cfg(self) -> Path:
        """The images fusion reads, one name per line (COLMAP's ``fusion.cfg``)."""
        return self.stereo / "fusion.cfg"

    def depth_map(self, name: str, kind: str = "photometric") -> Path:
        """COLMAP's names: ``photometric`` from the sweep, ``geometric`` after the
        consistency check (quality, or COLMAP's PatchMatch)."""
        return self.depth_maps_dir / f"{name}.{kind}.bin"

    def normal_map(self, name: str, kind: str = "photometric") -> Path:
        return self.normal_maps_dir / f"{name}.{kind}.bin"

    @property
    def fused(self) -> Path:
        return self.root / "fused.ply"

    @property
    def fused_vis(self) -> Path:
        """Which images see each fused point (COLMAP's Delaunay mesher reads it)."""
        return self.root / "fused.ply.vis"

    @property
    def mesh(self) -> Path:
        return self.root / "mesh.ply"

    @staticmethod
    def staging(final: Path) -> Path:
        """Where COLMAP writes ``final`` before it is renamed into place."""
        return final.with_name(".tmp-" + final.name)

    @property
    def state_file(self) -> Path:
        return self.root / "state.json"


class Ledger:
    """Append-only record of finished work items: one JSON object per line.

    An item is written to its final place (atomically) *before* its line is appended, so a line
    always means a finished output; a torn last line after a kill is ignored.
    """

    def __init__(self, path: Path) -> None:
        self.path = path

    def load(self) -> dict[str, dict[str, Any]]:
        """The latest record of each key."""
        records: dict[str, dict[str, Any]] = {}
        if not self.path.exists():
            return records
        for line in self.path.read_text(encoding="utf-8", errors="replace").splitlines():
            try:
                rec = json.loads(line)
                records[rec["key"]] = rec
            except (ValueError, KeyError, TypeError):
                continue
        return records

    def append(self, records: Iterator[dict[str, Any]] | list[dict[str, Any]]) -> None:
        lines = "".join(json.dumps(r, sort_keys=True) + "\n" for r in records)
        if not lines:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(lines)
            f.flush()
            os.fsync(f.fileno())
