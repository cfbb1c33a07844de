"""The workspace: the one place that knows where every output lives.

Layout (all below the workspace root)::

    workspace.json            the source folder (or video) and the cmapsfm version that made it
    frames/                   a video's keyframes (the images of a workspace made for a video)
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

The input folder is never written to, by construction: every path the workspace hands out
for writing or deleting goes through :func:`write_guard`, which refuses one that is, lies inside, or
contains the input folder (symlinks resolved). A workspace inside the input folder, and an input
folder inside what a workspace writes, are refused when the workspace is opened. A workspace
made for a video protects the video file, and its ``frames/`` (the images every stage reads)
against every writer but the one that extracts them (:attr:`Workspace.frames_dir`).
"""

from __future__ import annotations

import fcntl
import functools
import json
import os
import shutil
import sqlite3
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any, Callable, Iterator

import tomli_w

from .. import __version__
from . import atomic
from .errors import OptionsError, WorkspaceError
from .options import STAGES, to_dict


def write_guard(path: Path, *inputs: Path) -> Path:
    """``path``, if writing or deleting it cannot touch any of ``inputs`` (folders or files).

    Raises :class:`WorkspaceError` when ``path`` (symlinks resolved) is an input, lies inside
    one, or is a folder an input lies inside.
    """
    resolved = Path(path).resolve()
    for source in inputs:
        protected = Path(source).resolve()
        if resolved == protected or protected in resolved.parents \
                or resolved in protected.parents:
            kind = "file" if protected.is_file() else "folder"
            raise WorkspaceError(f"refusing to write or delete this path: it overlaps the "
                                 f"input {kind} {protected} (inputs are never written to)",
                                 path)
    return Path(path)


#: The workspaces this process holds (:meth:`Workspace.lock`), by root.
_held: dict[Path, Any] = {}


def release_locks() -> None:
    """Let go of every workspace this process holds (the end of a command)."""
    while _held:
        _, handle = _held.popitem()
        handle.close()  # closing the file drops its flock


class _Layout:
    """Paths below ``root``, each checked by :func:`write_guard` against the ``inputs``."""

    def __init__(self, root: Path, inputs: tuple[Path, ...]) -> None:
        self.root = root
        self.inputs = inputs

    def _out(self, *parts: str) -> Path:
        return write_guard(self.root.joinpath(*parts), *self.inputs)

    def clear_partial(self, folder: Path) -> None:
        """Remove the ``.tmp-*`` files and folders a killed write left below ``folder`` (a
        finished output never has such a name)."""
        if not folder.is_dir():
            return
        for stale in sorted(folder.rglob(".tmp-*"), reverse=True):
            stale = write_guard(stale, *self.inputs)
            if stale.is_dir() and not stale.is_symlink():
                shutil.rmtree(stale, ignore_errors=True)
            else:
                stale.unlink(missing_ok=True)


