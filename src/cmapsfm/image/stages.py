"""The image stages: ``enhance`` and ``colormap apply`` over the input folder, and the
``colormap preview`` contact sheet of one image."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..core import progress
from ..core.errors import OptionsError, WorkspaceError
from ..core.executor import Executor, using
from ..core.options import ColormapOptions, EnhanceOptions, PreviewOptions
from ..core.workspace import Workspace, write_guard
from .batch import BatchResult, run_batch
from .colormaps import COLORMAPS, check_name, colmap_gray, colormap_image
from .enhance import enhance_image, pixel_signature
from .imageio import read_comment, read_exif, read_image, write_image
from .sift import SiftExtractor, resize_long_side
from .tiles import as_rgb8, label


@progress.logged("enhance")
def enhance(ws: Workspace, opts: EnhanceOptions | None = None, *, on_error: str = "fail",
            executor: Executor | None = None) -> BatchResult:
    """The ``enhance`` stage: every image of ``ws.source`` into ``ws.enhanced_dir``.

    Same names and formats as the originals, EXIF copied. A rerun skips images whose source
    and pixel options are unchanged.

    Parameters
    ----------
    ws : Workspace
    opts : EnhanceOptions, optional
        Stretch and CLAHE settings (the paper's defaults when ``None``).
    on_error : {"fail", "skip"}
        Stop at an image that does not decode, or leave it out and count it.
    executor : Executor, optional
        Shared pool; a local one of one worker per core by default.

    Returns
    -------
    BatchResult
        Written, skipped and failed counts; ``output_dir`` is where they went.

    Raises
    ------
    InputError
        An image that does not decode, with ``on_error="fail"``.
    """
    opts = opts or EnhanceOptions()
    ws.save_options("enhance", opts)
    return run_batch(ws, stage="enhance", task=_EnhanceTask(opts), output_dir=ws.enhanced_dir,
                     output_path=ws.enhanced_path, executor=executor, on_error=on_error)


class _EnhanceTask:
    """Picklable per-image work of :func:`enhance`."""

    def __init__(self, opts: EnhanceOptions) -> None:
        self.opts = opts
        # Only options that change pixels: a change of them redoes every image.
        self.signature = pixel_signature(opts)

    def __call__(self, name: str, src: Path, dst: Path) -> None:
        img = read_image(src)
        write_image(dst, enhance_image(img, self.opts), jpeg_quality=self.opts.jpeg_quality,
                    exif=read_exif(src))


@progress.logged("colormap apply")
def apply_colormaps(ws: Workspace, opts: ColormapOptions | None = None, *,
                    enhance_opts: EnhanceOptions | None = None, on_error: str = "fail",
                    executor: Executor | None = None) -> dict[str, BatchResult]:
    """The ``colormap apply`` stage: ``C(gray(image))`` of every image into
    ``ws.colormapped_dir(name)`` for each map of ``opts.maps``.

    With ``opts.source == "enhanced"`` the enhanced images are brought up to date first
    (finished ones are skipped). Outputs keep the names, formats and EXIF of the originals.

    Parameters
    ----------
    ws : Workspace
    opts : ColormapOptions, optional
        The maps (``all``: the 22) and the source (``original`` or ``enhanced``).
    enhance_opts : EnhanceOptions, optional
        For ``source="enhanced"``.
    on_error, executor
        As for :func:`enhance`.

    Returns
    -------
    dict of str to BatchResult
        One per map.
    """
    opts = opts or ColormapOptions()
    names = [n.strip() for n in opts.maps.split(",") if n.strip()]
    chosen = list(COLORMAPS) if names == ["all"] else [check_name(n) for n in names]
    if not chosen:
        raise OptionsError("name at least one colormap (or 'all')")
    enhance_opts = enhance_opts or EnhanceOptions()
    ws.save_options("colormap", opts)
    results = {}
    with using(executor) as pool:
        if opts.source == "enhanced":
            enhance(ws, enhance_opts, on_error=on_error, executor=pool)
            pixels_from, upstream = ws.enhanced_dir, pixel_signature(enhance_opts)
        else:
            pixels_from, upstream = ws.source, "original"
        for name in chosen:
            task = _ColormapTask(name, pixels_from, opts.jpeg_quality, upstream)
            results[name] = run_batch(
                ws, stage=f"colormap-{name}", task=task, output_dir=ws.colormapped_dir(name),
                output_path=lambda n, name=name: ws.colormapped_path(name, n), executor=pool,
                on_error=on_error, progress_label=f"colormap {name}")
    return results


class _ColormapTask:
    """Picklable per-image work: pixels from ``pixels_from``, EXIF from the original."""

    def __init__(self, name: str, pixels_from: Path, jpeg_quality: int, upstream: str) -> None:
        self.name = name
        self.pixels_from = pixels_from
        self.jpeg_quality = jpeg_quality
        self.signature = f"colormap:{name},{jpeg_quality},{upstream}"

    def __call__(self, name: str, src: Path, dst: Path) -> None:
        img = read_image(self.pixels_from / name)
        write_image(dst, colormap_image(img, self.name), jpeg_quality=self.jpeg_quality,
                    exif=read_exif(src), full_chroma=True)


@dataclass
class PreviewResult:
    output: Path
    keypoints: dict[str, int]
    seconds: float

    def summary(self) -> dict:
        return {"output": str(self.output), "keypoints": self.keypoints,
                "seconds": round(self.seconds, 3)}


def preview(image: Path, opts: PreviewOptions, *,
            enhance_opts: EnhanceOptions | None = None) -> PreviewResult:
    """``colormap preview``: :func:`preview_sheet` of ``image`` written to ``opts.output``.

    Parameters
    ----------
    image : Path
        One image; never written (the write guard refuses its folder for ``opts.output``).
    opts : PreviewOptions
        The sheet's output path, maps, size and whether to overwrite a file it did not write.
    enhance_opts : EnhanceOptions, optional

    Returns
    -------
    PreviewResult
        Where the sheet went, and each tile's keypoint count.
    """
    if not opts.output:
        raise OptionsError("colormap preview needs -o/--output FILE")
    output = write_guard(Path(opts.output), Path(image).parent)
    if output.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise OptionsError("the contact sheet is written as .png or .jpg", output)
    if output.is_dir():
        raise WorkspaceError("the output is a folder; name a .png or .jpg file", output)
    if output.exists() and read_comment(output) != SHEET_COMMENT and not opts.force:
        raise WorkspaceError("refusing to overwrite a file cmapsfm did not write; choose "
                             "another -o or pass --force", output)
    start = time.perf_counter()
    sheet, counts = preview_sheet(read_image(image), tile_size=opts.tile_size,
                                  max_size=opts.max_size, enhance_opts=enhance_opts,
                                  count_keypoints=opts.count_keypoints)
    try:
        write_image(output, sheet, comment=SHEET_COMMENT)
    except OSError as err:
        raise WorkspaceError(f"cannot write the contact sheet: {err.strerror}", output) from None
    return PreviewResult(output=output, keypoints=counts, seconds=time.perf_counter() - start)


#: Written into every contact sheet, so a later preview may overwrite it without --force.
SHEET_COMMENT = "cmapsfm colormap preview"


def preview_sheet(img: np.ndarray, *, tile_size: int = 320, max_size: int = 1024,
                  enhance_opts: EnhanceOptions | None = None, count_keypoints: bool = True
                  ) -> tuple[np.ndarray, dict[str, int]]:
    """A contact sheet of all 22 maps on ``img``, each tile labelled with map and keypoints.

    The image is enhanced first (as the method does). Tiles "original" and "enhanced" lead the
    sheet for comparison. Keypoints are counted with pycolmap's SIFT on the tile's gray image at
    ``max_size`` (the tournament's default size).

    Parameters
    ----------
    img : ndarray, shape (H, W), (H, W, 3) RGB or (H, W, 4) RGBA, dtype uint8 or uint16

    Returns
    -------
    sheet : ndarray, shape (rows * h, 6 * tile_size, 3), dtype uint8, RGB
    counts : dict of name -> keypoint count (empty when ``count_keypoints`` is false)
    """
    if tile_size < 64:
        raise ValueError(f"tile_size must be >= 64, got {tile_size}")
    small = resize_long_side(img, max_size)
    enhanced_gray = colmap_gray(enhance_image(small, enhance_opts))
    tiles: list[tuple[str, np.ndarray, np.ndarray]] = [
        ("original", as_rgb8(small), colmap_gray(small)),
        ("enhanced", as_rgb8(enhance_image(small, enhance_opts)), enhanced_gray),
    ]
    for name in COLORMAPS:
        rgb = colormap_image(enhanced_gray, name)
        tiles.append((name, rgb, colmap_gray(rgb)))
    counts: dict[str, int] = {}
    if count_keypoints:
        extractor = SiftExtractor(first_octave=0)
        counts = {name: len(extractor.extract(gray)) for name, _, gray in tiles}
    h, w = small.shape[:2]
    tile_h = max(1, round(tile_size * h / w))
    cols = 6
    rows = -(-len(tiles) // cols)
    sheet = np.full((rows * tile_h, cols * tile_size, 3), 255, np.uint8)
    for i, (name, rgb, _) in enumerate(tiles):
        r, c = divmod(i, cols)
        tile = cv2.resize(rgb, (tile_size, tile_h), interpolation=cv2.INTER_AREA)
        text = f"{name}  {counts[name]} kp" if counts else name
        label(tile, text)
        sheet[r * tile_h:(r + 1) * tile_h, c * tile_size:(c + 1) * tile_size] = tile
    return sheet, counts
