"""The ``cmapsfm`` command line: a thin layer over the stage functions.

Every flag of a stage is made from a field of its options dataclass (:mod:`cmapsfm.core.options`):
name, type, choices, help and default are written once there, and the same field is the config
file's key and the environment variable ``CMAPSFM_<STAGE>_<KEY>``. Each command resolves its
options (defaults < config file < environment < flags), opens the workspace, calls one stage
function and prints a summary on stderr (``--json``: one object on stdout). Errors become one
line on stderr and the exit code of their type (see :mod:`cmapsfm.core.errors`).

The stage modules are imported inside the commands, so ``cmapsfm --help`` and a mistyped flag
answer without loading pycolmap, OpenCV or numba.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import logging
import shutil
import signal
import sys
import threading
import traceback
import typing
from pathlib import Path
from typing import Any, Callable, Iterator

import click

from . import __version__
from .core import errors, options, progress
from .core.errors import CmapsfmError
from .core.workspace import release_locks

log = logging.getLogger("cmapsfm")


# -- flags from the options dataclasses ---------------------------------------------------------
def _param_name(stage: str, key: str) -> str:
    return f"{stage}__{key}"


def flag_of(stage: str, f: dataclasses.Field) -> tuple[str, ...]:
    """The command-line spellings of option ``f`` of ``stage``: ``--key-with-dashes`` (or the
    field's ``flag``), then its ``short`` alias."""
    long = f.metadata.get("flag") or "--" + f.name.replace("_", "-")
    short = f.metadata.get("short")
    return (long, short) if short else (long,)


def _option(stage: str, cls: type, f: dataclasses.Field) -> Callable:
    hint = typing.get_type_hints(cls)[f.name]
    help_text = options.help_of(cls, f.name)
    long, *short = flag_of(stage, f)
    name = _param_name(stage, f.name)
    if hint is bool:
        return click.option(f"{long}/--no-{long[2:]}", *short, name, default=None,
                            help=help_text)
    if typing.get_origin(hint) is typing.Literal:
        kind: Any = click.Choice(typing.get_args(hint))
    else:
        kind = {int: int, float: float, str: str}[hint]
    if f.metadata.get("nargs", 1) > 1:  # the words joined: the config file's form
        return click.option(long, *short, name, type=kind, nargs=f.metadata["nargs"],
                            default=None, help=help_text,
                            callback=lambda _ctx, _param, words: " ".join(words) if words
                            else None)
    return click.option(long, *short, name, type=kind, default=None, help=help_text)


def stage_flags(*stages: str, exclude: tuple[str, ...] = ()) -> Callable:
    """Add a flag for every field of these stages' options (``exclude``: ``stage.key``)."""

    def decorate(fn: Callable) -> Callable:
        for stage in reversed(stages):
            cls = options.STAGES[stage]
            for f in reversed(dataclasses.fields(cls)):
                if f"{stage}.{f.name}" not in exclude:
                    fn = _option(stage, cls, f)(fn)
        fn.__cmapsfm_stages__ = stages
        return fn

    return decorate


def split_flags(params: dict[str, Any]) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """``({stage: {key: value}}, other parameters)`` from a command's parsed parameters."""
    flags: dict[str, dict[str, Any]] = {}
    rest = {}
    for name, value in params.items():
        stage, sep, key = name.partition("__")
        if sep:
            flags.setdefault(stage, {})[key] = value
        else:
            rest[name] = value
    return flags, rest


# -- shared plumbing -----------------------------------------------------------------------------
class Context:
    """What every command gets: resolved options, output mode, verbosity."""

    def __init__(self, config: Path | None, flags: dict[str, dict[str, Any]], as_json: bool,
                 verbose: bool, quiet: bool) -> None:
        self.config_file = config
        self.config = options.load_config(config)
        self.flags = flags
        self.as_json = as_json
        self.verbose = verbose
        self.quiet = quiet

    def opts(self, stage: str) -> Any:
        """``stage``'s options: defaults < config file < environment < this command's flags."""
        return options.resolve(stage, self.config, self.flags.get(stage),
                               config_file=self.config_file)

    def pipeline_options(self) -> options.PipelineOptions:
        """Every stage's options, for the commands that drive several (run, compare)."""
        return options.PipelineOptions(**{f.name: self.opts(f.name) for f in
                                          dataclasses.fields(options.PipelineOptions)})

    def workspace(self, images: Path | None, workspace: Path):
        """Open ``workspace`` for ``images`` (a folder, or a video file), or as it is."""
        from .core.workspace import Workspace

        if images is None:
            return Workspace.open(workspace).lock()
        # Input that cannot be read leaves no workspace tied to it.
        if images.is_file():
            from .video.decode import probe

            probe(images)
        else:
            from .image.imageio import scan_images

            scan_images(images, case_twins=True)  # told apart or not where the workspace is
        return Workspace.create(workspace, images).lock()

    def executor(self, ws):
        """The executor the options name, checked against ``ws``'s paths; a context manager
        that frees its workers."""
        from .core.executor import make_executor

        opts = self.opts("executor")
        ws.save_options("executor", opts)
        if opts.kind == "dask" and not self.verbose:
            import distributed  # noqa: F401  (its import sets its loggers' levels: first)

            # its reconnect attempts are logged as errors with tracebacks; the error this
            # command ends with says what matters in one line
            for name in ["distributed", *logging.root.manager.loggerDict]:
                if name.startswith("distributed"):  # its config sets some children's levels
                    logging.getLogger(name).setLevel(logging.CRITICAL)
        executor = make_executor(opts)
        try:
            executor.require_paths(ws.root, ws.source)
        except BaseException:
            executor.close()
            raise
        return executor

    def emit(self, summary: dict, message: str) -> None:
        """Machine-readable ``summary`` on stdout with ``--json``, else ``message`` on stderr."""
        if self.as_json:
            click.echo(json.dumps(summary))
        elif not self.quiet:
            click.echo(message, err=True)


@contextlib.contextmanager
def _command_logging(verbose: bool, quiet: bool) -> Iterator[None]:
    """The ``cmapsfm`` logger writes to stderr for one command, then is as it was: a command
    run in-process (a notebook, a test, a host program) leaves no handlers behind, and so do
    :func:`progress.shown` and :func:`_sigterm_raises`."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("cmapsfm: %(message)s"))
    root = logging.getLogger("cmapsfm")
    before = root.handlers[:], root.level, root.propagate
    root.handlers[:] = [handler]
    root.setLevel(logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO)
    root.propagate = False
    try:
        yield
    finally:
        root.handlers[:], level, root.propagate = before
        root.setLevel(level)


class StageCommand(click.Command):
    """A command whose ``--help`` lists its options by stage: the common ones first (``-w``
    at the top), then a section per stage saying where its keys go in a config file and in
    the environment."""

    def format_options(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        groups: dict[str, list[tuple[str, str]]] = {"": []}
        for param in self.get_params(ctx):
            record = param.get_help_record(ctx)
            if record is not None and isinstance(param, click.Option):
                stage, sep, _ = (param.name or "").partition("__")
                groups.setdefault(stage if sep else "", []).append(record)
        common = sorted(groups.pop(""), key=lambda r: not r[0].startswith("-w"))
        with formatter.section("Options"):
            formatter.write_dl(common)
        for stage, rows in groups.items():
            with formatter.section(f"{stage.capitalize()} options (config [{stage}], "
                                   f"environment CMAPSFM_{stage.upper()}_*)"):
                formatter.write_dl(rows)


def _terminated(signum: int, frame: Any) -> None:
    raise errors.Terminated()


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    """SIGTERM raises :class:`errors.Terminated` for one command (so it ends as a rerun
    resumes), then is handled as before; only the main thread can set a handler."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.signal(signal.SIGTERM, _terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


def command(group: click.Group, name: str, *stages: str, exclude: tuple[str, ...] = (),
            **kwargs: Any) -> Callable:
    """A subcommand with the common flags, the flags of ``stages``' options, and the
    error-to-exit-code mapping."""

    def decorate(fn: Callable) -> Callable:
        @group.command(name, cls=StageCommand, **kwargs)
        @click.option("-c", "--config", type=click.Path(path_type=Path, dir_okay=False),
                      help="Config file (TOML or YAML): one table per stage.")
        @click.option("--json", "as_json", is_flag=True,
                      help="Print one JSON object with the results on stdout.")
        @click.option("-v", "--verbose", is_flag=True,
                      help="More detail; COLMAP's log and tracebacks on stderr.")
        @click.option("-q", "--quiet", is_flag=True, help="Only warnings and errors.")
        @stage_flags(*stages, exclude=exclude)
        @functools.wraps(fn)
        def wrapper(config, as_json, verbose, quiet, **params):
            with _command_logging(verbose, quiet), progress.shown(not quiet and not as_json), \
                    _sigterm_raises():
                return _run(config, as_json, verbose, quiet, params)

        def _run(config, as_json, verbose, quiet, params):
            try:
                flags, rest = split_flags(params)
                try:
                    return fn(Context(config, flags, as_json, verbose, quiet), **rest)
                finally:
                    release_locks()
            except CmapsfmError as err:
                if verbose:
                    traceback.print_exc()
                click.echo(f"cmapsfm: error: {err}", err=True)
                sys.exit(err.exit_code)
            except BrokenPipeError:  # e.g. piped into `head`: not an error
                sys.stderr.close()
                sys.exit(errors.OK)
            except KeyboardInterrupt:
                click.echo("cmapsfm: interrupted; rerun the same command to resume", err=True)
                sys.exit(errors.INTERRUPTED)
            except errors.Terminated:
                click.echo("cmapsfm: terminated; rerun the same command to resume", err=True)
                sys.exit(errors.TERMINATED)
            except Exception as err:  # a bug: say so, show the traceback only with -v
                if errors.disk_full(err):
                    click.echo(f"cmapsfm: error: {_disk_full_message(err, params)}", err=True)
                    sys.exit(errors.WORKSPACE)
                if verbose:
                    traceback.print_exc()
                click.echo(f"cmapsfm: internal error: {type(err).__name__}: {err} "
                           "(rerun with -v for the traceback)", err=True)
                sys.exit(errors.INTERNAL)

        return wrapper

    return decorate


def _disk_full_message(err: BaseException, params: dict) -> str:
    """One line for a full disk: where, how much is left, and that a rerun resumes (every
    output is written whole or not at all, so nothing half-written is left)."""
    where = Path(getattr(err, "filename", None) or params.get("workspace") or
                 params.get("output") or ".")
    probe = next((p for p in (where, *where.parents) if p.exists()), Path("."))
    free = shutil.disk_usage(probe).free / 1e6
    return (f"{where}: no space left on the device ({free:.0f} MB free); free some and rerun "
            "the same command to resume")


def workspace_option(fn: Callable) -> Callable:
    return click.option("-w", "--workspace", required=True, type=click.Path(path_type=Path),
                        help="Output folder (made if missing); the input folder is recorded "
                             "there, so later commands need only -w.")(fn)


def images_argument(required: bool = False) -> Callable:
    return click.argument("images", required=required, type=click.Path(path_type=Path))


def _batch_message(verb: str, result) -> str:
    return (f"{verb} {result.images} images: {result.written} written, {result.skipped} "
            f"already done, {result.failed} failed, in {result.seconds:.1f} s -> "
            f"{result.output_dir}")


def _exit_if_failed(failed: int) -> None:
    """``--on-error skip`` goes on past bad images, but a script must still learn of them."""
    if failed:
        log.warning("%d image(s) left out as unreadable: exit %d", failed, errors.BAD_INPUT)
        sys.exit(errors.BAD_INPUT)


# -- commands ------------------------------------------------------------------------------------
@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="cmapsfm")
def main() -> None:
    """Structure-from-Motion for hard imagery (underwater, murky, low contrast).

    Features are found on enhanced or colormapped images; the model is built from the originals.
    Inputs are never modified. Exit codes: 0 ok, 1 internal error, 2 usage/options, 3 bad input
    image or folder, 4 workspace problem, 5 too few matches, 6 Dask cluster problem,
    130 interrupted, 143 terminated (SIGTERM).
    """