class Workspace(_Layout):
    """An output folder for one set of input images, or for one video's keyframes.

    ``source`` is the folder of images every stage reads (``frames/`` for a video); ``video``
    the video they were extracted from, or ``None``.
    """

    MANIFEST = "workspace.json"
    FRAMES = "frames"
    #: What a workspace writes below its root: an input folder may lie in none of them.
    LOCK = ".lock"
    OUTPUTS = (".lock", "workspace.json", "options.toml", "frames", "enhanced", "colormapped",
               "selection", "database.db", "vocab_tree.bin", "clusters", "sparse", "fragments",
               "dense", "ortho", "change",
               "export", "reports", "compare", "checked", "per-image", "logs", "state",
               ".write-test")

    def __init__(self, root: str | Path, source: Path, video: Path | None = None) -> None:
        super().__init__(Path(root).resolve(), (source,) if video is None else (source, video))
        self.source = source
        self.video = video

    # -- opening -------------------------------------------------------------------------------
    @classmethod
    def create(cls, root: str | Path, source: str | Path) -> "Workspace":
        """Open ``root`` for the images in the folder ``source``, or for the keyframes of the
        video file ``source`` (``root/frames/``), making it if needed.

        Raises :class:`WorkspaceError` when ``root`` is (inside) ``source``, is not writable, or
        was made for another source.
        """
        root_path = Path(root).resolve()
        source_path = Path(source).resolve()
        video = source_path if source_path.is_file() else None
        cls._check_apart(root_path, source_path, root)
        manifest = root_path / cls.MANIFEST
        if manifest.exists():
            recorded = cls._read_manifest(manifest)
            made_for = recorded.get("video") or recorded["source"]
            if Path(made_for).resolve() != source_path:
                raise WorkspaceError(
                    f"workspace was made for {made_for}, not {source_path}; "
                    "use a new workspace for other images", root)
        try:
            root_path.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise WorkspaceError(f"cannot create workspace: {err.strerror}", root) from None
        ws = cls(root_path, root_path / cls.FRAMES if video else source_path, video)
        ws._check_writable()
        if not manifest.exists():
            record = {"source": str(ws.source), "cmapsfm": __version__}
            if video:
                record["video"] = str(video)
            atomic.write_text(ws._out(cls.MANIFEST), json.dumps(record, indent=2) + "\n")
        return ws

    @classmethod
    def open(cls, root: str | Path) -> "Workspace":
        """Open an existing workspace; its source folder comes from its manifest."""
        root_path = Path(root).resolve()
        manifest = root_path / cls.MANIFEST
        if not manifest.exists():
            raise WorkspaceError(
                "not a cmapsfm workspace (no workspace.json); make one with 'cmapsfm run "
                "IMAGES -w WS' (or frames, enhance, select-colormap, reconstruct IMAGES -w WS)",
                root)
        recorded = cls._read_manifest(manifest)
        video = Path(recorded["video"]) if recorded.get("video") else None
        ws = cls(root_path, Path(recorded["source"]), video)
        if video is not None:
            cls._check_apart(root_path, video.resolve(), root)
            if not ws.source.is_dir():
                raise WorkspaceError(f"no keyframes yet; run 'cmapsfm frames {video} -w "
                                     f"{root}' first", root)
            return ws
        if not ws.source.is_dir():
            raise WorkspaceError(f"its input folder {ws.source} is missing", root)
        cls._check_apart(root_path, ws.source.resolve(), root)
        return ws

    @classmethod
    def _check_apart(cls, root: Path, source: Path, given: str | Path) -> None:
        """Refuse a workspace that is (inside) the input folder, or an input (folder or video)
        inside anything the workspace writes."""
        if root == source or source in root.parents:
            raise WorkspaceError("workspace is inside the input folder; choose a folder outside "
                                 "it (inputs are never written to)", given)
        if root in source.parents:
            top = source.relative_to(root).parts[0]
            if top in cls.OUTPUTS or top.startswith("database.db"):
                raise WorkspaceError(f"the input {source} lies in the workspace's {top}, "
                                     "which the workspace writes; use other images or another "
                                     "workspace", given)

    @staticmethod
    def _read_manifest(manifest: Path) -> dict[str, str]:
        try:
            record = json.loads(manifest.read_text(encoding="utf-8"))
            str(record["source"])
            return record
        except (OSError, ValueError, KeyError, TypeError):
            raise WorkspaceError("damaged workspace.json; use a new workspace", manifest) from None

    def lock(self) -> "Workspace":
        """Hold this workspace for this process until :func:`release_locks` (or its exit): a
        second process that asks gets :class:`WorkspaceError` at once, naming the holder.

        An advisory ``flock`` on ``.lock``: the kernel drops it when its holder dies in any
        way (SIGKILL, power loss), so a lock left behind is never mistaken for a live one.
        """
        if self.root in _held:
            return self
        handle = open(self._out(self.LOCK), "a+", encoding="utf-8")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            handle.close()
            raise WorkspaceError(f"in use by {holder}; wait for it to finish, or use another "
                                 "workspace", self.root) from None
        handle.seek(0)
        handle.truncate()
        command = " ".join([Path(sys.argv[0]).name, *sys.argv[1:2]])
        handle.write(f"process {os.getpid()} ({command})\n")
        handle.flush()
        _held[self.root] = handle
        return self

    def _check_writable(self) -> None:
        probe = self._out(".write-test")
        try:
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as err:
            raise WorkspaceError(f"workspace is not writable: {err.strerror}", self.root) from None

    @functools.cached_property
    def case_sensitive(self) -> bool:
        """Whether the workspace's file system tells ``a.jpg`` from ``A.jpg`` (not so on
        macOS's and Windows' defaults, nor on FAT and exFAT disks)."""
        probe = self._out(".case-probe")
        probe.write_bytes(b"")
        try:
            return not self._out(".CASE-PROBE").exists()
        finally:
            probe.unlink()

    # -- layout --------------------------------------------------------------------------------
    @staticmethod
    def frame_name(stem: str, index: int, seconds: float, suffix: str) -> str:
        """A video frame's name: ``<stem>_<index>_<HH-MM-SS.mmm>.<suffix>``, which sorts in
        capture order and says when."""
        ms = round(seconds * 1000)
        hours, rest = divmod(ms, 3_600_000)
        minutes, rest = divmod(rest, 60_000)
        return (f"{stem}_{index:07d}_{hours:02d}-{minutes:02d}-"
                f"{rest // 1000:02d}.{rest % 1000:03d}.{suffix}")

    def input_path(self, name: str) -> Path:
        """An input image (read only, ever)."""
        return self.source / name

    @property
    def frames_dir(self) -> Path:
        """A video's keyframes: written by the ``frames`` stage alone (guarded against the
        video only); every other path treats them as input."""
        if self.video is None:
            raise WorkspaceError("this workspace was made for a folder of images, not a video",
                                 self.root)
        return write_guard(self.root / self.FRAMES, self.video)

    def frame_path(self, name: str) -> Path:
        return write_guard(self.frames_dir / name, self.video)

    @property
    def frames_state(self) -> Path:
        """What the keyframes were made from (the video's size and time, the options)."""
        return self._out("state", "frames.json")

    @property
    def frames_report(self) -> Path:
        """What ``frames`` read, kept and dropped, and why (JSON)."""
        return self._out("reports", "frames.json")

    @property
    def enhanced_dir(self) -> Path:
        return self._out("enhanced")

    def enhanced_path(self, name: str) -> Path:
        return self._out("enhanced", name)

    @property
    def colormapped_root(self) -> Path:
        return self._out("colormapped")

    def colormapped_dir(self, colormap: str) -> Path:
        return self._out("colormapped", colormap)

    def colormapped_path(self, colormap: str, name: str) -> Path:
        return self._out("colormapped", colormap, name)

    @property
    def selection_dir(self) -> Path:
        return self._out("selection")

    def selection_file(self, filename: str) -> Path:
        """``rounds.txt``, ``rounds.json``, ``ranking.json``, ``tournament.png``, ..."""
        return self._out("selection", filename)

    def models(self, variant: str | None = None) -> "ModelPaths":
        """Where a reconstruction lives: the main one at the root, a compared variant's under
        ``compare/<variant>/``."""
        return ModelPaths(self.root if variant is None else self.compare_dir / variant,
                          self.inputs)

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
        return self._out("compare")

    def checked_models(self, variant: str) -> "ModelPaths":
        """Where ``--variant auto`` keeps the reconstruction it did not choose when it checked
        a variant's broken model against the originals."""
        return ModelPaths(self._out("checked", variant), self.inputs)

    def checked_variants(self) -> list[str]:
        """The variants kept in ``checked/`` with a report."""
        root = self._out("checked")
        return sorted(p.name for p in root.iterdir() if p.is_dir()
                      and self.checked_models(p.name).report_json.exists()) \
            if root.is_dir() else []

    def per_image_models(self, candidate: str) -> "ModelPaths":
        """The database of one candidate of ``--variant best-per-image`` (features of every
        image, matches between sequence neighbours)."""
        return ModelPaths(self._out("per-image", candidate), self.inputs)

    @property
    def per_image_choice(self) -> Path:
        """``best-per-image``'s choice: each image's variant and the links that decided it."""
        return self._out("per-image", "choice.json")

    @property
    def export_dir(self) -> Path:
        """``export/``: undistorted images, ``sparse/0``, ``transforms.json``, ``sparse.ply``."""
        return self._out("export")

    def export_file(self, *parts: str) -> Path:
        return self._out("export", *parts)

    @property
    def dense_dir(self) -> Path:
        return self._out("dense")

    @property
    def dense_paths(self) -> "DensePaths":
        return DensePaths(self.dense_dir, self.inputs)

    @property
    def ortho_dir(self) -> Path:
        """The site plan (``cmapsfm ortho``)."""
        return self._out("ortho")

    def ortho_file(self, name: str) -> Path:
        return self._out("ortho", name)

    def change_paths(self, first: "Workspace | None" = None) -> "ChangePaths":
        """Where ``change`` writes this survey's difference from ``first``'s: the first
        survey's workspace and images are inputs as this one's are, never written (``None``:
        to read what an earlier ``change`` wrote).

        Raises :class:`WorkspaceError` when ``first`` is this workspace.
        """
        if first is None:
            return ChangePaths(self.root / "change", self.inputs)
        if first.root == self.root:
            raise WorkspaceError("a survey compared with itself: --to names another "
                                 "survey's workspace", self.root)
        return ChangePaths(self.root / "change", (*self.inputs, first.root, *first.inputs))

    @property
    def reports_dir(self) -> Path:
        return self._out("reports")

    @property
    def measurements_path(self) -> Path:
        """Registered images and points of every variant reconstructed here (for the safety
        check: do the originals do better?)."""
        return self._out("reports", "measurements.json")

    @property
    def scale_report(self) -> Path:
        """``scale``'s record: the factor to metres, how it was measured, and the parts of the
        workspace still to be scaled when a call was stopped."""
        return self._out("reports", "scale.json")

    @property
    def compare_md(self) -> Path:
        return self._out("reports", "compare.md")

    @property
    def report_html(self) -> Path:
        """The run's page: every stage that ran, pictures embedded."""
        return self._out("reports", "report.html")

    @property
    def compare_html(self) -> Path:
        """``compare``'s page: the variants side by side."""
        return self._out("reports", "compare.html")

    @property
    def compare_csv(self) -> Path:
        return self._out("reports", "compare.csv")

    @property
    def compare_json(self) -> Path:
        return self._out("reports", "compare.json")

    @property
    def logs_dir(self) -> Path:
        return self._out("logs")

    @property
    def colmap_log(self) -> Path:
        return self._out("logs", "colmap.log")

    @property
    def options_path(self) -> Path:
        return self._out("options.toml")

    def state_path(self, stage: str) -> Path:
        return self._out("state", f"{stage}.jsonl")

    # -- records -------------------------------------------------------------------------------
    def saved_options(self, stage: str) -> Any:
        """The options ``stage`` last ran with in this workspace (its defaults when it has not
        run, or when the record does not fit today's options)."""
        cls = STAGES[stage]
        try:
            data = tomllib.loads(self.options_path.read_text(encoding="utf-8")).get(stage, {})
            return cls(**{k: v for k, v in data.items() if k in cls.__dataclass_fields__})
        except (OSError, tomllib.TOMLDecodeError, TypeError, ValueError, OptionsError):
            return cls()

    def save_options(self, stage: str, opts: Any) -> Path:
        """Record the resolved options of ``stage`` in ``options.toml`` (other stages kept)."""
        data: dict[str, Any] = {}
        if self.options_path.exists():
            try:
                data = tomllib.loads(self.options_path.read_text(encoding="utf-8"))
            except (OSError, ValueError):  # not TOML, not UTF-8
                data = {}  # a damaged record is replaced, never trusted
        data[stage] = to_dict(opts)
        atomic.write_text(self.options_path, tomli_w.dumps(data))
        return self.options_path

    def ledger(self, stage: str) -> "Ledger":
        return Ledger(self.state_path(stage))


