"""Where per-image and per-pair tasks run: a local process pool (the default) or a Dask cluster.

A stage hands :meth:`Executor.map` a picklable callable and a list of small picklable items
(names, paths, ids, features; never decoded pixels) and gets one :class:`Outcome` per item as
the items finish. A :class:`~cmapsfm.core.errors.CmapsfmError` raised by a task (a bad image) comes
back in its outcome, so the stage applies its own error policy, exactly as in a local run; on
Dask such errors are not retried, while any other failure of a task, and a lost worker, is
(``retries`` times). Workers write their files into the workspace; the driver keeps ledgers and
the COLMAP database, so resuming works the same on both.

Each task runs with one core's worth of threads (OpenCV, numba, BLAS): the parallelism is the
pool's or the cluster's.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing
import os
import signal
import threading
import time
from abc import ABC, abstractmethod
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from .. import __version__
from .errors import TERMINATED, ClusterError, CmapsfmError, Terminated
from .options import ExecutorOptions

log = logging.getLogger(__name__)


def resolve_jobs(jobs: int) -> int:
    """``0`` means one worker per usable CPU core."""
    if jobs > 0:
        return jobs
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class Outcome:
    """What one task gave: its ``value``, or the user-facing ``error`` it raised."""

    index: int
    value: Any = None
    error: CmapsfmError | None = None

    def get(self) -> Any:
        """The value; the task's error is raised here."""
        if self.error is not None:
            raise self.error
        return self.value


_limited = threading.local()


def limit_threads(threads: int = 1) -> None:
    """Cap OpenCV and BLAS/OpenMP threads of the calling thread's process to ``threads``.

    Cheap after the first call in a thread, so tasks call it every time. numba is left alone:
    the kernels are serial (no ``parallel=True``), and ``numba.set_num_threads`` would start
    its thread pool, whose cross-process lock a worker ended by SIGTERM leaves registered
    (Python then warns of "leaked semaphore objects" at exit).
    """
    if getattr(_limited, "threads", None) == threads:
        return
    import cv2
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(threads)
    threadpool_limits(threads)
    _limited.threads = threads


def run_task(fn: Callable[[Any], Any], item: Any) -> tuple[Any, CmapsfmError | None]:
    """Worker side of every executor: ``fn(item)`` with one core, user errors returned."""
    limit_threads(1)
    try:
        return fn(item), None
    except CmapsfmError as err:
        return None, err