@command(main, "enhance", "enhance", "input", "executor")
@images_argument()
@workspace_option
def enhance_cmd(ctx: Context, images: Path | None, workspace: Path) -> None:
    """Enhance every image: per-channel RGB stretch, then CLAHE (4x4 tiles, clip 2).

    Writes WS/enhanced/<name> in the input's format, EXIF copied. A rerun skips finished images.
    """
    from .image.stages import enhance

    opts = ctx.opts("enhance")
    ws = ctx.workspace(images, workspace)
    with ctx.executor(ws) as executor:
        result = enhance(ws, opts, on_error=ctx.opts("input").on_error, executor=executor)
    ctx.emit(result.summary(), _batch_message("enhanced", result))
    _exit_if_failed(result.failed)


@main.group("colormap")
def colormap_group() -> None:
    """The 22 OpenCV colormaps: list them, apply them, preview all on one image."""


@command(colormap_group, "list")
def colormap_list(ctx: Context) -> None:
    """List the colormaps and their gray tone curves.

    'folds (N)': the curve turns back by N gray levels, creating extra edges for SIFT.
    """
    from .image.colormaps import describe

    rows = describe()
    if ctx.as_json:
        click.echo(json.dumps(rows))
        return
    click.echo(f"{'name':<17} {'tone curve':<16} gray range")
    for row in rows:
        shape = f"folds ({row['fold_depth']})" if row["folds"] else "monotonic"
        click.echo(f"{row['name']:<17} {shape:<16} {row['gray_min']:>3}..{row['gray_max']}")


