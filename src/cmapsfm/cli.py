"""The ``cmapsfm`` command line: a thin layer over the stage functions.

Each command resolves its options (defaults < config file < environment < flags), opens the
workspace, calls one stage function and prints a summary on stderr (``--json``: one object on
stdout). Errors become one line on stderr and the exit code of their type (see errors.py).
"""

from __future__ import annotations

import functools
import json
import logging
import sys
import time
import traceback
import typing
from pathlib import Path
from typing import Any, Callable

import click

from . import __version__, errors, options, progress
from .errors import CmapsfmError

log = logging.getLogger("cmapsfm")


# -- shared plumbing -----------------------------------------------------------------------------
class Context:
    """What every command gets: config table, output mode, verbosity."""

    def __init__(self, config: Path | None, as_json: bool, verbose: bool, quiet: bool) -> None:
        self.config = options.load_config(config)
        self.as_json = as_json
        self.verbose = verbose
        self.quiet = quiet
        self.executor_flags: dict[str, Any] = {}

    def resolve(self, stage: str, **flags: Any) -> Any:
        return options.resolve(stage, self.config, flags)

    def workspace(self, images: Path | None, workspace: Path):
        from .workspace import Workspace

        return Workspace.create(workspace, images) if images is not None \
            else Workspace.open(workspace)

    def executor(self, ws, jobs: int):
        """The executor the flags, config and environment name, checked against ``ws``'s
        paths; a context manager that frees its workers."""
        from .executor import make_executor

        opts = options.resolve("executor", self.config, self.executor_flags)
        ws.save_options("executor", opts)
        if opts.kind == "dask" and not self.verbose:
            logging.getLogger("distributed").setLevel(logging.ERROR)
        executor = make_executor(opts, jobs)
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


def _setup_logging(verbose: bool, quiet: bool) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("cmapsfm: %(message)s"))
    root = logging.getLogger("cmapsfm")
    root.handlers[:] = [handler]
    root.setLevel(logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO)
    root.propagate = False


def command(group: click.Group, name: str, *, parallel: bool = False, **kwargs: Any) -> Callable:
    """A subcommand with the common flags and the error-to-exit-code mapping.

    ``parallel`` adds ``--executor`` and ``--scheduler`` (see :meth:`Context.executor`).
    """

    def decorate(fn: Callable) -> Callable:
        if parallel:
            fn = flag(options.ExecutorOptions, "scheduler")(fn)
            fn = flag(options.ExecutorOptions, "kind", "--executor")(fn)

        @group.command(name, **kwargs)
        @click.option("-c", "--config", type=click.Path(path_type=Path, dir_okay=False),
                      help="Config file (TOML or YAML): one table per stage.")
        @click.option("--json", "as_json", is_flag=True,
                      help="Print one JSON object with the results on stdout.")
        @click.option("-v", "--verbose", is_flag=True,
                      help="More detail; COLMAP's log and tracebacks on stderr.")
        @click.option("-q", "--quiet", is_flag=True, help="Only warnings and errors.")
        @functools.wraps(fn)
        def wrapper(config, as_json, verbose, quiet, **kw):
            _setup_logging(verbose, quiet)
            progress.set_enabled(not quiet and not as_json)
            try:
                ctx = Context(config, as_json, verbose, quiet)
                if parallel:
                    ctx.executor_flags = {"kind": kw.pop("kind"),
                                          "scheduler": kw.pop("scheduler")}
                return fn(ctx, **kw)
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
            except Exception as err:  # a bug: say so, show the traceback only with -v
                if verbose:
                    traceback.print_exc()
                click.echo(f"cmapsfm: internal error: {type(err).__name__}: {err} "
                           "(rerun with -v for the traceback)", err=True)
                sys.exit(errors.INTERNAL)

        return wrapper

    return decorate


def flag(cls: type, key: str, *decls: str) -> Callable:
    """A click option for ``cls.key``: help text and choices come from the options dataclass."""
    hint = typing.get_type_hints(cls)[key]
    if hint is bool:
        name = key.replace("_", "-")
        return click.option(f"--{name}/--no-{name}", key, default=None,
                            help=options.help_of(cls, key))
    if typing.get_origin(hint) is typing.Literal:
        kind: Any = click.Choice(typing.get_args(hint))
    else:
        kind = {int: int, float: float, str: str}.get(hint, str)
    return click.option(*(decls or ("--" + key.replace("_", "-"),)), key, type=kind,
                        default=None, help=options.help_of(cls, key))


