"""Exception types and the exit codes they map to.

Every error a user can cause is a :class:`CmapsfmError` subclass carrying its exit code; the CLI
prints its one-line message and exits with that code. Anything else is a bug (``INTERNAL``).
"""

from __future__ import annotations

import errno
from pathlib import Path

#: Exit codes: the documented contract (README, "Exit codes").
OK = 0
INTERNAL = 1
USAGE = 2
BAD_INPUT = 3
WORKSPACE = 4
TOO_FEW_MATCHES = 5
CLUSTER = 6
INTERRUPTED = 130
TERMINATED = 143  # 128 + SIGTERM, as a shell reports a process the signal ended


class Terminated(BaseException):
    """SIGTERM reached the main process (``kill PID``, a scheduler's ``scancel``): unwinds
    like Ctrl-C, so the workers are stopped and nothing half-written is left behind."""


class CmapsfmError(Exception):
    """A problem the user can fix; ``str(err)`` is one line naming the file and the problem."""

    exit_code = INTERNAL

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        self.path = Path(path) if path is not None else None
        super().__init__(f"{path}: {message}" if path is not None else message)


class OptionsError(CmapsfmError):
    """Bad option value, unknown config key, unreadable config file."""

    exit_code = USAGE


class InputError(CmapsfmError):
    """Unreadable, corrupt or unsupported input image, or an unusable input folder."""

    exit_code = BAD_INPUT


class WorkspaceError(CmapsfmError):
    """The workspace cannot be used: read-only, inside the input, or made for other images."""

    exit_code = WORKSPACE


class TooFewMatchesError(CmapsfmError):
    """The images do not overlap enough to go on."""

    exit_code = TOO_FEW_MATCHES


class NoBaselineError(TooFewMatchesError):
    """The images link, but only as a camera turning on the spot does: no features of the same
    frames can give them depth."""


class NoOneSceneError(TooFewMatchesError):
    """The images link strongly, but their matches follow no one camera motion: something
    moves in front of the camera. Other features of the same frames find the same motion."""


class ClusterError(CmapsfmError):
    """The Dask cluster cannot be reached, has no workers, or cannot run the tasks."""

    exit_code = CLUSTER


#: A full disk or a spent quota, as the OS, SQLite and COLMAP word it.
_DISK_FULL_ERRNOS = {errno.ENOSPC, errno.EDQUOT}
_DISK_FULL_TEXT = ("no space left on device", "database or disk is full", "disk quota exceeded")


def disk_full(err: BaseException) -> bool:
    """Whether ``err`` (or what it was raised from) says the disk is full."""
    while err is not None:
        if getattr(err, "errno", None) in _DISK_FULL_ERRNOS or \
                any(t in str(err).lower() for t in _DISK_FULL_TEXT):
            return True
        err = err.__cause__ or err.__context__
    return False