@command(colormap_group, "apply", "colormap", "input", "executor")
@images_argument()
@workspace_option
def colormap_apply(ctx: Context, images: Path | None, workspace: Path) -> None:
    """Write colormapped copies under WS/colormapped/NAME/ for each map of --maps."""
    from .image.stages import apply_colormaps

    opts = ctx.opts("colormap")
    ws = ctx.workspace(images, workspace)
    with ctx.executor(ws) as executor:
        results = apply_colormaps(ws, opts, enhance_opts=ctx.opts("enhance"),
                                  on_error=ctx.opts("input").on_error, executor=executor)
    if not ctx.as_json and not ctx.quiet:
        for name, result in results.items():
            click.echo(_batch_message(f"colormap {name}:", result), err=True)
    summaries = {name: r.summary() for name, r in results.items()}
    if ctx.as_json:
        click.echo(json.dumps(next(iter(summaries.values())) if len(summaries) == 1
                              else summaries))
    _exit_if_failed(max(r.failed for r in results.values()))


@command(colormap_group, "preview", "preview")
@click.argument("image", type=click.Path(path_type=Path, dir_okay=False))
def colormap_preview(ctx: Context, image: Path) -> None:
    """Draw all 22 maps on one (enhanced) image, each tile with its SIFT keypoint count."""
    from .image.stages import preview

    result = preview(image, ctx.opts("preview"), enhance_opts=ctx.opts("enhance"))
    counts = result.keypoints
    best = max(counts, key=counts.get) if counts else None
    ctx.emit(result.summary(), f"wrote {result.output}" + (
        f"; most keypoints: {best} ({counts[best]})" if best else ""))