class Executor(ABC):
    """Runs ``fn(item)`` for many items; a context manager that frees its workers on exit."""

    #: How many tasks run at once.
    workers: int
    #: Threads for the work that stays in this process (mapping, bundle adjustment).
    threads: int
    #: Whether tasks run in this process (their CPU time is then already this process's).
    in_process: bool = False

    @abstractmethod
    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Outcome]:
        """One outcome per item, in the order they finish (``Outcome.index`` says which)."""

    def require_paths(self, *paths: Path) -> None:
        """Check that every worker sees ``paths`` (a shared filesystem); a no-op locally."""

    def close(self) -> None:
        """Free the workers."""

    def release(self) -> None:
        """Free what idle workers hold before work that stays in this process (a local pool
        starts again on the next ``map``; a Dask cluster is kept)."""

    def take_notes(self) -> list[str]:
        """What the workers' faults cost since the last call (tasks run again after their
        worker was lost), a sentence each, for the report; none locally."""
        return []

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LocalExecutor(Executor):
    """A forkserver process pool on this machine; tasks run in this process with one worker.

    The pool starts on the first ``map`` and is kept for the next ones, so the stages of one
    command share its workers.
    """

    def __init__(self, jobs: int = 0) -> None:
        self.workers = self.threads = resolve_jobs(jobs)
        self.in_process = self.workers <= 1
        self._pool: cf.ProcessPoolExecutor | None = None

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Outcome]:
        if self.workers <= 1:
            for i, item in enumerate(items):
                value, error = run_task(fn, item)
                yield Outcome(i, value, error)
            return
        if self._pool is None:
            self._pool = cf.ProcessPoolExecutor(
                self.workers, mp_context=multiprocessing.get_context("forkserver"),
                initializer=_start_worker, initargs=(os.getpid(),))
        pool = self._pool
        finished = False
        try:
            for future, i in _windowed(items, lambda item: pool.submit(run_task, fn, item),
                                       IN_FLIGHT_PER_WORKER * self.workers, _next_local):
                value, error = future.result()
                yield Outcome(i, value, error)
            finished = True
        except (Terminated, KeyboardInterrupt):  # the workers must end now, running tasks too
            self._stop_workers()
            raise
        finally:
            if not finished:  # an error, or a consumer that stopped early
                self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def release(self) -> None:
        self.close()

    def _stop_workers(self) -> None:
        """End the pool now, running tasks too: their results are no longer wanted, and a
        scheduler that sent SIGTERM sends SIGKILL soon after."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        # concurrent.futures has no public way to stop running tasks; its processes are known
        workers = list((getattr(pool, "_processes", None) or {}).values())
        for worker in workers:
            worker.terminate()
        for worker in workers:  # one that cannot take SIGTERM now (mid-import) takes SIGKILL
            worker.join(STOP_GRACE_S)
            if worker.is_alive():
                worker.kill()
        # then let the pool's own thread see them gone and release its queues and locks
        pool.shutdown(wait=True, cancel_futures=True)


#: Seconds a stopped worker has to end on SIGTERM before it is killed.
STOP_GRACE_S = 5.0
#: How often a local worker checks that the process that started it is still there.
ORPHAN_CHECK_S = 1.0


def _start_worker(driver: int) -> None:
    """A local worker leaves Ctrl-C to the main process, which stops it (a terminal sends
    SIGINT to the whole process group: each worker would print its own traceback), and ends
    itself when the driver is gone: a SIGKILLed driver cannot stop its pool."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from . import colmap  # noqa: F401  (pycolmap loads before any thread: see there)

    limit_threads()
    threading.Thread(target=_exit_when_gone, args=(driver,), daemon=True,
                     name="cmapsfm-orphan-check").start()


def _exit_when_gone(pid: int) -> None:
    while _alive(pid):
        time.sleep(ORPHAN_CHECK_S)
    os._exit(TERMINATED)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    except OSError:  # pragma: no cover - no procfs: existence is all that can be asked
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True
    return stat.rpartition(")")[2].split()[0] != "Z"


#: Items larger than this go to the workers by ``scatter``, not inside the task graph.
SCATTER_BYTES = 1 << 20
#: Tasks submitted ahead per worker: enough to hide the round trip, few enough that the items
#: (a matching batch carries megabytes of features) are made only shortly before they run.
IN_FLIGHT_PER_WORKER = 3


def _windowed(items: Iterable[Any], submit: Callable[[Any], Any], window: int,
              next_done: Callable[[set], Any]) -> Iterator[tuple[Any, int]]:
    """``(future, item index)`` as tasks finish, with at most ``window`` submitted at once.

    ``items`` is read lazily; ``next_done(futures)`` waits for one of ``futures`` to finish,
    removes it from the set and returns it.
    """
    source = enumerate(items)
    index: dict[Any, int] = {}
    pending: set = set()

    def fill() -> None:
        while len(pending) < window:
            try:
                i, item = next(source)
            except StopIteration:
                return
            future = submit(item)
            index[future] = i
            pending.add(future)

    fill()
    while pending:
        future = next_done(pending)
        yield future, index.pop(future)
        fill()


def _next_local(pending: set):
    """The first of ``pending`` (concurrent.futures) to finish, removed from it."""
    done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
    future = next(iter(done))
    pending.discard(future)
    return future


