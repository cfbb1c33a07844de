"""Image enhancement of method.md §1: per-channel RGB stretch, then CLAHE.

Pure functions on arrays (:func:`stretch_channels`, :func:`clahe`, :func:`enhance_image`); the
``enhance`` stage over a folder is :func:`cmapsfm.image.stages.enhance`.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..core.options import EnhanceOptions


def _check_image(img: np.ndarray) -> None:
    if not isinstance(img, np.ndarray):
        raise ValueError(f"expected a numpy array, got {type(img).__name__}")
    if img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"expected uint8 or uint16 pixels, got {img.dtype}")
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (1, 3, 4)):
        raise ValueError(f"expected (H, W), (H, W, 3) or (H, W, 4), got shape {img.shape}")
    if img.shape[0] == 0 or img.shape[1] == 0:
        raise ValueError(f"empty image of shape {img.shape}")


def _colour_and_alpha(img: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    if img.ndim == 3 and img.shape[2] == 4:
        return img[..., :3], img[..., 3]
    if img.ndim == 3 and img.shape[2] == 1:
        return img[..., 0], None
    return img, None


def _with_alpha(colour: np.ndarray, alpha: np.ndarray | None) -> np.ndarray:
    return colour if alpha is None else np.dstack([colour, alpha])


def stretch_channels(img: np.ndarray, low_percentile: float = 0.0,
                     high_percentile: float = 100.0) -> np.ndarray:
    """Stretch each colour channel linearly to the full range (method.md eq. 1).

    ``out = (in - Lmin) * (Vmax - Vmin) / (Lmax - Lmin) + Vmin``, rounded half up, with
    ``Vmin = 0`` and ``Vmax`` the dtype's maximum. ``Lmin``/``Lmax`` are the channel's
    ``low_percentile``/``high_percentile`` (0 and 100: its plain min and max); values outside are
    clipped. A flat channel (``Lmin == Lmax``) is left unchanged. Alpha is never stretched.

    Parameters
    ----------
    img : ndarray, shape (H, W), (H, W, 3) or (H, W, 4), dtype uint8 or uint16
    low_percentile, high_percentile : float, 0 <= low < high <= 100

    Returns
    -------
    ndarray of the same shape and dtype.
    """
    _check_image(img)
    if not 0 <= low_percentile < high_percentile <= 100:
        raise ValueError("need 0 <= low_percentile < high_percentile <= 100, got "
                         f"{low_percentile}, {high_percentile}")
    colour, alpha = _colour_and_alpha(img)
    colour = np.ascontiguousarray(colour)
    vmax = float(np.iinfo(img.dtype).max)
    levels = np.arange(int(vmax) + 1, dtype=np.float64)
    planes = [colour] if colour.ndim == 2 else [cv2.extractChannel(colour, c)
                                                 for c in range(colour.shape[2])]
    luts = []
    for plane in planes:
        if low_percentile == 0 and high_percentile == 100:
            lmin, lmax = (float(v) for v in cv2.minMaxLoc(plane)[:2])
        else:
            lmin, lmax = _percentiles(plane, low_percentile, high_percentile)
        if lmax <= lmin:
            luts.append(levels.astype(img.dtype))  # a flat channel stays as it is
            continue
        scaled = np.floor((levels - lmin) * vmax / (lmax - lmin) + 0.5)  # rounded half up
        luts.append(np.clip(scaled, 0, vmax).astype(img.dtype))
    if img.dtype == np.uint8:  # one lookup over all channels, no split and merge
        table = luts[0] if len(luts) == 1 else np.stack(luts, axis=-1).reshape(256, 1, -1)
        return _with_alpha(cv2.LUT(colour, table), alpha)
    out = [lut[plane] for lut, plane in zip(luts, planes)]
    return _with_alpha(out[0] if len(out) == 1 else cv2.merge(out), alpha)


def _percentiles(plane: np.ndarray, low: float, high: float) -> tuple[float, float]:
    """``np.percentile(plane, (low, high))`` (linear interpolation) from a histogram.

    Integer pixels make the sorted array a run of histogram bins, so its order statistics are
    found with a cumulative count instead of a sort: 4x faster on a 1280x720 plane.
    """
    levels = int(np.iinfo(plane.dtype).max) + 1
    hist = cv2.calcHist([plane], [0], None, [levels], [0, levels]).ravel()
    cumulative = np.cumsum(hist, dtype=np.int64)
    n = int(cumulative[-1])

    def order_statistic(k: int) -> int:  # value of sorted(plane)[k]
        return int(np.searchsorted(cumulative, k + 1))

    out = []
    for q in (low, high):
        pos = (n - 1) * q / 100.0
        k = int(np.floor(pos))
        lower = order_statistic(k)
        upper = order_statistic(min(k + 1, n - 1))
        out.append(lower + (pos - k) * (upper - lower))
    return out[0], out[1]


def clahe(img: np.ndarray, clip_limit: float = 2.0, tiles: int = 4,
          space: str = "lab") -> np.ndarray:
    """Contrast-limited adaptive histogram equalisation (OpenCV's), ``tiles`` x ``tiles`` grid.

    ``space="lab"`` equalises the lightness of CIE Lab and keeps hues; ``"channels"`` equalises
    each colour channel on its own. Gray images are equalised directly. Alpha is kept.

    Parameters
    ----------
    img : ndarray, shape (H, W), (H, W, 3) RGB or (H, W, 4) RGBA, dtype uint8 or uint16
    clip_limit : float > 0
    tiles : int >= 1
    space : {"lab", "channels"}

    Returns
    -------
    ndarray of the same shape and dtype.
    """
    _check_image(img)
    if clip_limit <= 0:
        raise ValueError(f"clip_limit must be > 0, got {clip_limit}")
    if tiles < 1:
        raise ValueError(f"tiles must be >= 1, got {tiles}")
    if space not in ("lab", "channels"):
        raise ValueError(f"space must be 'lab' or 'channels', got {space!r}")
    colour, alpha = _colour_and_alpha(img)
    equalise = _clahe_8bit if colour.dtype == np.uint8 else _clahe_16bit
    if colour.ndim == 2:
        return _with_alpha(equalise(colour, clip_limit, tiles), alpha)
    if space == "channels":
        planes = [equalise(np.ascontiguousarray(p), clip_limit, tiles) for p in cv2.split(colour)]
        return _with_alpha(cv2.merge(planes), alpha)
    if colour.dtype == np.uint8:
        lab = cv2.cvtColor(colour, cv2.COLOR_RGB2LAB)  # L scaled to 0..255
        cv2.insertChannel(equalise(cv2.extractChannel(lab, 0), clip_limit, tiles), lab, 0)
        return _with_alpha(cv2.cvtColor(lab, cv2.COLOR_LAB2RGB), alpha)
    # 16 bit: Lab in float (L in 0..100), equalise L at 16 bits, back to 16-bit RGB.
    lab = cv2.cvtColor(colour.astype(np.float32) / 65535.0, cv2.COLOR_RGB2LAB)
    light = np.clip(np.rint(lab[..., 0] * (65535.0 / 100.0)), 0, 65535).astype(np.uint16)
    lab[..., 0] = equalise(light, clip_limit, tiles).astype(np.float32) * (100.0 / 65535.0)
    rgb = cv2.cvtColor(lab, cv2.COLOR_LAB2RGB)
    return _with_alpha(np.clip(np.rint(rgb * 65535.0), 0, 65535).astype(np.uint16), alpha)


def _clahe_8bit(plane: np.ndarray, clip_limit: float, tiles: int) -> np.ndarray:
    return cv2.createCLAHE(clipLimit=float(clip_limit), tileGridSize=(tiles, tiles)).apply(plane)


def _clahe_16bit(plane: np.ndarray, clip_limit: float, tiles: int) -> np.ndarray:
    """CLAHE of a 16-bit plane with 256 bins, as the 8-bit path does.

    OpenCV's 16-bit CLAHE uses 65536 bins and truncates its per-bin clip limit to an integer
    (1 for ordinary tile sizes), so a 16-bit image would be equalised far less than its 8-bit
    version. scikit-image's implementation with 256 bins and the same clip (OpenCV's limit is
    relative to the mean bin count; scikit-image's to the tile size) matches the 8-bit result.
    """
    from skimage.exposure import equalize_adapthist

    h, w = plane.shape
    kernel = (max(1, -(-h // tiles)), max(1, -(-w // tiles)))
    out = equalize_adapthist(plane.astype(np.float64) / 65535.0, kernel_size=kernel,
                             clip_limit=clip_limit / 256.0, nbins=256)
    return np.clip(np.rint(out * 65535.0), 0, 65535).astype(np.uint16)


def enhance_image(img: np.ndarray, opts: EnhanceOptions | None = None) -> np.ndarray:
    """The paper's enhancement: :func:`stretch_channels` then :func:`clahe`, as ``opts`` says.

    Parameters
    ----------
    img : ndarray, shape (H, W), (H, W, 3) RGB or (H, W, 4) RGBA, dtype uint8 or uint16

    Returns
    -------
    ndarray of the same shape and dtype.
    """
    opts = opts or EnhanceOptions()
    if opts.stretch == "percentile":
        low, high = opts.low_percentile, opts.high_percentile
    else:
        low, high = 0.0, 100.0
    stretched = stretch_channels(img, low, high)
    return clahe(stretched, opts.clahe_clip_limit, opts.clahe_tiles, opts.clahe_space)


def pixel_signature(opts: EnhanceOptions) -> str:
    """A string that changes exactly when ``opts`` would change the enhanced pixels."""
    parts = [opts.stretch, opts.clahe_clip_limit, opts.clahe_tiles, opts.clahe_space,
             opts.jpeg_quality]
    if opts.stretch == "percentile":
        parts += [opts.low_percentile, opts.high_percentile]
    return "enhance:" + ",".join(map(str, parts))