@command(main, "select-colormap", "select", "features", "input", "executor")
@images_argument()
@workspace_option
def select_cmd(ctx: Context, images: Path | None, workspace: Path) -> None:
    """Pick the colormap (or none) that gives the most reliable matches: a tournament.

    The race (default): every survivor is scored on the same growing set of consecutive image
    pairs (verified inliers), and one is dropped only when it trails the leader with
    confidence over at least --min-pairs pairs; --schedule paper drops the worst running
    total every round (the paper's Algorithm 1). Writes WS/selection/ (rounds.txt,
    rounds.json, ranking.json, tournament.png); 'reconstruct' takes the winner. A set on
    which no model is possible, or whose frames hold no depth, ends with exit 5 and the
    verdict, as 'run' does.
    """
    from .pipeline import raise_if_no, select

    ws = ctx.workspace(images, workspace)
    with ctx.executor(ws) as executor:
        result = select(ws, ctx.pipeline_options(), executor=executor)
    top = ", ".join(f"{r['name']} ({r['score']})" for r in result.ranking[:5])
    ctx.emit(result.summary(),
             f"winner: {result.winner}\n{result.verdict}\nranking: {top}, ...\n"
             f"{result.cost()} -> {result.ranking_path.parent}")
    _exit_if_failed(len(result.failures))
    raise_if_no(ws)  # no model possible, or no depth: the exit code 'run' gives


