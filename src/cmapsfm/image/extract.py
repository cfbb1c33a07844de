"""SIFT of one image's variant: the picklable task the executor's workers run for the
reconstruction's features and for the tournament's."""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.cost import own_peak_memory_mb
from ..core.errors import InputError
from ..core.options import EnhanceOptions, FeatureOptions
from .colormaps import colmap_gray
from .enhance import enhance_image, pixel_signature
from .imageio import read_image
from .sift import Features, extract_dense_enough, resize_long_side
from .variants import check_variant, variant_gray, variant_gray_from_grays

log = logging.getLogger(__name__)

#: Prepared images a worker keeps for ``downscale_first``: a round needs two, the hard-pair pass
#: a few in sequence.
WORKER_IMAGES = 8
_WORKER = threading.local()


@dataclass(frozen=True)
class Extracted:
    """What :class:`VariantFeatures` gives for one image."""

    features: Features
    size: tuple[int, int]  # (width, height) of the image the keypoints' coordinates refer to
    peak_threshold: float  # the one the features were found with (see FeatureOptions)
    prepare_seconds: float
    extract_seconds: float
    cpu_seconds: float
    peak_memory_mb: float


@dataclass(frozen=True)
class VariantFeatures:
    """``(image name, variant)`` in, :class:`Extracted` out.

    By default the variant is made from the full-size original, exactly as COLMAP would see the
    enhanced or colormapped file, downscaled to ``max_size`` for SIFT, and the keypoints are
    mapped back to original-image coordinates (what the reconstruction stores, as COLMAP does
    when it downscales). With ``downscale_first`` (the tournament: many candidates, a few images)
    the image is decoded downscaled (JPEG at a reduced DCT scale) and enhanced at ``max_size``,
    keypoints stay at that size, and each worker keeps its last prepared images.
    """

    source: Path
    enhance_opts: EnhanceOptions
    max_size: int
    max_features: int
    first_octave: int
    density: FeatureOptions = FeatureOptions()
    downscale_first: bool = False

    def __call__(self, item: tuple[str, str]) -> Extracted:
        cpu = time.process_time()
        name, variant = item
        t0 = time.perf_counter()
        scale = None
        if self.downscale_first:
            gray = variant_gray_from_grays(*self._prepared(name), check_variant(variant))
            size = (gray.shape[1], gray.shape[0])
        else:
            full = variant_gray(read_image(self.source / name), variant, self.enhance_opts)
            gray = resize_long_side(full, self.max_size)
            size = (full.shape[1], full.shape[0])
            if gray is not full:
                scale = (full.shape[1] / gray.shape[1], full.shape[0] / gray.shape[0])
        t1 = time.perf_counter()
        d = self.density
        features, threshold = extract_dense_enough(
            gray, max_num_features=self.max_features, first_octave=self.first_octave,
            min_features=d.min_features, peak_threshold=d.peak_threshold,
            min_peak_threshold=d.min_peak_threshold, dsp=d.dsp, affine_shape=d.affine_shape,
            scale=scale)
        if len(features) == 0:
            log.warning("no features in %s (%s)", self.source / name, variant)
        return Extracted(features, size, threshold, t1 - t0, time.perf_counter() - t1,
                         time.process_time() - cpu, own_peak_memory_mb())

    def _prepared(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """COLMAP gray of the downscaled original and of its enhanced version."""
        path = self.source / name
        try:
            st = path.stat()
        except OSError as err:
            raise InputError(f"cannot read: {err.strerror}", path) from None
        key = (str(path), st.st_size, st.st_mtime_ns, self.max_size,
               pixel_signature(self.enhance_opts))
        images: OrderedDict = _WORKER.__dict__.setdefault("images", OrderedDict())
        if key not in images:
            small = resize_long_side(read_image(path, at_least=self.max_size), self.max_size)
            images[key] = (colmap_gray(small), colmap_gray(enhance_image(small,
                                                                          self.enhance_opts)))
            while len(images) > WORKER_IMAGES:
                images.popitem(last=False)
        images.move_to_end(key)
        return images[key]
