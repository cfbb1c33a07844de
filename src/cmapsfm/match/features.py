"""Features for the reconstruction: cameras from the originals, SIFT on the variant's pixels.

``import_images`` reads every camera (size, EXIF focal length) from the ORIGINAL files. The
variant's gray image is then made in memory from the same original, exactly as COLMAP would see
the enhanced or colormapped file (:class:`cmapsfm.image.extract.VariantFeatures`), so nothing is
written to disk and nothing is lost to JPEG. Keypoints are stored in original-image
coordinates, as COLMAP does when it downscales.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core import progress
from ..core.colmap import pycolmap
from ..core.cost import WorkerCost
from ..core.errors import InputError, OptionsError
from ..core.executor import Executor, using
from ..core.options import EnhanceOptions, FeatureOptions, ReconstructOptions
from ..image.enhance import pixel_signature
from ..image.extract import VariantFeatures
from ..image.variants import check_variant

log = logging.getLogger(__name__)

_CAMERA_MODES = {"auto": "AUTO", "single": "SINGLE", "per-folder": "PER_FOLDER",
                 "per-image": "PER_IMAGE"}


@dataclass
class ExtractionResult:
    images: int
    extracted: int
    skipped: int
    keypoints: int
    seconds: float
    #: The peak threshold each extracted image's features were found with.
    peak_thresholds: dict[str, float] = field(default_factory=dict)


def features_recipe(source: Path, variant: str, opts: ReconstructOptions,
                    enhance_opts: EnhanceOptions, density: FeatureOptions | None = None) -> dict:
    """What ``variant``'s features of the images in ``source`` depend on: a database made from
    another recipe is made again. The originals do not depend on the enhancement options."""
    recipe = {"variant": variant, "source": str(source),
              "max_image_size": opts.max_image_size, "max_features": opts.max_features,
              "first_octave": opts.first_octave, "camera_model": opts.camera_model,
              "camera_mode": opts.camera_mode,
              "density": dataclasses.asdict(density or FeatureOptions())}
    if variant != "original":
        recipe["enhance"] = pixel_signature(enhance_opts)
    return recipe


def extraction_task(source: Path, opts: ReconstructOptions, enhance_opts: EnhanceOptions,
                    density: FeatureOptions | None = None) -> VariantFeatures:
    """The per-image SIFT task at the reconstruction's size, settings and density."""
    return VariantFeatures(source, enhance_opts, opts.max_image_size, opts.max_features,
                           opts.first_octave, density or FeatureOptions())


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
    none. Each frame then gets its own focal length, which a flat seabed cannot fix. An image
    whose header cannot be read forms its own group (COLMAP reports it).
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
                             executor: Executor | None = None,
                             density: FeatureOptions | None = None) -> ExtractionResult:
    """SIFT of ``variant``'s pixels for every image in ``database`` that has no keypoints yet.

    Images run on ``executor`` (default: a local pool, one worker per core); the database is
    written by this process only. The workers' CPU time and peak memory are added to
    ``workers_cost``.
    """
    check_variant(variant)
    workers_cost = workers_cost if workers_cost is not None else WorkerCost()
    start = time.perf_counter()
    with pycolmap.Database.open(str(database)) as db:
        images = db.read_all_images()
        todo = [(im.image_id, im.name) for im in images if not db.exists_keypoints(im.image_id)]
    if len(todo) < len(images):  # a rerun: say what is kept, so a resume can be checked
        log.info("features: %d of %d images extracted before, %d to extract",
                 len(images) - len(todo), len(images), len(todo))
    task = extraction_task(source, opts, enhance_opts, density)
    total = 0
    thresholds: dict[str, float] = {}
    with progress.bar(f"features ({variant})", len(todo)) as advance, \
            using(executor) as pool, pycolmap.Database.open(str(database)) as db:
        for outcome in pool.map(task, [(name, variant) for _, name in todo]):
            extracted = outcome.get()
            image_id = todo[outcome.index][0]
            workers_cost.add(0.0 if pool.in_process else extracted.cpu_seconds,
                             extracted.peak_memory_mb)
            features = extracted.features
            thresholds[todo[outcome.index][1]] = extracted.peak_threshold
            # Descriptors first: an image counts as done once its keypoints exist.
            db.write_descriptors(image_id, pycolmap.FeatureDescriptors(
                pycolmap.FeatureExtractorType.SIFT, features.descriptors))
            db.write_keypoints(image_id, features.keypoints)
            total += len(features)
            advance(1)
    return ExtractionResult(images=len(images), extracted=len(todo),
                            skipped=len(images) - len(todo), keypoints=total,
                            seconds=time.perf_counter() - start, peak_thresholds=thresholds)


def features_of(source: Path, name: str, variant: str, opts: ReconstructOptions,
                enhance_opts: EnhanceOptions, density: FeatureOptions | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """``variant``'s keypoints (N, 6) float32 and descriptors (N, 128) uint8 of one image, in
    original-image coordinates, as :func:`extract_variant_features` stores them."""
    features = extraction_task(source, opts, enhance_opts, density)((name, variant)).features
    return features.keypoints, features.descriptors
