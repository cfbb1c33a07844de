"""``dense``: a dense point cloud on the CPU from the main sparse model and the ORIGINAL images.

1. ``pycolmap.undistort_images`` writes the undistorted originals and model into ``WS/dense/``.
2. A depth and a normal map per image, in worker processes, written in COLMAP's format under
   ``dense/stereo/``: ``fast`` by plane sweep (:mod:`cmapsfm.dense.stereo`); ``quality`` by
   PatchMatch over slanted planes seeded by a half-resolution sweep
   (:mod:`cmapsfm.dense.patchmatch`),
   then a geometric-consistency pass against the neighbours' maps. With a CUDA build of
   pycolmap, COLMAP's own PatchMatch runs instead.
3. ``pycolmap.stereo_fusion`` fuses them into ``dense/fused.ply`` (colours from the originals);
   ``--mesh`` (or ``--texture``, whose textured mesh :mod:`cmapsfm.survey.texture` paints
   next) adds ``pycolmap.poisson_meshing`` -> ``dense/mesh.ply``.
Finished depth maps are skipped on a rerun; fusion and mesh rerun only when their inputs change.
"""

from __future__ import annotations

import hashlib
import logging
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core import atomic, progress
from ..core.colmap import link_latest_log, logs_to, pycolmap
from ..core.cost import CostMeter, own_peak_memory_mb
from ..core.errors import TooFewMatchesError, WorkspaceError
from ..core.executor import Executor, resolve_jobs, using
from ..core.options import DenseOptions, to_dict
from ..core.ply import vertex_count
from ..core.state import StageState
from ..core.workspace import DensePaths, ModelPaths, Workspace
from ..image.batch import readable_images
from ..image.colormaps import colmap_gray
from ..image.imageio import read_image
from ..model.report import save_report
from .patchmatch import sweep_then_patchmatch
from .stereo import (
    SourceView,
    filter_depth,
    inverse_depth_planes,
    normals_from_depth,
    plane_sweep,
    read_colmap_array,
    texture_floor,
    write_colmap_array,
)

log = logging.getLogger(__name__)


@dataclass
class DenseResult:
    fused_path: Path
    mesh_path: Path | None
    dense_points: int
    mesh_vertices: int
    depth_maps: int
    depth_maps_skipped: int
    stages: dict = field(default_factory=dict)
    seconds: float = 0.0
    #: Images without a depth map with ``on_error="skip"``, each with its one-line error.
    failures: dict[str, str] = field(default_factory=dict)

    def summary(self) -> dict:
        out = {"dense_points": self.dense_points, "depth_maps": self.depth_maps,
               "depth_maps_skipped": self.depth_maps_skipped, "seconds": round(self.seconds, 3)}
        if self.mesh_path is not None:
            out["mesh_vertices"] = self.mesh_vertices
        return out


#: ``texture`` is :func:`cmapsfm.survey.texture.texture`'s, recorded in the same state so that
#: a new mesh forgets it.
STEPS = ("undistort", "depth", "fusion", "mesh", "texture")


def planes_of(opts: DenseOptions) -> int:
    """Planes of the sweep (in ``quality``, of the half-resolution sweep that seeds PatchMatch)."""
    return opts.num_planes or 80