class ModelPaths(_Layout):
    """The files of one reconstruction: database, models, reports and its resume state.

    Its models are in ``sparse/``; :attr:`fragments` is the same layout for the models the
    mapper made that do not count as a result (kept in ``fragments/`` for inspection).
    """

    def __init__(self, root: Path, inputs: tuple[Path, ...], models: str = "sparse") -> None:
        super().__init__(root, inputs)
        self._models = models

    @property
    def fragments(self) -> "ModelPaths":
        return ModelPaths(self.root, self.inputs, "fragments")

    @property
    def database_path(self) -> Path:
        return self._out("database.db")

    @property
    def vocab_tree(self) -> Path:
        """The vocabulary tree built from this reconstruction's descriptors (retrieval)."""
        return self._out("vocab_tree.bin")

    def cluster_dir(self, index: int) -> Path:
        """``clusters/<index>``: the model of one cluster of ``--mapper clustered``."""
        return self._out("clusters", str(index))

    @property
    def sparse_dir(self) -> Path:
        return self._out(self._models)

    def model_dir(self, index: int) -> Path:
        """``sparse/<index>``: COLMAP binary model; ``text/`` and ``points3D.ply`` inside."""
        return self._out(self._models, str(index))

    @property
    def new_sparse_dir(self) -> Path:
        """Where a new set of models is written before it replaces ``sparse/`` whole."""
        return self._out(f".tmp-{self._models}-new")

    def has_model(self, index: int) -> bool:
        return self.images_file(self.model_dir(index)).exists()

    @staticmethod
    def images_file(model_dir: Path) -> Path:
        """A COLMAP binary model's image records: written last, so it marks a complete model."""
        return model_dir / "images.bin"

    def new_staging_dir(self, label: str) -> Path:
        """A fresh ``sparse/.tmp-<label>-*`` folder: a model is built there, then renamed into
        place; a killed run's leftovers are :meth:`stale_staging_dirs`."""
        self.sparse_dir.mkdir(parents=True, exist_ok=True)
        return write_guard(Path(tempfile.mkdtemp(prefix=f".tmp-{label}-", dir=self.sparse_dir)),
                     *self.inputs)

    def stale_staging_dirs(self) -> list[Path]:
        return [write_guard(p, *self.inputs) for p in sorted(self.sparse_dir.glob(".tmp-*"))]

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
        return self._out("reports")

    @property
    def report_json(self) -> Path:
        return self._out("reports", "report.json")

    @property
    def report_md(self) -> Path:
        return self._out("reports", "report.md")

    #: The stages that write ``report.json``, in the order they run, and the keys each owns
    #: (``reconstruct``: every key the others do not own). A stage's save replaces its own
    #: keys and drops those of the stages after it: they were made from the model it replaces.
    REPORT_PARTS: dict[str, tuple[str, ...]] = {
        "reconstruct": (), "checked": ("checked",), "selection": ("selection",),
        "dense": ("dense", "dense_points")}

    def load_report(self) -> dict:
        """``report.json`` as a dict; ``{}`` when there is none yet."""
        return atomic.read_json(self.report_json)

    def save_report(self, stage: str, values: dict,
                    markdown: Callable[[dict], str]) -> dict:
        """Merge ``stage``'s ``values`` into ``report.json`` by :attr:`REPORT_PARTS` and write
        it, with ``report.md`` rendered from the result by ``markdown``; the merged report is
        returned. The one writer of both files."""
        parts = list(self.REPORT_PARTS)
        if stage not in parts:
            raise ValueError(f"unknown report part {stage!r}; one of {parts}")
        others = {k for part in parts[1:] for k in self.REPORT_PARTS[part]}
        later = {k for part in parts[parts.index(stage) + 1:] for k in self.REPORT_PARTS[part]}
        owned = set(self.REPORT_PARTS[stage])
        old = self.load_report() if stage != "reconstruct" else {}
        merged = {k: v for k, v in old.items() if k not in later and k not in owned}
        merged.update({k: v for k, v in values.items()
                       if (k in owned if owned else k not in others)})
        atomic.write_text(self.report_json, json.dumps(merged, indent=1) + "\n")
        atomic.write_text(self.report_md, markdown(merged))
        return merged

    @property
    def state_file(self) -> Path:
        """What the database and models were made from (a changed recipe starts them over)."""
        return self._out("state", "reconstruct.json")

    def check_database(self) -> None:
        """Raise :class:`WorkspaceError` when the database exists but SQLite finds it damaged
        (COLMAP would fail on it halfway, or abort)."""
        path = self.database_path
        if not path.exists():
            return
        try:
            con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
            try:
                verdict = con.execute("PRAGMA quick_check").fetchone()[0]
            finally:
                con.close()
        except sqlite3.DatabaseError as err:
            raise atomic.damaged(path, err) from None
        if verdict != "ok":
            raise atomic.damaged(path, verdict)

    def _own_files(self) -> list[Path]:
        return [self._out("database.db" + s) for s in ("", "-wal", "-shm", "-journal")] + [
            self.sparse_dir, self.fragments.sparse_dir, self.state_file, self.report_json,
            self.report_md]

    def move_to(self, other: "ModelPaths") -> None:
        """Move this reconstruction (database, models, fragments, state, report) to ``other``,
        replacing what is there; renames only, nothing is copied."""
        for here, there in zip(self._own_files(), other._own_files()):
            if there.is_dir():
                shutil.rmtree(there)
            else:
                there.unlink(missing_ok=True)
            if here.exists():
                there.parent.mkdir(parents=True, exist_ok=True)
                os.replace(here, there)

    def exists(self) -> bool:
        return self.database_path.exists()

    def remove_database(self) -> None:
        """Delete the database with its SQLite journal files (all three go together)."""
        for suffix in ("", "-wal", "-shm", "-journal"):
            self._out("database.db" + suffix).unlink(missing_ok=True)


