"""Features for the reconstruction: cameras from the originals, SIFT on the variant's pixels.

``import_images`` reads every camera (size, EXIF focal length) from the ORIGINAL files. The
variant's gray image is then made in memory from the same original, exactly as COLMAP would see
the enhanced or colormapped file (a colormap is its tone curve on the enhanced gray, see
:func:`cmapsfm.colormaps.tone_curve`), so nothing is written to disk and nothing is lost to JPEG.
Keypoints are stored in original-image coordinates, as COLMAP does when it downscales.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from . import progress
from .colmap import pycolmap
from .colormaps import COLORMAPS, colmap_gray, tone_curve
from .enhance import enhance_image, pixel_signature
from .errors import InputError, OptionsError
from .executor import Executor, using
from .imageio import read_image
from .options import EnhanceOptions, ReconstructOptions
from .report import WorkerCost, own_peak_memory_mb
from .sift import resize_long_side

log = logging.getLogger(__name__)

VARIANTS_WITHOUT_COLORMAP = ("original", "enhanced")
#: The variant that takes each image's features from the candidate that links it best.
PER_IMAGE = "best-per-image"

_CAMERA_MODES = {"auto": "AUTO", "single": "SINGLE", "per-folder": "PER_FOLDER",
                 "per-image": "PER_IMAGE"}


def check_variant(variant: str, per_image: bool = False) -> str:
    """``original``, ``enhanced``, a colormap name (or, with ``per_image``, ``best-per-image``);
    anything else is an OptionsError."""
    if variant == PER_IMAGE and per_image:
        return variant
    if variant not in VARIANTS_WITHOUT_COLORMAP and variant not in COLORMAPS:
        raise OptionsError(f"unknown variant {variant!r}: use original, enhanced"
                           f"{', best-per-image' if per_image else ''} or a colormap name "
                           "(see 'cmapsfm colormap list')")
    return variant


def variant_gray(img: np.ndarray, variant: str,
                 enhance_opts: EnhanceOptions | None = None) -> np.ndarray:
    """The gray image COLMAP's extractor sees for ``variant`` of ``img``.

    Parameters
    ----------
    img : ndarray, shape (H, W), (H, W, 3) RGB or (H, W, 4) RGBA, dtype uint8 or uint16
    variant : ``original``, ``enhanced`` or a colormap name

    Returns
    -------
    ndarray, shape (H, W), dtype uint8
    """
    check_variant(variant)
    if variant == "original":
        return colmap_gray(img)
    gray = colmap_gray(enhance_image(img, enhance_opts))
    return gray if variant == "enhanced" else cv2.LUT(gray, tone_curve(variant))


@dataclass
class ExtractionResult:
    images: int
    extracted: int
    skipped: int
    keypoints: int
    seconds: float


def features_recipe(source: Path, variant: str, opts: ReconstructOptions,
                    enhance_opts: EnhanceOptions) -> dict:
    """What ``variant``'s features of the images in ``source`` depend on: a database made from
    another recipe is made again. The originals do not depend on the enhancement options."""
    recipe = {"variant": variant, "source": str(source),
              "max_image_size": opts.max_image_size, "max_features": opts.max_features,
              "first_octave": opts.first_octave, "camera_model": opts.camera_model,
              # "auto" groups cameras itself (camera_groups): older databases are redone
              "camera_mode": "auto-groups" if opts.camera_mode == "auto" else opts.camera_mode}
    if variant != "original":
        recipe["enhance"] = pixel_signature(enhance_opts)
    return recipe


def import_cameras(database: Path, source: Path, names: list[str],
                   opts: ReconstructOptions) -> None:
    """Add the images not yet in ``database`` with cameras read from the original files.

    ``camera_mode="auto"`` gives one camera to each group of images with the same size and the
    same EXIF make, model and focal length (:func:`camera_groups`), imported group by group.
    """
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = _check_camera_model(opts.camera_model)
    database.parent.mkdir(parents=True, exist_ok=True)
    with pycolmap.Database.open(str(database)) as db:  # creates an empty one
        known = {im.name for im in db.read_all_images()}
    missing = [n for n in names if n not in known]
    if opts.camera_mode == "auto":
        imports = [(pycolmap.CameraMode.SINGLE, group)
                   for group in camera_groups(source, missing).values()]
    else:
        imports = [(getattr(pycolmap.CameraMode, _CAMERA_MODES[opts.camera_mode]), missing)]
    for mode, group in imports:
        if group:
            pycolmap.import_images(database, source, mode, image_names=group, options=reader)
    with pycolmap.Database.open(str(database)) as db:
        found = {im.name for im in db.read_all_images()}
    absent = [n for n in names if n not in found]
    if absent:  # import_images only logs a warning for a file it cannot read
        raise InputError("COLMAP could not read this image", source / absent[0])


def camera_groups(source: Path, names: list[str]) -> dict[tuple, list[str]]:
    """Images that share a camera: same pixel size, EXIF make, model and focal length.

    COLMAP's own AUTO mode gives a camera to each image without EXIF, and video frames have
    none. Each frame then gets its own focal length, which a flat seabed cannot fix. Measured
    on 4 sample frames at 800 px: 3 images registered with 2 points under AUTO, 4 images with
    2,919 points with one shared camera. An image whose header cannot be read forms its own
    group (COLMAP reports it).
    """
    from PIL import Image

    groups: dict[tuple, list[str]] = {}
    for name in names:
        try:
            with Image.open(source / name) as im:
                exif = im.getexif()
                key = (im.size, exif.get(271), exif.get(272),
                       exif.get_ifd(0x8769).get(37386))  # Make, Model, ExifIFD FocalLength
        except Exception:
            key = ("unreadable", name)
        groups.setdefault(key, []).append(name)
    return groups


def _check_camera_model(name: str) -> str:
    models = [m for m in pycolmap.CameraModelId.__members__ if m != "INVALID"]
    if name not in models:
        raise OptionsError(f"unknown camera model {name!r} (one of {', '.join(models)})")
    return name


def extract_variant_features(database: Path, source: Path, variant: str,
                             opts: ReconstructOptions, enhance_opts: EnhanceOptions,
                             workers_cost: WorkerCost | None = None,
                             executor: Executor | None = None) -> ExtractionResult:
    """SIFT of ``variant``'s pixels for every image in ``database`` that has no keypoints yet.

    Images run on ``executor`` (default: a local pool of ``opts.jobs`` workers); the database
    is written by this process only. The workers' CPU time and peak memory are added to
    ``workers_cost``.
    """
    workers_cost = workers_cost if workers_cost is not None else WorkerCost()
    start = time.perf_counter()
    with pycolmap.Database.open(str(database)) as db:
        images = db.read_all_images()
        todo = [(im.image_id, im.name) for im in images if not db.exists_keypoints(im.image_id)]
    task = _ExtractTask(source, variant, enhance_opts, opts.max_image_size, opts.max_features,
                        opts.first_octave)
    total = 0
    with progress.bar(f"features ({variant})", len(todo)) as advance, \
            using(executor, opts.jobs) as pool, pycolmap.Database.open(str(database)) as db:
        for outcome in pool.map(task, todo):
            image_id, keypoints, descriptors, (cpu, peak) = outcome.get()
            workers_cost.add(0.0 if pool.in_process else cpu, peak)
            # Descriptors first: an image counts as done once its keypoints exist.
            db.write_descriptors(image_id, pycolmap.FeatureDescriptors(
                pycolmap.FeatureExtractorType.SIFT, descriptors))
            db.write_keypoints(image_id, keypoints)
            total += len(keypoints)
            advance(1)
    return ExtractionResult(images=len(images), extracted=len(todo),
                            skipped=len(images) - len(todo), keypoints=total,
                            seconds=time.perf_counter() - start)


def features_of(source: Path, name: str, variant: str, opts: ReconstructOptions,
                enhance_opts: EnhanceOptions) -> tuple[np.ndarray, np.ndarray]:
    """``variant``'s keypoints (N, 6) float32 and descriptors (N, 128) uint8 of one image, in
    original-image coordinates, as :func:`extract_variant_features` stores them."""
    task = _ExtractTask(source, variant, enhance_opts, opts.max_image_size, opts.max_features,
                        opts.first_octave)
    _, keypoints, descriptors, _ = task((0, name))
    return keypoints, descriptors


class _ExtractTask:
    """Per-image extraction: ``(image_id, name)`` in, ``(image_id, keypoints (N, 6) float32,
    descriptors (N, 128) uint8, (cpu s, peak MB))`` out. Picklable; the extractor is made
    once per worker thread."""

    def __init__(self, source: Path, variant: str, enhance_opts: EnhanceOptions,
                 max_image_size: int, max_features: int, first_octave: int) -> None:
        self.source = source
        self.variant = check_variant(variant)
        self.enhance_opts = enhance_opts
        self.max_image_size = max_image_size
        self.max_features = max_features
        self.first_octave = first_octave

    def _extractor(self):
        key = (self.max_features, self.first_octave)
        cache = _EXTRACTORS.__dict__
        if key not in cache:
            opts = pycolmap.FeatureExtractionOptions()
            opts.num_threads = 1
            opts.max_image_size = 1 << 20  # we resize, so keypoints can be rescaled as COLMAP does
            opts.sift.max_num_features = self.max_features
            opts.sift.first_octave = self.first_octave
            cache[key] = pycolmap.FeatureExtractor.create(opts)
        return cache[key]

    def __call__(self, item: tuple[int, str]):
        cpu_start = time.process_time()
        image_id, name = item
        path = self.source / name
        img = read_image(path)
        gray = variant_gray(img, self.variant, self.enhance_opts)
        h, w = gray.shape
        small = resize_long_side(gray, self.max_image_size)
        keypoints, descriptors = self._extractor().extract_from_uint8_array(
            np.ascontiguousarray(small))
        sx, sy = w / small.shape[1], h / small.shape[0]
        rows = []
        for k in keypoints:
            if small is not gray:
                k.rescale(sx, sy)
            rows.append((k.x, k.y, k.a11, k.a12, k.a21, k.a22))
        kp = np.array(rows, dtype=np.float32).reshape(-1, 6)
        desc = np.ascontiguousarray(np.asarray(descriptors.data),
                                    dtype=np.uint8).reshape(len(kp), 128)
        if len(kp) == 0:
            log.warning("no features in %s (%s)", path, self.variant)
        return image_id, kp, desc, (time.process_time() - cpu_start, own_peak_memory_mb())


#: pycolmap extractors by settings, one set per thread (they are not shared between threads).
_EXTRACTORS = threading.local()