def _run_message(result) -> str:
    """The last lines of ``reconstruct`` and ``run``: warnings, repairs, splits, the model."""
    r = result.reconstruction.report
    lines = [f"warning: {w}" for w in r.warnings]
    lines += [f"repair {a.method}: {a.why}" for a in r.repair]
    lines += [f"split: {d}" for d in r.diagnosis]
    lines.append(
        f"features from '{r.variant}': {r.registered_images}/{r.images} images "
        f"registered, {r.points3D} points, {len(r.models)} model(s), "
        f"{r.inlier_matches} inlier matches, track length {r.mean_track_length:.2f}, "
        f"reprojection error {r.mean_reprojection_error:.3f} px, {r.seconds:.1f} s")
    lines.append(f"model: {result.reconstruction.model_dir}  "
                 f"report: {result.reconstruction.report_path}")
    if result.dense is not None:
        lines.append(f"dense: {result.dense.dense_points} points -> {result.dense.fused_path}")
    lines.append(f"page: {result.page.path}")
    if r.checked:  # the verdict on the variant against the originals closes the output
        lines.append(r.checked)
    return "\n".join(lines)


def _pipeline(ctx: Context, images: Path | None, workspace: Path, start: str) -> None:
    from .pipeline import run

    opts = ctx.pipeline_options()
    ws = ctx.workspace(images, workspace)
    with ctx.executor(ws) as executor:
        result = run(ws, opts, start=start, executor=executor, verbose=ctx.verbose)
    summary = result.summary()
    if start == "reconstruct":
        summary.pop("variant")
    ctx.emit(summary, _run_message(result))
    _exit_if_failed(len(result.failures))


@command(main, "frames", "frames")
@click.argument("video", type=click.Path(path_type=Path, dir_okay=False))
@workspace_option
def frames_cmd(ctx: Context, video: Path, workspace: Path) -> None:
    """Extract a video's keyframes into WS/frames/, in one streaming pass.

    Drops black or blank frames, frames blurred against their neighbours and near-duplicates
    (too little motion since the last keyframe), and keeps consecutive keyframes overlapping
    (--min-overlap). Writes WS/reports/frames.json: frames read, kept and dropped, and why.
    'cmapsfm run VIDEO -w WS' does this first.
    """
    from .video.decode import probe
    from .video.stage import extract_frames

    if not video.is_file():
        probe(video)  # "no such video file", before a workspace is tied to it
    ws = ctx.workspace(video, workspace)
    result = extract_frames(ws, ctx.opts("frames"))
    ctx.emit(result.summary(), result.message())