class DensePaths(_Layout):
    """The dense workspace, in COLMAP's layout so COLMAP's tools can read it too."""

    @property
    def images(self) -> Path:
        """Undistorted ORIGINAL images."""
        return self._out("images")

    @property
    def sparse(self) -> Path:
        """The undistorted sparse model (PINHOLE cameras)."""
        return self._out("sparse")

    @property
    def stereo(self) -> Path:
        return self._out("stereo")

    @property
    def undistorted(self) -> tuple[Path, Path, Path]:
        """What ``undistort_images`` writes (and a new undistortion replaces)."""
        return self.images, self.sparse, self.stereo

    @property
    def depth_maps_dir(self) -> Path:
        return self._out("stereo", "depth_maps")

    @property
    def normal_maps_dir(self) -> Path:
        return self._out("stereo", "normal_maps")

    @property
    def fusion_cfg(self) -> Path:
        """The images fusion reads, one name per line (COLMAP's ``fusion.cfg``)."""
        return self._out("stereo", "fusion.cfg")

    def depth_map(self, name: str, kind: str = "photometric") -> Path:
        """COLMAP's names: ``photometric`` from the sweep, ``geometric`` after the
        consistency check (quality, or COLMAP's PatchMatch)."""
        return self._out("stereo", "depth_maps", f"{name}.{kind}.bin")

    def normal_map(self, name: str, kind: str = "photometric") -> Path:
        return self._out("stereo", "normal_maps", f"{name}.{kind}.bin")

    @property
    def fused(self) -> Path:
        return self._out("fused.ply")

    @property
    def fused_vis(self) -> Path:
        """Which images see each fused point (COLMAP's Delaunay mesher reads it)."""
        return self._out("fused.ply.vis")

    @property
    def mesh(self) -> Path:
        return self._out("mesh.ply")

    @property
    def textured_dir(self) -> Path:
        """The textured mesh: ``mesh.obj`` with ``mesh.mtl`` and its PNG, and ``mesh.glb``."""
        return self._out("textured")

    @property
    def textured_obj(self) -> Path:
        return self._out("textured", "mesh.obj")

    @property
    def textured_glb(self) -> Path:
        return self._out("textured", "mesh.glb")

    @property
    def texture_preview(self) -> Path:
        """The textured mesh rendered from a view's camera, beside that view's image."""
        return self._out("textured", "preview.jpg")

    @property
    def texture_report(self) -> Path:
        """What texturing made (faces, charts, texture size, views, seconds), as JSON."""
        return self._out("textured", "texture.json")

    def staging(self, final: Path) -> Path:
        """Where COLMAP writes ``final`` before it is renamed into place."""
        return write_guard(final.with_name(".tmp-" + final.name), *self.inputs)

    @property
    def state_file(self) -> Path:
        return self._out("state.json")