def workspace_args(fn: Callable) -> Callable:
    fn = click.option("-w", "--workspace", required=True,
                      type=click.Path(path_type=Path),
                      help="Output folder (made if missing).")(fn)
    return click.argument("images", required=False,
                          type=click.Path(path_type=Path))(fn)


def _enhance_flags(fn: Callable) -> Callable:
    for key in reversed(("stretch", "low_percentile", "high_percentile", "clahe_clip_limit",
                         "clahe_tiles", "clahe_space", "jpeg_quality")):
        fn = flag(options.EnhanceOptions, key)(fn)
    return fn


def _batch_flags(cls: type) -> Callable:
    def decorate(fn: Callable) -> Callable:
        fn = flag(cls, "on_error")(fn)
        return flag(cls, "jobs", "-j", "--jobs")(fn)
    return decorate


def _batch_message(verb: str, result) -> str:
    text = (f"{verb} {result.images} images: {result.written} written, {result.skipped} "
            f"already done, {result.failed} failed, in {result.seconds:.1f} s -> "
            f"{result.output_dir}")
    return text


def _exit_if_failed(failed: int) -> None:
    """``--on-error skip`` goes on past bad images, but a script must still learn of them."""
    if failed:
        sys.exit(errors.BAD_INPUT)


# -- commands ------------------------------------------------------------------------------------
@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="cmapsfm")
def main() -> None:
    """Structure-from-Motion for hard imagery (underwater, murky, low contrast).

    Features are found on enhanced or colormapped images; the model is built from the originals.
    Inputs are never modified. Exit codes: 0 ok, 1 internal error, 2 usage/options, 3 bad input
    image or folder, 4 workspace problem, 5 too few matches, 6 Dask cluster problem,
    130 interrupted.
    """


@command(main, "enhance", parallel=True)
@workspace_args
@_enhance_flags
@_batch_flags(options.EnhanceOptions)
def enhance_cmd(ctx: Context, images: Path | None, workspace: Path, **flags: Any) -> None:
    """Enhance every image: per-channel RGB stretch, then CLAHE (4x4 tiles, clip 2).

    Writes WS/enhanced/<name> in the input's format, EXIF copied. A rerun skips finished images.
    """
    from .enhance import enhance

    opts = ctx.resolve("enhance", **flags)
    ws = ctx.workspace(images, workspace)
    with ctx.executor(ws, opts.jobs) as executor:
        result = enhance(ws, opts, executor)
    ctx.emit(result.summary(), _batch_message("enhanced", result))
    _exit_if_failed(result.failed)


@main.group("colormap")
def colormap_group() -> None:
    """The 22 OpenCV colormaps: list them, apply one, preview all on one image."""


@command(colormap_group, "list")
def colormap_list(ctx: Context) -> None:
    """List the colormaps and their gray tone curves.

    'folds (N)': the curve turns back by N gray levels, creating extra edges for SIFT.
    """
    from .colormaps import describe

    rows = describe()
    if ctx.as_json:
        click.echo(json.dumps(rows))
        return
    click.echo(f"{'name':<17} {'tone curve':<16} gray range")
    for row in rows:
        shape = f"folds ({row['fold_depth']})" if row["folds"] else "monotonic"
        click.echo(f"{row['name']:<17} {shape:<16} {row['gray_min']:>3}..{row['gray_max']}")


@command(colormap_group, "apply", parallel=True)
@click.argument("names", nargs=-1, required=True)
@click.option("-w", "--workspace", required=True, type=click.Path(path_type=Path),
              help="Workspace (made by 'cmapsfm enhance IMAGES -w WS', or pass --images).")
@click.option("--images", type=click.Path(path_type=Path),
              help="Input images folder, when the workspace is new.")