def dense(ws: Workspace, opts: DenseOptions | None = None, *, verbose: bool = False,
          on_error: str = "fail", executor: Executor | None = None) -> DenseResult:
    """The ``dense`` stage: a dense cloud (and mesh) of ``ws``'s main sparse model from the
    original images, undistorted (see the module docstring); resumable step by step.

    Parameters
    ----------
    ws : Workspace
        Holds the sparse model (``sparse/0``); the outputs go to ``dense/``.
    opts : DenseOptions, optional
        Quality, sources, fusion thresholds and the mesh.
    verbose : bool
        COLMAP's log to stderr instead of ``logs/colmap.log``.
    on_error : {"fail", "skip"}
        An image that cannot be read stops the stage, or is fused without (listed in
        ``result.failures``).
    executor : Executor, optional
        Depth maps run on it (a local pool of one worker per core by default); fusion and
        meshing run here.

    Returns
    -------
    DenseResult
        The fused cloud and mesh, their counts, and the cost of each step.

    Raises
    ------
    WorkspaceError
        No sparse model yet.
    TooFewMatchesError
        Fusion gave no point.
    """
    opts = opts or DenseOptions()
    start = time.perf_counter()
    model_dir = ws.sparse_model_dir(0)
    if not ws.models().has_model(0):
        raise WorkspaceError("no sparse model yet: run 'cmapsfm reconstruct' first", model_dir)
    ws.save_options("dense", opts)
    logs_to(ws.colmap_log, verbose)
    d = ws.dense_paths
    ws.clear_partial(d.root)  # what a killed run was writing: never a finished output
    state = StageState.load(d.state_file, STEPS)
    costs = CostMeter(prefix="dense")
    recipe_undistort = {"model": stamp(ModelPaths.images_file(model_dir)),
                        "max_image_size": opts.max_image_size}
    with costs.stage("undistort"):
        if not state.current("undistort", recipe_undistort) or \
                not ModelPaths.images_file(d.sparse).exists():
            state.clear()
            _undistort(ws, model_dir, opts)
            state.record("undistort", recipe_undistort)
    recipe_depth = {"undistort": recipe_undistort, "quality": opts.quality,
                    "planes": planes_of(opts), "sources": opts.num_sources,
                    "patchmatch_iterations": opts.patchmatch_iterations,
                    "window": opts.window, "min_score": opts.min_score,
                    "texture_noise": opts.texture_noise}
    if not state.current("depth", recipe_depth):
        shutil.rmtree(d.depth_maps_dir, ignore_errors=True)
        shutil.rmtree(d.normal_maps_dir, ignore_errors=True)
        state.record("depth", recipe_depth)
    with costs.stage("depth maps") as workers:
        failures: dict[str, str] = {}
        with using(executor) as pool:
            failures.update(readable_images(ws, on_error=on_error, executor=pool)[1])
            names, skipped = compute_depth_maps(ws, opts, workers, pool, on_error, failures)
    with costs.stage("fusion"):
        points = _fusion_step(d, names, opts, state)
    vertices = 0
    if opts.mesh or opts.texture:  # the textured mesh (cmapsfm.survey.texture) needs one
        with costs.stage("mesh"):
            vertices = _mesh_step(d, opts, state)
    link_latest_log(ws.colmap_log)
    result = DenseResult(fused_path=d.fused,
                         mesh_path=d.mesh if opts.mesh or opts.texture else None,
                         dense_points=points, mesh_vertices=vertices, depth_maps=len(names),
                         depth_maps_skipped=skipped,
                         stages={k: vars(v) for k, v in costs.stages.items()},
                         seconds=time.perf_counter() - start, failures=failures)
    _add_to_report(ws, result, opts)
    return result


# -- steps -------------------------------------------------------------------------------------
def _fusion_step(d: DensePaths, names: list[str], opts: DenseOptions, state: StageState) -> int:
    """Fuse the depth maps (unless the fused cloud is of these maps and settings already);
    the number of points."""
    recipe = {"maps": _maps_stamp(d, names, fusion_input(opts)),
              "min_num_pixels": opts.min_num_pixels, "max_reproj_error": opts.max_reproj_error,
              "max_depth_error": opts.max_depth_error,
              "max_normal_error": opts.max_normal_error, "threads": opts.fusion_threads}
    if not state.current("fusion", recipe) or not d.fused.exists():
        _fuse(d, names, opts)
        state.record("fusion", recipe)
    points = vertex_count(d.fused)
    if points == 0:
        raise TooFewMatchesError("fusion produced no points: the depth maps do not agree "
                                 "(try --quality quality or a lower --min-score)", d.fused)
    return points


def _mesh_step(d: DensePaths, opts: DenseOptions, state: StageState) -> int:
    """Poisson-mesh the fused cloud (unless done for this cloud and settings); the number of
    vertices (an empty mesh is a warning, not a failure: the cloud stands)."""
    recipe = {"fused": stamp(d.fused), "depth": opts.mesh_depth, "trim": opts.mesh_trim}
    if not state.current("mesh", recipe) or not d.mesh.exists():
        _mesh(d, opts)
        state.record("mesh", recipe)
    vertices = vertex_count(d.mesh)
    if vertices == 0:
        log.warning("Poisson meshing gave an empty mesh (try --mesh-depth 8 or --mesh-trim 0)")
    return vertices


def _undistort(ws: Workspace, model_dir: Path, opts: DenseOptions) -> None:
    d = ws.dense_paths
    for sub in d.undistorted:
        shutil.rmtree(sub, ignore_errors=True)
    d.root.mkdir(parents=True, exist_ok=True)
    undistort = pycolmap.UndistortCameraOptions()
    undistort.max_image_size = opts.max_image_size
    pycolmap.undistort_images(d.root, model_dir, ws.source, output_type="COLMAP",
                              undistort_options=undistort)