class ChangePaths(_Layout):
    """``WS/change/``: the height difference from the first survey (``difference.tif``, a
    GeoTIFF in the first survey's plan frame; ``difference.png``, its picture for the page)
    and ``change.json`` (the registration, the volumes and where they are)."""

    @property
    def difference(self) -> Path:
        return self._out("difference.tif")

    @property
    def picture(self) -> Path:
        return self._out("difference.png")

    @property
    def report(self) -> Path:
        return self._out("change.json")


class SimulationPaths(_Layout):
    """The folder ``cmapsfm simulate`` writes: a survey's frames and the truth of everything.

    ``images/`` (or ``video.mp4``) and ``truth/`` (:class:`TruthPaths`). The texture photos
    and the site a repeat survey flies again are inputs: nothing below them is written.
    """

    def __init__(self, root: str | Path, textures: Path | None = None,
                 site: Path | None = None) -> None:
        super().__init__(Path(root).resolve(), tuple(p for p in (textures, site) if p))

    def check_output(self) -> None:
        """Refuse an output folder that overlaps the textures, or holds anything but an
        earlier simulation's files."""
        self._out()
        if not self.root.exists():
            return
        if not self.root.is_dir():
            raise WorkspaceError("output exists and is not a folder", self.root)
        known = {"images", "video.mp4", "truth", "frames-to-encode"}
        strangers = sorted(p.name for p in self.root.iterdir()
                           if p.name not in known and not p.name.startswith(".tmp-"))
        if strangers and not self.truth.manifest.exists():
            raise WorkspaceError(f"output folder holds other files ({', '.join(strangers[:3])}"
                                 f"{', ...' if len(strangers) > 3 else ''}); simulate into an "
                                 "empty or new folder", self.root)

    @property
    def images_dir(self) -> Path:
        return self._out("images")

    def image_path(self, name: str) -> Path:
        return self._out("images", name)

    @property
    def video(self) -> Path:
        return self._out("video.mp4")

    @property
    def scratch_dir(self) -> Path:
        """A video's frames, rendered and waiting to be encoded (kept across a kill)."""
        return self._out("frames-to-encode")

    def scratch_path(self, name: str) -> Path:
        return self._out("frames-to-encode", name)

    @property
    def truth(self) -> "TruthPaths":
        return TruthPaths(self._out("truth"), self.inputs)