class DaskExecutor(Executor):
    """Tasks on a Dask cluster: an existing scheduler, or a ``LocalCluster`` started here.

    ``scheduler`` is an address (``tcp://host:8786``) or a scheduler file (JSON, as written by
    ``dask scheduler --scheduler-file``); empty starts a ``LocalCluster`` of ``jobs`` worker
    processes with one thread each.
    """

    def __init__(self, scheduler: str = "", jobs: int = 0, retries: int = 2,
                 timeout: float = 60.0) -> None:
        import distributed

        self.retries = retries
        self.threads = resolve_jobs(jobs)
        self._cluster = None
        self._notes: list[str] = []
        try:
            if not scheduler:
                # The preload loads pycolmap in each worker's main thread, where cmapsfm
                # takes SIGTERM back from glog's crash handler (see cmapsfm.core.colmap).
                self._cluster = distributed.LocalCluster(
                    n_workers=resolve_jobs(jobs), threads_per_worker=1, processes=True,
                    dashboard_address=None, preload=["cmapsfm.core.colmap"])
                self.client = distributed.Client(self._cluster)
            elif scheduler.endswith(".json") or Path(scheduler).is_file():
                self.client = distributed.Client(scheduler_file=scheduler, timeout=timeout)
            else:
                self.client = distributed.Client(scheduler, timeout=timeout)
        except (OSError, TimeoutError, ValueError) as err:
            self.close()
            raise ClusterError(f"cannot connect to the Dask scheduler: {err}",
                               scheduler or None) from None
        try:
            self.client.wait_for_workers(1, timeout=timeout)
        except TimeoutError:
            self.close()
            raise ClusterError(f"the Dask scheduler has no workers after {timeout:.0f} s",
                               scheduler) from None
        self.workers = sum(w["nthreads"] for w in
                           self.client.scheduler_info(n_workers=-1)["workers"].values())
        self.address = self.client.scheduler.address
        log.info("dask: %d worker threads at %s", self.workers, self.address)

    def require_paths(self, *paths: Path) -> None:
        wanted = [str(Path(p).resolve()) for p in paths]
        try:
            seen = self.client.run(_probe, wanted)
        except Exception as err:  # unpickling fails on a worker without cmapsfm
            raise ClusterError(f"a Dask worker cannot run cmapsfm tasks ({type(err).__name__}: "
                               f"{err}); install cmapsfm {__version__} on every worker") from None
        for worker, (version, missing) in sorted(seen.items()):
            if version != __version__:
                raise ClusterError(f"Dask worker {worker} has cmapsfm {version}, this machine "
                                   f"{__version__}: install the same version everywhere")
            if missing:
                raise ClusterError(f"Dask worker {worker} cannot see this path; the workspace "
                                   "and the images must be on a filesystem every worker shares",
                                   missing[0])

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Outcome]:
        import distributed

        done = distributed.as_completed()
        submitted: set = set()  # what an interrupt must cancel
        item_of: dict = {}  # a task's item, to submit again when its scattered input is lost
        index_of: dict = {}  # every key submitted (unique: pure=False), to the item's index

        def tracked(item):
            future = self._submit(fn, item)
            submitted.add(future)
            item_of[future.key] = item
            done.add(future)
            return future

        def next_done(pending: set):
            future = next(done)
            pending.discard(future)
            submitted.discard(future)
            return future

        finished = False
        try:
            for future, i in _windowed(items, tracked, IN_FLIGHT_PER_WORKER * self.workers,
                                       next_done):
                index_of[future.key] = i
                value, error = self._result(future, fn, item_of.pop(future.key), index_of, i)
                yield Outcome(i, value, error)
                future.release()
            finished = True
        finally:
            if not finished:
                self.client.cancel(list(submitted))
        self._note_lost_workers(fn, index_of)

    def _note_lost_workers(self, fn: Callable[[Any], Any], index_of: dict) -> None:
        """Name the tasks of this ``map`` that a worker held when it left the cluster: Dask
        ran them again elsewhere (the scheduler's own ``remove-worker`` events)."""
        what = getattr(fn, "__name__", type(fn).__name__)
        for _, event in self.client.get_events("all"):
            if not isinstance(event, dict) or event.get("action") != "remove-worker":
                continue
            tasks = sorted(index_of[k] for k in event.get("processing-tasks", ())
                           if k in index_of)
            if tasks:
                how = "left" if event.get("expected") else "was lost"
                note = (f"Dask worker {event.get('worker')} {how} holding {len(tasks)} "
                        f"{what} task(s) (item {', '.join(map(str, tasks))}): run again "
                        "elsewhere")
                log.warning("%s", note)
                self._notes.append(note)

    def take_notes(self) -> list[str]:
        notes, self._notes = self._notes, []
        return notes

    def _submit(self, fn: Callable[[Any], Any], item: Any):
        from dask.sizeof import sizeof

        if sizeof(item) > SCATTER_BYTES:  # e.g. a matching batch's features: sent to a
            item = self._scatter(item)  # worker, not the scheduler
        return self.client.submit(run_task, fn, item, pure=False, retries=self.retries)

    def _scatter(self, item: Any):
        """``item`` onto a worker. The scheduler sends it to a worker it still counts as
        running, so one killed a moment before fails the send (``CommClosedError``) until the
        scheduler has removed it: the send is tried again, ``retries`` times."""
        for attempt in range(self.retries + 1):
            try:
                return self.client.scatter([item], hash=False)[0]
            except OSError as err:
                if self.client.status != "running":
                    raise _lost_scheduler(self.address) from None
                if attempt == self.retries:
                    raise ClusterError(f"a task's input could not be sent to a Dask worker "
                                       f"{attempt + 1} times ({type(err).__name__}); rerun "
                                       "the same command to resume (finished work is kept)",
                                       self.address) from None
                log.info("dask: sending a task's input failed (%s); sent again",
                         type(err).__name__)
                time.sleep(0.5 * (attempt + 1))
        raise AssertionError("unreachable")  # pragma: no cover

    def _result(self, future, fn: Callable[[Any], Any], item: Any, index_of: dict,
                index: int) -> tuple:
        """A task's ``(value, error)``. Its input scattered to a worker that died is gone
        with it (data scattered has no lineage to compute it again), and Dask cancels the
        task: it is submitted again, ``retries`` times, before the run gives up."""
        import distributed

        for attempt in range(self.retries + 1):
            try:
                return future.result()
            except distributed.client.FutureCancelledError as err:
                why = getattr(err, "reason", None) or str(err).splitlines()[0]
                if "connection-lost" in str(why):
                    raise _lost_scheduler(self.address) from None
                if attempt == self.retries:
                    raise ClusterError(f"a Dask task was cancelled {attempt + 1} times ({why}); "
                                       "rerun the same command to resume (finished work is "
                                       "kept)") from None
                log.info("dask: a task's input was lost with its worker (%s); submitted again",
                         why)
                future = self._submit(fn, item)
                index_of[future.key] = index
            except distributed.KilledWorker as err:
                raise ClusterError(f"Dask workers died {self.retries + 1} times running one "
                                   f"task (out of memory?): {err}") from None
        raise AssertionError("unreachable")  # pragma: no cover

    def close(self) -> None:
        client, cluster = getattr(self, "client", None), self._cluster
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def _lost_scheduler(address: str) -> ClusterError:
    return ClusterError("lost the Dask scheduler; rerun the same command to resume (finished "
                        "work is kept)", address)


def _probe(paths: list[str]) -> tuple[str, list[str]]:
    """On a worker: its cmapsfm version, and which of ``paths`` it cannot see."""
    return __version__, [p for p in paths if not os.path.exists(p)]


def make_executor(opts: ExecutorOptions | None = None) -> Executor:
    """The executor ``opts`` names; ``opts.jobs`` sizes a local pool or a LocalCluster, and the
    threads of the work that stays here."""
    opts = opts or ExecutorOptions()
    if opts.kind == "dask":
        return DaskExecutor(opts.scheduler, opts.jobs, opts.retries, opts.timeout)
    return LocalExecutor(opts.jobs)


@contextmanager
def using(executor: Executor | None, jobs: int = 0) -> Iterator[Executor]:
    """``executor``, or a local pool of ``jobs`` workers (0: one per core) closed on exit."""
    if executor is not None:
        yield executor
        return
    with LocalExecutor(jobs) as local:
        yield local