@flag(options.ColormapOptions, "source")
@flag(options.ColormapOptions, "jpeg_quality")
@_batch_flags(options.ColormapOptions)
def colormap_apply(ctx: Context, names: tuple[str, ...], workspace: Path, images: Path | None,
                   **flags: Any) -> None:
    """Write colormapped copies under WS/colormapped/NAME/ (NAME may be 'all')."""
    from .colormap_stage import apply_colormap_stage
    from .colormaps import COLORMAPS, check_name

    chosen = list(COLORMAPS) if names == ("all",) else [check_name(n) for n in names]
    opts = ctx.resolve("colormap", **flags)
    enhance_opts = ctx.resolve("enhance", jobs=opts.jobs, on_error=opts.on_error)
    ws = ctx.workspace(images, workspace)
    summaries = {}
    with ctx.executor(ws, opts.jobs) as executor:
        for name in chosen:
            result = apply_colormap_stage(ws, name, opts, enhance_opts, executor)
            summaries[name] = result.summary()
            if not ctx.as_json and not ctx.quiet:
                click.echo(_batch_message(f"colormap {name}:", result), err=True)
    if ctx.as_json:
        click.echo(json.dumps(summaries[chosen[0]] if len(chosen) == 1 else summaries))
    _exit_if_failed(max(s["failed"] for s in summaries.values()))


@command(colormap_group, "preview")
@click.argument("image", type=click.Path(path_type=Path, dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path, dir_okay=False),
              help="Contact sheet to write (.png or .jpg).")
@click.option("--tile-size", default=320, show_default=True, type=click.IntRange(64, 2000),
              help="Tile width in pixels.")
@click.option("--max-size", default=1024, show_default=True, type=click.IntRange(64, 100000),
              help="Long side the keypoints are counted at.")
@click.option("--no-count", is_flag=True, help="Skip the SIFT keypoint counts (faster).")
def colormap_preview(ctx: Context, image: Path, output: Path, tile_size: int, max_size: int,
                     no_count: bool) -> None:
    """Draw all 22 maps on one (enhanced) image, each tile with its SIFT keypoint count."""
    from .colormap_stage import preview_sheet
    from .imageio import read_image, write_image

    start = time.perf_counter()
    if output.resolve().parent == image.resolve().parent and output.exists():
        raise errors.OptionsError("refusing to overwrite a file in the input's folder", output)
    sheet, counts = preview_sheet(read_image(image), tile_size=tile_size, max_size=max_size,
                                  enhance_opts=ctx.resolve("enhance"),
                                  count_keypoints=not no_count)
    write_image(output, sheet)
    summary = {"output": str(output), "keypoints": counts,
               "seconds": round(time.perf_counter() - start, 3)}
    best = max(counts, key=counts.get) if counts else None
    ctx.emit(summary, f"wrote {output}" + (f"; most keypoints: {best} ({counts[best]})"
                                           if best else ""))


@command(main, "select-colormap", parallel=True)
@workspace_args
@flag(options.SelectOptions, "seed")
@flag(options.SelectOptions, "drop")
@flag(options.SelectOptions, "keep")
@flag(options.SelectOptions, "repeats")
@flag(options.SelectOptions, "max_size")
@flag(options.SelectOptions, "score")
@flag(options.SelectOptions, "pairs")
@flag(options.SelectOptions, "candidates")
@flag(options.SelectOptions, "order")
@flag(options.SelectOptions, "max_features")
@flag(options.SelectOptions, "first_octave")
@flag(options.SelectOptions, "jobs", "-j", "--jobs")
def select_cmd(ctx: Context, images: Path | None, workspace: Path, **flags: Any) -> None:
    """Pick the colormap (or none) that gives the most reliable matches: a tournament.

    Each round scores every remaining candidate on a random image and its successor and drops
    the worst running total. Writes WS/selection/ (rounds.txt, rounds.json, ranking.json,
    tournament.png); 'reconstruct' takes the winner.
    """
    from .selection import select_colormap

    opts = ctx.resolve("select", **flags)
    ws = ctx.workspace(images, workspace)
    with ctx.executor(ws, opts.jobs) as executor:
        result = select_colormap(ws, opts, ctx.resolve("enhance"), executor)
    top = ", ".join(f"{r['name']} ({r['score']})" for r in result.ranking[:5])
    ctx.emit(result.summary(),
             f"winner: {result.winner}\n{result.verdict}\nranking: {top}, ...\n"
             f"{result.summary()['rounds']} rounds in {result.seconds:.1f} s -> "
             f"{result.ranking_path.parent}")


