"""The one place pycolmap is imported: after zlib (see the package docstring), with its glog
output sent where the CLI wants it (a log file by default, stderr with ``-v``)."""

from __future__ import annotations

from pathlib import Path

import cmapsfm  # noqa: F401  (imports zlib and cv2 first)
import pycolmap

__all__ = ["pycolmap", "quiet_logs", "logs_to"]


def quiet_logs() -> None:
    """Only errors from COLMAP, and no glog files in /tmp."""
    pycolmap.logging.minloglevel = 2
    pycolmap.logging.logtostderr = True


def logs_to(path: Path | None, verbose: bool = False) -> None:
    """Send COLMAP's own log to ``path`` (or to stderr when ``verbose``)."""
    if verbose or path is None:
        pycolmap.logging.minloglevel = 0 if verbose else 2
        pycolmap.logging.logtostderr = True
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    pycolmap.logging.logtostderr = False
    pycolmap.logging.alsologtostderr = False
    pycolmap.logging.stderrthreshold = 2
    pycolmap.logging.minloglevel = 0
    pycolmap.logging.set_log_destination(pycolmap.logging.INFO, str(path))


quiet_logs()  # until a stage says where the log goes