@command(main, "reconstruct", "reconstruct", "features", "input", "executor")
@images_argument()
@workspace_option
def reconstruct_cmd(ctx: Context, images: Path | None, workspace: Path) -> None:
    """Sparse SfM: features from the chosen variant, cameras and colours from the originals.

    Writes WS/database.db, WS/sparse/<k>/ (largest model first: binary, text/, points3D.ply) and
    WS/reports/report.json + report.md. COLMAP's log goes to WS/logs/colmap.log unless -v.
    """
    _pipeline(ctx, images, workspace, "reconstruct")


@command(main, "run", "reconstruct", "features", "input", "executor")
@images_argument(required=True)
@workspace_option
def run_cmd(ctx: Context, images: Path, workspace: Path) -> None:
    """The whole pipeline: select-colormap, enhance, reconstruct (and dense). A rerun resumes.

    IMAGES is a folder of images, or a video file: its keyframes are extracted first (see
    'cmapsfm frames'). Options of each stage come from the config file's tables ([frames],
    [enhance], [select], [reconstruct], [dense]) and the environment; the flags here are
    reconstruct's.
    """
    _pipeline(ctx, images, workspace, "enhance")


@command(main, "dense", "dense", "input", "executor")
@workspace_option
def dense_cmd(ctx: Context, workspace: Path) -> None:
    """Dense point cloud on the CPU from the sparse model and the ORIGINAL images.

    Writes WS/dense/ (undistorted images, stereo/depth_maps, normal_maps, fused.ply; with
    --mesh, mesh.ply; with --texture, textured/mesh.obj and mesh.glb too). A rerun skips
    finished work.
    """
    from .dense.stage import dense
    from .page import report_page
    from .survey.texture import texture

    opts = ctx.opts("dense")
    ws = ctx.workspace(None, workspace)
    with ctx.executor(ws) as executor:
        result = dense(ws, opts, verbose=ctx.verbose, on_error=ctx.opts("input").on_error,
                       executor=executor)
        textured = texture(ws, opts) if opts.texture and result.mesh_vertices else None
        page = report_page(ws, ctx.opts("report"), executor=executor)
    summary = result.summary()
    text = (f"{result.dense_points} dense points from {result.depth_maps} depth maps "
            f"({result.depth_maps_skipped} already done) in {result.seconds:.1f} s -> "
            f"{result.fused_path}")
    if result.mesh_path is not None:
        text += f"\nmesh: {result.mesh_vertices} vertices -> {result.mesh_path}"
    if textured is not None:
        summary["textured"] = textured.summary()
        text += (f"\ntextured mesh: {textured.faces} faces, {textured.texture_size} px texture "
                 f"from {textured.views} views -> {textured.obj}, {textured.glb}")
    ctx.emit(summary, text + f"\npage: {page.path}")
    _exit_if_failed(len(result.failures))


@command(main, "export", "export")
@workspace_option
def export_cmd(ctx: Context, workspace: Path) -> None:
    """Write the main sparse model for other tools: COLMAP, nerfstudio, PLY.

    colmap and nerfstudio write WS/export/images (the undistorted originals) and
    WS/export/sparse/0; nerfstudio adds WS/export/transforms.json; ply writes
    WS/export/sparse.ply (points and camera centres).
    """
    from .survey.export import export

    result = export(ctx.workspace(None, workspace), ctx.opts("export"))
    what = (f"{result.points} points and {result.images} camera centres "
            f"({result.points + result.images} vertices, camera = 1 on the centres)"
            if result.format == "ply" else f"{result.images} images, {result.points} points")
    ctx.emit(result.summary(), f"{result.format}: {what} -> "
             + ", ".join(str(p) for p in result.paths))


