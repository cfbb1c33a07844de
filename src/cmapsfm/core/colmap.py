"""The one place pycolmap is imported: after zlib (see the package docstring), with its glog
output sent where the CLI wants it (a log file by default, stderr with ``-v``)."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Iterator

import cmapsfm  # noqa: F401  (imports zlib and cv2 first)

# pycolmap installs glog's failure handler, which prints a stack trace on SIGTERM too, and can
# deadlock doing so (it is not async-signal safe: a worker stopped while importing hung in it).
# A batch scheduler ending a job or a pool stopping a worker is not a crash: SIGTERM is held
# back while pycolmap loads, then given back its handler (crash signals keep glog's traces) and
# delivered. Only the main thread may set handlers.
_main_thread = threading.current_thread() is threading.main_thread()
if _main_thread:
    _mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
_on_sigterm = signal.getsignal(signal.SIGTERM)
import pycolmap  # noqa: E402

if _main_thread:
    if _on_sigterm is not None:
        signal.signal(signal.SIGTERM, _on_sigterm)
    signal.pthread_sigmask(signal.SIG_SETMASK, _mask)

__all__ = ["pycolmap", "quiet_logs", "logs_to", "link_latest_log", "native_stderr_muted"]


def quiet_logs() -> None:
    """Only errors from COLMAP, and no glog files in /tmp."""
    pycolmap.logging.minloglevel = 2
    pycolmap.logging.logtostderr = True


def logs_to(path: Path | None, verbose: bool = False) -> None:
    """Send COLMAP's own log beside ``path`` (or to stderr when ``verbose``).

    glog adds a timestamp and process id to every log file's name (``colmap-<time>.<pid>``);
    :func:`link_latest_log` then points ``path`` at the newest. That one file holds every
    severity; glog's own files for warnings and errors, which it would write into the
    system's temp folder, are turned off.
    """
    if verbose or path is None:
        pycolmap.logging.minloglevel = 0 if verbose else 2
        pycolmap.logging.logtostderr = True
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    pycolmap.logging.logtostderr = False
    pycolmap.logging.alsologtostderr = False
    pycolmap.logging.stderrthreshold = 2
    pycolmap.logging.minloglevel = 0
    pycolmap.logging.set_log_destination(pycolmap.logging.INFO,
                                         str(path.with_name(path.stem + "-")))
    for severity in (pycolmap.logging.WARNING, pycolmap.logging.ERROR, pycolmap.logging.FATAL):
        pycolmap.logging.set_log_destination(severity, "")


@contextlib.contextmanager
def native_stderr_muted() -> Iterator[None]:
    """Mute what C++ code prints straight to the process's stderr (not through glog), such as
    faiss's k-means sample-size warnings; Python's own ``sys.stderr`` is flushed first."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def link_latest_log(path: Path) -> None:
    """Make ``path`` a symlink to the newest glog file beside it (if there is one)."""
    logs = sorted(path.parent.glob(path.stem + "-*"), key=lambda p: p.stat().st_mtime_ns)
    if not logs:
        return
    tmp = path.with_name(f".tmp-{path.name}")
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(logs[-1].name)
    tmp.replace(path)


quiet_logs()  # until a stage says where the log goes