def fusion_input(opts: DenseOptions) -> str:
    """Which of COLMAP's depth-map kinds fusion reads."""
    return "geometric" if opts.quality == "quality" or pycolmap.has_cuda else "photometric"


def compute_depth_maps(ws: Workspace, opts: DenseOptions, workers_cost,
                       executor: Executor | None = None, on_error: str = "fail",
                       failures: dict[str, str] | None = None) -> tuple[list[str], int]:
    """Depth and normal maps of every undistorted image without one; returns (names, skipped).
    With ``on_error="skip"`` an image whose map fails on its input is left out and added to
    ``failures``.

    The maps are computed on ``executor`` (default: a local pool, one worker per core).

    A map's file marks it done (it is written last, atomically), so a killed run resumes with
    the images it had not finished.
    """
    d = ws.dense_paths
    model = pycolmap.Reconstruction(str(d.sparse))
    if pycolmap.has_cuda:
        return _cuda_patch_match(d, model, opts)
    kind = fusion_input(opts)
    posed = {im.name for im in model.images.values() if im.has_pose}
    finished = {n for n in posed if d.depth_map(n, kind).exists()}
    if finished == posed:
        return sorted(finished), len(finished)  # all done: no need to plan again
    plans = plan_views(model, opts.num_sources)
    names = sorted(p["name"] for p in plans)
    todo = [p for p in plans if not d.depth_map(p["name"]).exists()]
    failures = failures if failures is not None else {}
    with using(executor) as pool:
        _run_tasks("depth maps", _DepthTask(d, opts), todo, pool, workers_cost, on_error,
                   failures)
        plans = [p for p in plans if p["name"] not in failures]
        if kind == "geometric":
            # Reads only the neighbours' photometric maps, so the order does not matter.
            todo_geo = [p for p in plans if not d.depth_map(p["name"], "geometric").exists()]
            _run_tasks("consistency", _ConsistencyTask(d, plans), todo_geo, pool, workers_cost,
                       on_error, failures)
    names = [n for n in names if n not in failures]
    return names, len([n for n in names if n in finished])


def _run_tasks(label: str, task, items: list, executor: Executor, workers_cost,
               on_error: str, failures: dict[str, str]) -> None:
    """``task(item)`` for every plan on ``executor``; the tasks write their own files."""
    with progress.bar(label, len(items)) as advance:
        for outcome in executor.map(task, items):
            if outcome.error is not None and on_error == "skip":
                log.warning("skipped: %s", outcome.error)
                failures[items[outcome.index]["name"]] = str(outcome.error)
            else:
                _, cpu, peak = outcome.get()
                workers_cost.add(0.0 if executor.in_process else cpu, peak)
            advance(1)


def _cuda_patch_match(d: DensePaths, model, opts: DenseOptions) -> tuple[list[str], int]:
    """COLMAP's own PatchMatch (CUDA builds of pycolmap only), geometric maps for fusion."""
    names = sorted(im.name for im in model.images.values() if im.has_pose)
    done = [n for n in names if d.depth_map(n, "geometric").exists()]
    if len(done) < len(names):
        options = pycolmap.PatchMatchOptions()
        options.max_image_size = opts.max_image_size
        options.geom_consistency = True
        log.info("pycolmap has CUDA: depth maps by COLMAP's PatchMatch")
        pycolmap.patch_match_stereo(d.root, "COLMAP", "option-all", options)
    return [n for n in names if d.depth_map(n, "geometric").exists()], len(done)