@command(main, "scale", "scale", "executor")
@workspace_option
def scale_cmd(ctx: Context, workspace: Path) -> None:
    """Give the model true scale: metres from markers of known size or one known length.

    --markers 4X4_50 --marker-size 0.10 triangulates the markers' corners in the model;
    --distance IMG:X,Y IMG:X,Y METRES names two model points by a pixel each. The sparse
    models, the dense model, cloud and mesh are scaled; WS/reports/scale.json says how.
    """
    from .page import report_page
    from .survey.scale import scale

    ws = ctx.workspace(None, workspace)
    with ctx.executor(ws) as executor:
        result = scale(ws, ctx.opts("scale"), executor=executor)
        page = report_page(ws, ctx.opts("report"), executor=executor)
    ctx.emit(result.summary(), f"scaled by {result.factor:.6g} to metres ({result.method}"
             f"{_scale_spread(result)}): " + ", ".join(result.rescaled) + f"\npage: {page.path}")


def _scale_spread(result) -> str:
    """How well the scale is measured, in the method's own terms."""
    if result.method == "distance":
        return ""
    if not result.control:
        return (f", sides within {100 * result.residual:.2f}% (1 sd) over {result.lengths} "
                "marker sides")
    text = f", {result.lengths} control points fit to {1000 * result.residual:.1f} mm RMSE"
    check, estimate = result.control["check_rmse_m"], result.control["estimated_error_m"]
    if check:
        text += f"; {check['points']} check points: {1000 * check['total']:.1f} mm RMSE"
    if estimate:
        text += (f"; estimated error {1000 * estimate['total']:.1f} mm at the "
                 f"{estimate['at']}, less the points' stated accuracy")
    return text


@command(main, "ortho", "ortho")
@workspace_option
def ortho_cmd(ctx: Context, workspace: Path) -> None:
    """A site plan from above: an orthomosaic and a height map, as GeoTIFFs.

    Looks down the model's up (the plane the cameras move over, or the floor), from the
    dense cloud when there is one. Writes WS/ortho/: orthomosaic.tif and height.tif
    (Cloud-Optimized GeoTIFFs for QGIS, ArcGIS, GDAL), orthomosaic.png and height.png with
    .pgw world files and preview.png with a scale bar (the page's), ortho.json.
    """
    from .page import report_page
    from .survey.ortho import ortho

    ws = ctx.workspace(None, workspace)
    result = ortho(ws, ctx.opts("ortho"))
    page = report_page(ws, ctx.opts("report"))
    ctx.emit(result.summary(), f"plan {result.width} x {result.height} px at "
             f"{result.gsd:.4g} {result.units} per pixel from {result.points:,} {result.source} "
             f"points ({100 * result.coverage:.0f}% covered) -> {result.orthomosaic}, "
             f"{result.height_map}\npage: {page.path}")


@command(main, "change", "change", "executor")
@workspace_option
def change_cmd(ctx: Context, workspace: Path) -> None:
    """What changed since the first survey of a site: height gained and lost, and where.

    Moves this survey (-w) into the first's frame (--to WS: by --markers both saw, the
    control points both were fitted to, or the surveys' features), then compares their
    clouds on the first's plan. Writes WS/change/: difference.tif (a GeoTIFF of the height
    difference), difference.png and change.json (the volumes and where they are). Two
    surveys of different sites end with exit 5.
    """
    from .core.errors import OptionsError
    from .core.workspace import Workspace
    from .page import report_page
    from .survey.change import change

    opts = ctx.opts("change")
    if not opts.to:
        raise OptionsError("change needs --to: the workspace of the first survey of the site")
    ws = ctx.workspace(None, workspace)
    with ctx.executor(ws) as executor:
        result = change(ws, Workspace.open(opts.to), opts, executor=executor)
        page = report_page(ws, ctx.opts("report"), executor=executor)
    cubic = "m³" if result.units == "m" else "cubic model units"
    reg = result.registration
    ctx.emit(result.summary(), f"registered by {reg['method']} ({reg['used']} of "
             f"{reg['candidates']}, {reg['rms_gsd']:.2f} ground pixels rms); compared "
             f"{100 * result.first_compared:.0f}% of the first survey's plan and "
             f"{100 * result.second_compared:.0f}% of this one's: {len(result.regions)} "
             f"change(s) over {result.threshold:.3g} {result.units}{_at_edge(result.regions)}, "
             f"{result.gained:.4g} {cubic} gained, {result.lost:.4g} lost -> "
             f"{result.difference}\npage: {page.path}")


