"""The variants features can be found on: the originals, the enhanced images, or a colormap
applied to the enhanced images (as its gray tone curve, which is what a feature extractor sees).
"""

from __future__ import annotations

import cv2
import numpy as np

from ..core.errors import OptionsError
from ..core.options import EnhanceOptions
from .colormaps import COLORMAPS, colmap_gray, tone_curve
from .enhance import enhance_image

#: Variants that are not colormaps: the untouched original, and the enhanced image as it is.
NO_COLORMAP = ("original", "enhanced")
#: The variant that takes each image's features from the candidate that links it best.
PER_IMAGE = "best-per-image"


def check_variant(variant: str, per_image: bool = False) -> str:
    """``original``, ``enhanced``, a colormap name (or, with ``per_image``, ``best-per-image``);
    anything else is an OptionsError."""
    if variant == PER_IMAGE and per_image:
        return variant
    if variant not in NO_COLORMAP and variant not in COLORMAPS:
        raise OptionsError(f"unknown variant {variant!r}: use original, enhanced"
                           f"{', best-per-image' if per_image else ''} or a colormap name "
                           "(see 'cmapsfm colormap list')")
    return variant


def variant_gray_from_grays(original_gray: np.ndarray, enhanced_gray: np.ndarray,
                            variant: str) -> np.ndarray:
    """``variant``'s gray image, given the image's gray and its enhanced version's gray.

    Parameters
    ----------
    original_gray, enhanced_gray : ndarray, shape (H, W), dtype uint8 (:func:`colmap_gray`)
    variant : ``original``, ``enhanced`` or a colormap name

    Returns
    -------
    ndarray, shape (H, W), dtype uint8
    """
    if variant == "original":
        return original_gray
    if variant == "enhanced":
        return enhanced_gray
    return cv2.LUT(enhanced_gray, tone_curve(check_variant(variant)))


def variant_gray(img: np.ndarray, variant: str,
                 enhance_opts: EnhanceOptions | None = None) -> np.ndarray:
    """The gray image COLMAP's extractor sees for ``variant`` of ``img`` (a colormap: its tone
    curve on the enhanced gray, exactly the gray of the written colormapped file).

    Parameters
    ----------
    img : ndarray, shape (H, W), (H, W, 3) RGB or (H, W, 4) RGBA, dtype uint8 or uint16
    variant : ``original``, ``enhanced`` or a colormap name

    Returns
    -------
    ndarray, shape (H, W), dtype uint8
    """
    if check_variant(variant) == "original":
        return colmap_gray(img)
    enhanced = colmap_gray(enhance_image(img, enhance_opts))
    return enhanced if variant == "enhanced" else cv2.LUT(enhanced, tone_curve(variant))