def plan_views(model, num_sources: int) -> list[dict]:
    """Per registered image: its best source views and its depth range, from the sparse points.

    Sources are ranked by the shared points seen at a triangulation angle of at least 2 degrees
    (weighted up to 10 degrees), so near-duplicates and barely overlapping views rank low.
    """
    images = {i: im for i, im in model.images.items() if im.has_pose}
    centres = {i: np.asarray(im.projection_center()) for i, im in images.items()}
    plans = []
    for i, im in images.items():
        score: dict[int, float] = {}
        depths = []
        pose = im.cam_from_world()
        R, t = np.asarray(pose.rotation.matrix()), np.asarray(pose.translation)
        for p2d in im.points2D:
            if not p2d.has_point3D():
                continue
            point = model.points3D[p2d.point3D_id]
            X = np.asarray(point.xyz)
            depths.append((R @ X + t)[2])
            ray_i = X - centres[i]
            for el in point.track.elements:
                j = el.image_id
                if j == i or j not in images:
                    continue
                ray_j = X - centres[j]
                cos = ray_i @ ray_j / (np.linalg.norm(ray_i) * np.linalg.norm(ray_j) + 1e-12)
                angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
                if angle >= 2.0:
                    score[j] = score.get(j, 0.0) + min(angle / 10.0, 1.0)
        sources = [j for j, _ in sorted(score.items(), key=lambda kv: -kv[1])][:num_sources]
        if len(sources) < 2 or len(depths) < 10:
            log.warning("no depth map for %s: %d usable source views, %d sparse points",
                        im.name, len(sources), len(depths))
            continue
        z = np.asarray(depths)
        near, far = np.percentile(z, 1) * 0.8, np.percentile(z, 99) * 1.25
        plans.append({"image_id": i, "name": im.name, "sources": sources,
                      "near": float(max(near, 1e-6)), "far": float(far)})
    if not plans:
        raise TooFewMatchesError("no image has enough source views and sparse points for "
                                 "stereo", None)
    return plans


class _DepthTask:
    """Picklable per-image depth estimation (runs in a worker)."""

    def __init__(self, d: DensePaths, opts: DenseOptions) -> None:
        self.d = d
        self.opts = opts

    def __call__(self, plan: dict) -> tuple[str, float, float]:
        cpu = time.process_time()
        d = self.d
        model = _model(d.sparse)
        ref = model.images[plan["image_id"]]
        K_ref, R_ref, t_ref = _camera(model, ref)
        sources = []
        for j in plan["sources"]:
            src = model.images[j]
            K, R, t = _camera(model, src)
            R_rel = R @ R_ref.T
            sources.append(SourceView(image=_gray(d.images / src.name), K=K, R=R_rel,
                                      t=t - R_rel @ t_ref))
        opts = self.opts
        image = _gray(d.images / ref.name)
        floor = texture_floor(image, opts.texture_noise)
        if opts.quality == "quality":
            depth, normals, score = sweep_then_patchmatch(
                image, K_ref, sources, plan["near"], plan["far"], planes=planes_of(opts),
                sweep_window=opts.window, iterations=opts.patchmatch_iterations,
                seed=plan["image_id"], min_texture=floor)
            depth = filter_depth(depth, score, min_score=opts.min_score)
            normals[depth == 0] = 0
        else:
            depths = inverse_depth_planes(plan["near"], plan["far"], planes_of(opts))
            depth, score = plane_sweep(image, K_ref, sources, depths, window=opts.window,
                                       best_k=2, min_texture=floor)
            depth = filter_depth(depth, score, min_score=opts.min_score)
            normals = normals_from_depth(depth, K_ref)
        depth[np.all(normals == 0, axis=-1)] = 0
        name = ref.name
        write_colmap_array(d.normal_map(name), normals)
        # The depth map last: its presence marks the image as done.
        write_colmap_array(d.depth_map(name), depth)
        return name, time.process_time() - cpu, own_peak_memory_mb()


_MODELS: dict[tuple[str, str], object] = {}


def _model(path: Path):
    """The undistorted model, read once per worker (again if undistortion ran again)."""
    key = (str(path), stamp(ModelPaths.images_file(path)))
    if key not in _MODELS:
        _MODELS[key] = pycolmap.Reconstruction(str(path))
    return _MODELS[key]


def _camera(model, image) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cam = model.cameras[image.camera_id]
    pose = image.cam_from_world()
    return (np.asarray(cam.calibration_matrix()), np.asarray(pose.rotation.matrix()),
            np.asarray(pose.translation))


def _gray(path: Path) -> np.ndarray:
    return colmap_gray(read_image(path)).astype(np.float32) / 255.0


class _ConsistencyTask:
    """Picklable geometric-consistency check of one photometric map (runs in a worker)."""

    def __init__(self, d: DensePaths, plans: list[dict]) -> None:
        self.d = d
        self.plans = plans

    def __call__(self, plan: dict) -> tuple[str, float, float]:
        cpu = time.process_time()
        consistency_filter(self.d, plan, self.plans)
        return plan["name"], time.process_time() - cpu, own_peak_memory_mb()