_RECONSTRUCT_FLAGS = ("variant", "per_image_candidates", "matcher", "sequential_overlap",
                      "loop_detection", "spatial_max_distance", "vocab_tree", "max_num_matches",
                      "mapper",
                      "camera_model", "camera_mode", "max_image_size", "max_features",
                      "first_octave", "min_model_size", "repair", "repair_window", "seed")


def _reconstruct_flags(fn: Callable) -> Callable:
    for key in reversed(_RECONSTRUCT_FLAGS):
        fn = flag(options.ReconstructOptions, key)(fn)
    return flag(options.ReconstructOptions, "jobs", "-j", "--jobs")(fn)


def _reconstruct_message(result) -> str:
    r = result.report
    lines = [f"warning: {w}" for w in r["warnings"]]
    for a in r.get("repair", []):
        lines.append(f"repair {a['method']}: {a['why']}")
    lines += [f"split: {d}" for d in r.get("diagnosis", [])]
    lines.append(
        f"features from '{result.variant}': {r['registered_images']}/{r['images']} images "
        f"registered, {r['points3D']} points, {len(r['models'])} model(s), "
        f"{r['inlier_matches']} inlier matches, track length {r['mean_track_length']:.2f}, "
        f"reprojection error {r['mean_reprojection_error']:.3f} px, {r['seconds']:.1f} s")
    lines.append(f"model: {result.model_dir}  report: {result.report_path}")
    return "\n".join(lines)


@command(main, "reconstruct", parallel=True)
@workspace_args
@_reconstruct_flags
@click.option("--dense/--no-dense", "with_dense", default=False,
              help="Also run 'dense' (options from the config file's [dense] table).")
def reconstruct_cmd(ctx: Context, images: Path | None, workspace: Path, with_dense: bool,
                    **flags: Any) -> None:
    """Sparse SfM: features from the chosen variant, cameras and colours from the originals.

    Writes WS/database.db, WS/sparse/<k>/ (largest model first: binary, text/, points3D.ply) and
    WS/reports/report.json + report.md. COLMAP's log goes to WS/logs/colmap.log unless -v.
    """
    from .reconstruct import reconstruct

    opts = ctx.resolve("reconstruct", **flags)
    ws = ctx.workspace(images, workspace)
    with ctx.executor(ws, opts.jobs) as executor:
        result = reconstruct(ws, opts, ctx.resolve("enhance"),
                             ctx.resolve("select", jobs=opts.jobs), verbose=ctx.verbose,
                             executor=executor)
        ctx.emit(*_with_dense(ctx, ws, result, with_dense, opts.jobs, executor))


def _with_dense(ctx: Context, ws, result, with_dense: bool, jobs: int,
                executor) -> tuple[dict, str]:
    summary, message = result.summary(), _reconstruct_message(result)
    if with_dense:
        from .dense import dense

        dense_result = dense(ws, ctx.resolve("dense", jobs=jobs), verbose=ctx.verbose,
                             executor=executor)
        summary["dense_points"] = dense_result.dense_points
        message += (f"\ndense: {dense_result.dense_points} points -> "
                    f"{dense_result.fused_path}")
    return summary, message


@command(main, "run", parallel=True)
@click.argument("images", type=click.Path(path_type=Path))
@click.option("-w", "--workspace", required=True, type=click.Path(path_type=Path),
              help="Output folder (made if missing).")
@_reconstruct_flags
@click.option("--dense/--no-dense", "with_dense", default=False,
              help="Finish with 'dense' (options from the config file's [dense] table).")
def run_cmd(ctx: Context, images: Path, workspace: Path, with_dense: bool, **flags: Any) -> None:
    """The whole pipeline: enhance, select-colormap, reconstruct (and dense). A rerun resumes.

    Options of each stage come from the config file's tables ([enhance], [select],
    [reconstruct], [dense]); the flags here are reconstruct's.
    """
    from .enhance import enhance
    from .reconstruct import reconstruct
    from .selection import select_colormap

    opts = ctx.resolve("reconstruct", **flags)
    enhance_opts = ctx.resolve("enhance", jobs=opts.jobs)
    select_opts = ctx.resolve("select", jobs=opts.jobs)
    ws = ctx.workspace(images, workspace)
    with ctx.executor(ws, opts.jobs) as executor:
        enhanced = enhance(ws, enhance_opts, executor)
        log.info("%s", _batch_message("enhanced", enhanced))
        if opts.variant == "auto":
            selection = select_colormap(ws, select_opts, enhance_opts, executor)
            log.info("selected: %s. %s", selection.winner, selection.verdict)
        result = reconstruct(ws, opts, enhance_opts, select_opts, verbose=ctx.verbose,
                             executor=executor)
        summary, message = _with_dense(ctx, ws, result, with_dense, opts.jobs, executor)
    ctx.emit({**summary, "variant": result.variant}, message)


