"""cmapsfm: Structure-from-Motion for hard imagery, with colormap-guided feature matching.

Wings (see docs/architecture.md): :mod:`cmapsfm.core`, :mod:`cmapsfm.image`,
:mod:`cmapsfm.select`, :mod:`cmapsfm.sfm`, :mod:`cmapsfm.dense`; :mod:`cmapsfm.pipeline`,
:mod:`cmapsfm.compare` and :mod:`cmapsfm.cli` join them.

The package imports ``zlib`` and OpenCV before anything can import pycolmap: pycolmap's extension
carries its own zlib, and a later zlib compression (PNG writing) otherwise aborts the process
(docs/architecture.md, "pycolmap and zlib").
"""

import zlib  # noqa: F401  (must precede pycolmap; see above)

import cv2  # noqa: F401

__version__ = "0.1.0"
