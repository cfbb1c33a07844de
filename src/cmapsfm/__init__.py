"""cmapsfm: Structure-from-Motion for hard imagery, with colormap-guided feature matching.

The package imports ``zlib`` and OpenCV before anything can import pycolmap: pycolmap's extension
carries its own zlib, and a later zlib compression (PNG writing) otherwise aborts the process
(see docs/pycolmap-notes in the project).
"""

import zlib  # noqa: F401  (must precede pycolmap; see above)

import cv2  # noqa: F401

__version__ = "0.1.0"