@command(main, "dense", parallel=True)
@click.option("-w", "--workspace", required=True, type=click.Path(path_type=Path),
              help="Workspace with a sparse model (from 'cmapsfm reconstruct').")
@flag(options.DenseOptions, "quality")
@flag(options.DenseOptions, "max_image_size")
@flag(options.DenseOptions, "num_sources")
@flag(options.DenseOptions, "num_planes")
@flag(options.DenseOptions, "patchmatch_iterations")
@flag(options.DenseOptions, "window")
@flag(options.DenseOptions, "min_score")
@flag(options.DenseOptions, "min_num_pixels")
@flag(options.DenseOptions, "max_reproj_error")
@flag(options.DenseOptions, "max_depth_error")
@flag(options.DenseOptions, "max_normal_error")
@flag(options.DenseOptions, "fusion_threads")
@flag(options.DenseOptions, "mesh")
@flag(options.DenseOptions, "mesh_depth")
@flag(options.DenseOptions, "mesh_trim")
@flag(options.DenseOptions, "jobs", "-j", "--jobs")
def dense_cmd(ctx: Context, workspace: Path, **flags: Any) -> None:
    """Dense point cloud on the CPU from the sparse model and the ORIGINAL images.

    Writes WS/dense/ (undistorted images, stereo/depth_maps, normal_maps, fused.ply and, with
    --mesh, mesh.ply). A rerun skips finished depth maps.
    """
    from .dense import dense

    opts = ctx.resolve("dense", **flags)
    ws = ctx.workspace(None, workspace)
    with ctx.executor(ws, opts.jobs) as executor:
        result = dense(ws, opts, verbose=ctx.verbose, executor=executor)
    text = (f"{result.dense_points} dense points from {result.depth_maps} depth maps "
            f"({result.depth_maps_skipped} already done) in {result.seconds:.1f} s -> "
            f"{result.fused_path}")
    if result.mesh_path is not None:
        text += f"\nmesh: {result.mesh_vertices} vertices -> {result.mesh_path}"
    ctx.emit(result.summary(), text)


@command(main, "compare", parallel=True)
@workspace_args
@click.option("--variants", default="original,enhanced,top3", show_default=True,
              help="Comma-separated: original, enhanced, colormap names, topN (the selection's "
                   "best N colormaps).")
@click.option("--gt", type=click.Path(path_type=Path, exists=True),
              help="Ground-truth cameras: a COLMAP model folder, a folder of Strecha .camera "
                   "files, or a Middlebury *_par.txt.")
@_reconstruct_flags
def compare_cmd(ctx: Context, images: Path | None, workspace: Path, variants: str,
                gt: Path | None, **flags: Any) -> None:
    """Reconstruct each variant with the same options; one table row each (Markdown, CSV).

    Writes WS/compare/<variant>/ and WS/reports/compare.md, compare.csv, compare.json.
    """
    from .compare import compare, expand_variants

    opts = ctx.resolve("reconstruct", **flags)
    enhance_opts = ctx.resolve("enhance")
    ws = ctx.workspace(images, workspace)
    with ctx.executor(ws, opts.jobs) as executor:
        select_opts = ctx.resolve("select", jobs=opts.jobs)
        chosen = expand_variants(ws, variants, select_opts, enhance_opts, executor)
        result = compare(ws, chosen, opts, enhance_opts, gt, verbose=ctx.verbose,
                         executor=executor, select_opts=select_opts)
    ctx.emit(result.summary(), f"{result.verdict}\n\n" + result.markdown_path.read_text()
             .split("\n\n", 1)[1] + f"-> {result.markdown_path}, {result.csv_path}")


if __name__ == "__main__":  # pragma: no cover
    main()
