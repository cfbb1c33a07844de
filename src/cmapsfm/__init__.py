"""cmapsfm: Structure-from-Motion for hard imagery, with colormap-guided feature matching.

Wings (see docs/architecture.md): :mod:`cmapsfm.core`, :mod:`cmapsfm.image`,
:mod:`cmapsfm.select`, :mod:`cmapsfm.sfm`, :mod:`cmapsfm.dense`; :mod:`cmapsfm.pipeline`,
:mod:`cmapsfm.compare` and :mod:`cmapsfm.cli` join them.

The package imports ``zlib`` and OpenCV before anything can import pycolmap: pycolmap's extension
carries its own zlib, and a later zlib compression (PNG writing) otherwise aborts the process
(docs/architecture.md, "pycolmap and zlib").

SIGTERM is held back while they load: the threads OpenCV's and NumPy's BLAS start then are born
blocking it, so SIGTERM always reaches the main thread, also while pycolmap loads
(:mod:`cmapsfm.core.colmap`).
"""

import signal

_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
import zlib  # noqa: E402,F401  (must precede pycolmap; see above)

import cv2  # noqa: E402,F401

signal.pthread_sigmask(signal.SIG_SETMASK, _mask)
del _mask

__version__ = "0.1.0"