class TruthPaths(_Layout):
    """A simulation's ``truth/``, wherever it has been put since: ``sparse/`` (the true
    cameras, a COLMAP text model), ``surface.ply`` and ``height.tif`` (the true surface),
    ``albedo.png`` with its world file (the floor's colour seen from above), ``markers.csv``
    and ``survey.json`` (how it was made, written last)."""

    def __init__(self, root: str | Path, inputs: tuple[Path, ...] = ()) -> None:
        super().__init__(Path(root), inputs)

    @property
    def is_truth(self) -> bool:
        """Whether the folder is a simulation's finished truth."""
        return self.manifest.is_file() and self.sparse_dir.is_dir()

    @property
    def manifest(self) -> Path:
        """What was simulated, and how (the recipe a rerun compares)."""
        return self._out("survey.json")

    @property
    def sparse_dir(self) -> Path:
        return self._out("sparse")

    def sparse_file(self, name: str) -> Path:
        return self._out("sparse", name)

    @property
    def surface(self) -> Path:
        return self._out("surface.ply")

    @property
    def height(self) -> Path:
        return self._out("height.tif")

    @property
    def albedo(self) -> Path:
        return self._out("albedo.png")

    @property
    def albedo_world(self) -> Path:
        """The albedo's world file (six lines: pixel size, rotation, upper-left centre)."""
        return self._out("albedo.pgw")

    @property
    def markers(self) -> Path:
        return self._out("markers.csv")

    @property
    def changes(self) -> Path:
        """A repeat survey's changes since its site's survey (what grew, came and went)."""
        return self._out("changes.csv")


class Ledger:
    """Append-only record of finished work items: one JSON object per line.

    An item is written to its final place (atomically) *before* its line is appended, so a line
    always means a finished output; a torn last line after a kill is ignored.
    """

    def __init__(self, path: Path) -> None:
        self.path = path

    def load(self) -> dict[str, dict[str, Any]]:
        """The latest record of each key.

        A last line without its newline was torn by a kill and is ignored; any other line that
        is not a record means the ledger is damaged (:class:`WorkspaceError`).
        """
        records: dict[str, dict[str, Any]] = {}
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return records
        except (OSError, ValueError) as err:
            raise atomic.damaged(self.path, err) from None
        lines = text.split("\n")
        for number, line in enumerate(lines[:-1], 1):  # lines[-1]: "" or a torn last line
            try:
                rec = json.loads(line)
                records[rec["key"]] = rec
            except (ValueError, KeyError, TypeError):
                raise atomic.damaged(self.path, f"line {number} is not a record") from None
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