def consistency_filter(d: DensePaths, plan: dict, plans: list[dict],
                       max_relative_error: float = 0.01, min_consistent: int = 1) -> None:
    """Write the geometric map of ``plan``'s image: its photometric depths that at least
    ``min_consistent`` source views' photometric maps agree with (within
    ``max_relative_error`` of the depth)."""
    model = _model(d.sparse)
    planned = {p["image_id"] for p in plans}
    ref = model.images[plan["image_id"]]
    K, R, t = _camera(model, ref)
    depth = read_colmap_array(d.depth_map(ref.name)).copy()
    normals = read_colmap_array(d.normal_map(ref.name)).copy()
    ys, xs = np.nonzero(depth > 0)
    if len(xs):
        X_ref = (np.linalg.inv(K) @ np.stack([xs, ys, np.ones_like(xs)]).astype(np.float64)) \
            * depth[ys, xs]
        X_world = R.T @ (X_ref - t[:, None])
        agree = np.zeros(len(xs), np.int32)
        for j in plan["sources"]:
            if j not in planned:
                continue
            src = model.images[j]
            Ks, Rs, ts = _camera(model, src)
            other = read_colmap_array(d.depth_map(src.name))
            Xs = Rs @ X_world + ts[:, None]
            uv = (Ks @ Xs)[:2] / np.maximum(Xs[2], 1e-12)
            col, row = np.round(uv[0]).astype(int), np.round(uv[1]).astype(int)
            inside = (Xs[2] > 0) & (col >= 0) & (col < other.shape[1]) & (row >= 0) & \
                (row < other.shape[0])
            seen = np.zeros(len(xs))
            seen[inside] = other[row[inside], col[inside]]
            agree += (seen > 0) & (np.abs(seen - Xs[2]) <= max_relative_error * Xs[2])
        drop = agree < min_consistent
        depth[ys[drop], xs[drop]] = 0
        normals[ys[drop], xs[drop]] = 0
    write_colmap_array(d.normal_map(ref.name, "geometric"), normals)
    write_colmap_array(d.depth_map(ref.name, "geometric"), depth)  # last: marks it done


def _fuse(d: DensePaths, names: list[str], opts: DenseOptions) -> None:
    atomic.write_text(d.fusion_cfg, "".join(n + "\n" for n in names))
    fusion = pycolmap.StereoFusionOptions()
    fusion.min_num_pixels = opts.min_num_pixels
    fusion.max_reproj_error = opts.max_reproj_error
    fusion.max_depth_error = opts.max_depth_error
    fusion.max_normal_error = opts.max_normal_error
    fusion.num_threads = resolve_jobs(opts.fusion_threads)
    tmp = d.staging(d.fused)
    fused = pycolmap.stereo_fusion(str(tmp), str(d.root), "COLMAP",
                                   input_type=fusion_input(opts), options=fusion,
                                   output_type="PLY")
    del fused
    # The visibility file goes first: fused.ply is what marks fusion as finished.
    vis = d.staging(d.fused_vis)
    if vis.exists():
        vis.replace(d.fused_vis)
    tmp.replace(d.fused)


def _mesh(d: DensePaths, opts: DenseOptions) -> None:
    meshing = pycolmap.PoissonMeshingOptions()
    meshing.depth = opts.mesh_depth
    meshing.trim = opts.mesh_trim
    tmp = d.staging(d.mesh)
    pycolmap.poisson_meshing(str(d.fused), str(tmp), meshing)
    if not tmp.exists():
        raise TooFewMatchesError("Poisson meshing made no mesh from this cloud (too few or "
                                 "too scattered points?)", d.fused)
    tmp.replace(d.mesh)


# -- small helpers ---------------------------------------------------------------------------------
def stamp(path: Path) -> str:
    """A file's size and modification time: what a step's recipe names its input by."""
    st = path.stat()
    return f"{st.st_size}-{st.st_mtime_ns}"


def _maps_stamp(d: DensePaths, names: list[str], kind: str) -> str:
    h = hashlib.sha256()
    for n in names:
        h.update(f"{n}:{stamp(d.depth_map(n, kind))}".encode())
    return h.hexdigest()


def _add_to_report(ws: Workspace, result: DenseResult, opts: DenseOptions) -> None:
    paths = ws.models()
    if paths.load_report():
        save_report(paths, "dense", {"dense_points": result.dense_points, "dense": {
            **result.summary(), "stages": result.stages, "options": to_dict(opts)}})
