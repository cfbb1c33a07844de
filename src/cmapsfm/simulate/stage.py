"""The ``simulate`` stage: plan a survey, write its truth, then render its frames on the
executor (each worker reads the truth it renders from: the height map and the albedo)."""

from __future__ import annotations

import functools
import logging
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..core import atomic, progress
from ..core.executor import Executor, using
from ..core.options import SimulateOptions, to_dict
from ..core.workspace import SimulationPaths, TruthPaths, Workspace
from ..image.imageio import read_image, scan_images
from .plan import DICTIONARY, Plan, make_plan
from .revisit import site_digest, write_changes
from .truth import write_albedo, write_cameras, write_height, write_markers, write_surface
from .water import WATERS

log = logging.getLogger(__name__)

#: Frames per task: a worker's share of the resumable work.
CHUNK = 4


@dataclass
class SimulateResult:
    output: Path
    frames: int
    rendered: int
    seconds: float
    survey: dict

    @property
    def images_dir(self) -> Path | None:
        return None if self.survey["video"] else self.output / "images"

    @property
    def truth_dir(self) -> Path:
        return self.output / "truth"

    def summary(self) -> dict:
        keys = ("path", "water", "plot_m", "gsd_m", "forward_overlap", "side_overlap",
                "markers")
        return {"output": str(self.output), "frames": self.frames, "rendered": self.rendered,
                "seconds": round(self.seconds, 1), **{k: self.survey[k] for k in keys},
                "video": self.survey["video"]}

    def message(self) -> str:
        s = self.survey
        what = "video.mp4" if s["video"] else "images/"
        return (f"{self.frames} frames of a {s['plot_m']:g} m {s['path']} in {s['water']} "
                f"water ({self.rendered} rendered in {self.seconds:.1f} s), ground "
                f"resolution {s['gsd_m'] * 1000:.2f} mm, overlap {s['forward_overlap']:.0%} "
                f"forward, {s['side_overlap']:.0%} side, {s['markers']} markers -> "
                f"{self.output / what} and {self.truth_dir}")


def simulate(output: str | Path, opts: SimulateOptions | None = None, *,
             executor: Executor | None = None) -> SimulateResult:
    """Render a simulated survey into ``output`` (``images/`` or ``video.mp4``, and
    ``truth/``); a rerun with the same options renders only the frames not yet written.

    Raises
    ------
    InputError
        The texture folder is missing or holds no readable image.
    WorkspaceError
        ``output`` holds files that are not an earlier simulation's, or overlaps the
        textures.
    """
    opts = opts or SimulateOptions()
    start = time.perf_counter()
    textures = Path(opts.textures).resolve() if opts.textures else None
    if textures is not None:
        scan_images(textures)  # a missing or empty folder is named now
    site = Path(opts.site).resolve() if opts.site else None
    paths = SimulationPaths(output, textures, site)
    paths.check_output()
    recipe = {k: v for k, v in to_dict(opts).items() if k != "output"}
    if site is not None:  # the same site made again is another site
        recipe["site"] = {"folder": str(site), "made": site_digest(site)}
    survey = atomic.read_json(paths.truth.manifest)
    if survey.get("recipe") != recipe or survey.get("cmapsfm") != __version__:
        if survey:
            log.info("simulate: %s was made with other options; making it again",
                     paths.root)
        _clear(paths)
        with progress.step("simulate: plan and truth"):
            survey = _write_truth(paths, make_plan(opts, textures), opts, recipe)
    names = [f["name"] for f in survey["frames"]]
    encoded = survey["video"] and paths.video.exists()  # its frames are gone, and done
    todo = [] if encoded else [k for k, name in enumerate(names)
                               if not _frame_path(paths, survey, name).exists()]
    with using(executor) as pool, progress.step("simulate: frames"), \
            progress.bar("simulate: frames", len(names)) as advance:
        advance(len(names) - len(todo))
        chunks = [tuple(todo[i:i + CHUNK]) for i in range(0, len(todo), CHUNK)]
        for outcome in pool.map(_render_task, [(str(paths.root), str(textures or ""), c)
                                               for c in chunks]):
            advance(len(outcome.get()))
    if survey["video"] and not encoded:
        _encode_video(paths, survey)
    return SimulateResult(paths.root, len(names), len(todo), time.perf_counter() - start,
                          survey)


def _clear(paths: SimulationPaths) -> None:
    """Remove an earlier simulation's outputs (check_output made sure they are)."""
    for folder in (paths.images_dir, paths.truth.root, paths.scratch_dir):
        if folder.is_dir():
            shutil.rmtree(folder)
    paths.video.unlink(missing_ok=True)


def _names(plan: Plan, opts: SimulateOptions) -> list[str]:
    """Stills ``frame_00001.jpg``...; a video's frames as ``cmapsfm frames`` names them."""
    if opts.video:
        return [Workspace.frame_name("video", k, p.time, "jpg") for k, p in
                enumerate(plan.poses)]
    return [f"frame_{k + 1:05d}.jpg" for k in range(len(plan.poses))]