def _at_edge(regions: list[dict]) -> str:
    edge = sum(r["at_edge"] for r in regions)
    return (f" ({edge} at the edge of the ground both cover: only their compared part is "
            "counted, where the surveys' ground is thinnest)" if edge else "")


@command(main, "compare", "compare", "reconstruct", "features", "input", "executor",
         exclude=("reconstruct.dense",))
@images_argument()
@workspace_option
def compare_cmd(ctx: Context, images: Path | None, workspace: Path) -> None:
    """Reconstruct each variant with the same options; one table row each (Markdown, CSV).

    Writes WS/compare/<variant>/ and WS/reports/compare.md, compare.csv, compare.json and
    compare.html (the variants side by side).
    """
    from .compare import compare

    ws = ctx.workspace(images, workspace)
    with ctx.executor(ws) as executor:
        result = compare(ws, ctx.opts("compare"), stages=ctx.pipeline_options(),
                         executor=executor, verbose=ctx.verbose)
    ctx.emit(result.summary(), f"{result.verdict}\n\n" + result.markdown_path.read_text()
             .split("\n\n", 1)[1] + f"-> {result.markdown_path}, {result.csv_path}, "
             f"{ws.compare_html}")
    _exit_if_failed(len(result.failures))


@command(main, "simulate", "simulate", "executor")
def simulate_cmd(ctx: Context) -> None:
    """Render a survey of a synthetic reef plot, with the truth of everything it shows.

    A seafloor (rubble, coral heads, steep faces; --wreck), textured from --textures photos,
    flown by a GoPro-like camera (--path, --altitude, overlaps, --speed, --fps) through
    --water by the revised underwater image formation model. Writes OUT/images/ (or
    OUT/video.mp4) and OUT/truth/: sparse/ (the true cameras, COLMAP text), surface.ply,
    height.tif, albedo.png (+ .pgw), markers.csv, survey.json. 'compare --gt OUT/truth' reads
    it. A rerun with the same options renders only the frames not yet written.
    """
    from .core.executor import make_executor
    from .simulate.stage import simulate

    opts = ctx.opts("simulate")
    if not opts.output:
        raise errors.OptionsError("simulate needs -o/--output: the folder to write")
    with make_executor(ctx.opts("executor")) as executor:
        executor.require_paths(Path(opts.output).resolve().parent)
        result = simulate(opts.output, opts, executor=executor)
    ctx.emit(result.summary(), result.message())


@command(main, "report", "report")
@workspace_option
@click.option("--open", "open_page", is_flag=True, help="Open the page in the web browser.")
def report_cmd(ctx: Context, workspace: Path, open_page: bool) -> None:
    """Build WS/reports/report.html again from what is in the workspace now.

    run, reconstruct, dense and compare write it too. One file that works offline: verdict,
    enhancement, selection, view graph, the model, the weakest link, repairs, dense, cost.
    """
    from .page import report_page

    result = report_page(ctx.workspace(None, workspace), ctx.opts("report"))
    ctx.emit(result.summary(), f"wrote {result.path} ({', '.join(result.sections)}) in "
             f"{result.seconds:.1f} s")
    if open_page:
        import webbrowser

        webbrowser.open(result.path.resolve().as_uri())


if __name__ == "__main__":  # pragma: no cover
    main()
