"""What a stage cost: wall time, CPU time (this process and its workers) and peak memory."""

from __future__ import annotations

import resource
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from . import progress


@dataclass
class StageCost:
    seconds: float
    cpu_seconds: float
    peak_memory_mb: float


@dataclass
class WorkerCost:
    """CPU seconds and peak memory that worker processes report for their own work (their CPU
    is not in this process's ``RUSAGE_CHILDREN``: forkserver workers are not our children)."""

    cpu_seconds: float = 0.0
    peak_memory_mb: float = 0.0

    def add(self, cpu_seconds: float, peak_memory_mb: float) -> None:
        self.cpu_seconds += cpu_seconds
        self.peak_memory_mb = max(self.peak_memory_mb, peak_memory_mb)


@dataclass
class CostMeter:
    """Wall, CPU (this process and its workers) and peak resident memory per stage; each
    measured block is also a :func:`cmapsfm.core.progress.step` named ``prefix: name``."""

    stages: dict[str, StageCost] = field(default_factory=dict)
    prefix: str = ""

    @contextmanager
    def stage(self, name: str) -> Iterator[WorkerCost]:
        """Measure the block; workers' own costs are added to the yielded :class:`WorkerCost`."""
        _reset_peak_memory()
        wall = time.perf_counter()
        cpu = _cpu_seconds()
        workers = WorkerCost()
        try:
            with progress.step(f"{self.prefix}: {name}" if self.prefix else name):
                yield workers
        finally:
            self.stages[name] = StageCost(
                seconds=round(time.perf_counter() - wall, 3),
                cpu_seconds=round(_cpu_seconds() - cpu + workers.cpu_seconds, 3),
                peak_memory_mb=round(max(_peak_memory_mb(), workers.peak_memory_mb), 1))


def _cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _reset_peak_memory() -> None:
    """Reset this process's high-water mark (Linux: ``5`` into ``clear_refs``), so each stage
    reports its own peak; elsewhere the peak is since the process started."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def own_peak_memory_mb() -> float:
    """Peak resident memory of the calling process since it started, in MB (for workers)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _peak_memory_mb() -> float:
    """Peak resident memory of this process (since the last reset) or of any worker, in MB."""
    own = 0.0
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                own = float(line.split()[1]) / 1024
    except OSError:
        own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return max(own, kids)