def _write_truth(paths: SimulationPaths, plan: Plan, opts: SimulateOptions,
                 recipe: dict) -> dict:
    """Every truth file, then ``survey.json`` last: its presence means the truth is whole."""
    names = _names(plan, opts)
    truth = paths.truth
    write_cameras(truth, plan.camera, names, plan.poses)
    write_surface(truth.surface, plan.floor)
    write_height(truth.height, plan.floor)
    write_albedo(truth, plan.albedo, plan.floor, plan.texel)
    write_markers(truth.markers, plan.boards, DICTIONARY)
    if plan.changes is not None:
        write_changes(truth.changes, plan.changes)
    across, along = plan.camera.footprint(opts.altitude)
    water = WATERS[opts.water].scaled(opts.water_scale)
    survey = {
        "cmapsfm": __version__, "recipe": recipe, "path": opts.path, "water": opts.water,
        "video": opts.video, "plot_m": round(plan.side, 4), "plot": list(plan.plot),
        "floor_extent": list(plan.floor.extent), "floor_cell_m": plan.floor.cell,
        "albedo_texel_m": plan.texel, "gsd_m": plan.gsd,
        "frame_spacing_m": plan.step, "strip_spacing_m": plan.strip,
        "forward_overlap": 1 - plan.step / along, "side_overlap": 1 - plan.strip / across,
        "fps": opts.speed / plan.step, "markers": len(plan.boards),
        "camera": {"model": "OPENCV", "width": plan.camera.width,
                   "height": plan.camera.height, "params": plan.camera.params},
        "water_model": {"attenuation": water.attenuation, "backscatter": water.backscatter,
                        "veil": water.veil, "ambient": water.ambient(opts.depth).tolist()},
    }
    if plan.changes is not None:
        survey["site"] = recipe["site"]["folder"]
        survey["changes"] = {
            "count": len(plan.changes),
            "gained_m3": sum(c.volume for c in plan.changes if c.volume > 0),
            "lost_m3": -sum(c.volume for c in plan.changes if c.volume < 0)}
    survey["frames"] = [{"name": n, "time": p.time, "R": p.R.ravel().tolist(),
                         "C": p.C.tolist(), "velocity": p.velocity.tolist()}
                        for n, p in zip(names, plan.poses)]
    atomic.write_json(truth.manifest, survey)
    return survey


def _frame_path(paths: SimulationPaths, survey: dict, name: str) -> Path:
    return paths.scratch_path(name) if survey["video"] else paths.image_path(name)


def _render_task(item: tuple[str, str, tuple[int, ...]]) -> list[int]:
    """Render frames ``item[2]`` of the simulation at ``item[0]`` (a worker's task)."""
    import piexif

    from ..image.imageio import write_image
    from .paths import Pose

    root, textures, indices = item
    paths = SimulationPaths(root, Path(textures) if textures else None)
    truth = paths.truth
    survey, renderer = _renderer(str(truth.root), truth.manifest.stat().st_mtime_ns)
    opts = survey["recipe"]
    fx, width = survey["camera"]["params"][0], survey["camera"]["width"]
    exif = None if survey["video"] else piexif.dump({
        "0th": {piexif.ImageIFD.Make: b"cmapsfm", piexif.ImageIFD.Model: b"simulate"},
        "Exif": {piexif.ExifIFD.FocalLength: (int(round(fx * 6170 / width)), 1000),
                 piexif.ExifIFD.FocalLengthIn35mmFilm: int(round(fx * 36 / width))}})[6:]
    for k in indices:
        f = survey["frames"][k]
        pose = Pose(np.reshape(f["R"], (3, 3)), np.asarray(f["C"]),
                    np.asarray(f["velocity"]), f["time"])
        rng = np.random.default_rng([opts["seed"], k])
        image = renderer.frame(pose, exposure=opts["exposure"], noise=opts["noise"], rng=rng)
        write_image(_frame_path(paths, survey, f["name"]), image,
                    jpeg_quality=97 if survey["video"] else opts["jpeg_quality"], exif=exif)
    return list(indices)


@functools.lru_cache(maxsize=1)
def _renderer(truth_dir: str, mtime_ns: int):
    """The survey and its renderer, made once per worker from the truth files (the
    manifest's time tells a new simulation in the same folder)."""
    from .camera import Camera
    from .render import Renderer
    from .truth import read_albedo, read_height
    from .water import Water

    truth = TruthPaths(truth_dir)
    survey = atomic.read_json(truth.manifest)
    floor = read_height(truth.height)
    albedo, texel, _, _ = read_albedo(truth)
    cam = survey["camera"]
    camera = Camera(cam["width"], cam["height"], *cam["params"])
    w = survey["water_model"]
    water = Water(tuple(w["attenuation"]), tuple(w["backscatter"]), tuple(w["veil"]))
    opts = survey["recipe"]
    return survey, Renderer(floor, albedo, texel, camera, water, opts["depth"], opts["light"])


def _encode_video(paths: SimulationPaths, survey: dict) -> None:
    """The rendered frames, in order, as an MPEG-4 video at the survey's frame rate."""
    import cv2

    cam = survey["camera"]
    with atomic.atomic_path(paths.video) as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), survey["fps"],
                                 (cam["width"], cam["height"]))
        try:
            for f in survey["frames"]:
                frame = read_image(paths.scratch_path(f["name"]))
                writer.write(np.ascontiguousarray(frame[..., ::-1]))
        finally:
            writer.release()
    shutil.rmtree(paths.scratch_dir)
