"""One interface for running independent simulation tasks: a local process pool or a Dask cluster.

Every simulation of a sweep or a calibration round is an independent task: a module-level
function and its (picklable) arguments. The code that builds the tasks never knows where
they run; it talks to an :class:`Executor`:

* ``submit(fn, *args, **kwargs) -> TaskFuture`` (``.result()``, ``.done()``),
* ``map(fn, iterable) -> list`` (results in input order),
* ``as_completed(futures)`` (futures in the order they finish),
* ``n_workers`` (how many tasks can run at once), ``close()`` / context manager.

Implementations:

* :class:`LocalPoolExecutor` (the default): a pool of worker **processes** started with the
  ``spawn`` method. Taichi holds one runtime per process (``ti.init`` once), so each worker
  runs one simulation at a time with ``threads_per_task`` CPU threads (default 1: a pool of
  N workers then uses N cores and the results do not depend on thread scheduling).
* :class:`DaskExecutor`: the same tasks on a Dask distributed cluster
  (``DaskExecutor("tcp://host:8786")``, or a ``distributed.Client``/``LocalCluster``). A worker
  process with several threads still runs one simulation at a time (a per-process lock),
  because one process holds one Taichi runtime. The workers must have ``taichi_cbr``
  installed. Needs the optional extra: ``pip install "taichi_cbr[cluster]"``.
* :class:`SerialExecutor`: runs each task at once in the calling process (debugging, one
  process only).

:func:`get_executor` picks one: a scheduler address given (``--scheduler tcp://...``) or in
the environment variable ``DASK_SCHEDULER_ADDRESS`` -> Dask; otherwise the local pool.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import threading
from abc import ABC, abstractmethod
from typing import Callable, Iterable, Iterator

__all__ = [
    "DASK_ADDRESS_ENV",
    "Executor",
    "ExecutorError",
    "TaskFuture",
    "LocalPoolExecutor",
    "SerialExecutor",
    "DaskExecutor",
    "get_executor",
    "run_task",
]

DASK_ADDRESS_ENV = "DASK_SCHEDULER_ADDRESS"

_TASK_LOCK = threading.Lock()  # one simulation at a time per process (one Taichi runtime)


class ExecutorError(RuntimeError):
    """An executor cannot be created (e.g. dask not installed, scheduler unreachable)."""


def _prepare_runtime(arch: str, threads: int | None) -> None:
    """Initialise Taichi in this process unless it already runs (then keep its settings)."""
    from taichi_cbr.engine.runtime import ensure_taichi, runtime_info

    if runtime_info() is None:
        ensure_taichi(arch, threads)


def run_task(fn: Callable, args: tuple, kwargs: dict, arch: str = "cpu", threads: int | None = 1):
    """Run one task in a worker: Taichi set up once per process, one task at a time."""
    with _TASK_LOCK:
        _prepare_runtime(arch, threads)
        return fn(*args, **kwargs)


class TaskFuture:
    """A submitted task: ``result(timeout=None)`` returns its value or raises its exception."""

    def __init__(self, inner, kind: str):
        self._inner = inner
        self._kind = kind

    def result(self, timeout: float | None = None):
        return self._inner.result(timeout=timeout) if self._kind != "serial" else self._inner.result()

    def done(self) -> bool:
        return self._inner.done()

    def cancel(self) -> bool:
        return bool(self._inner.cancel())

    def __repr__(self) -> str:
        return f"<TaskFuture {self._kind} done={self.done()}>"


class Executor(ABC):
    """Runs independent tasks (module-level functions with picklable arguments)."""

    name = "executor"

    def __init__(self, arch: str = "cpu", threads_per_task: int | None = 1):
        if threads_per_task is not None and int(threads_per_task) < 1:
            raise ValueError(f"threads_per_task must be >= 1, got {threads_per_task}")
        self.arch = arch
        self.threads_per_task = threads_per_task

    @property
    @abstractmethod
    def n_workers(self) -> int:
        """How many tasks can run at the same time."""

    @abstractmethod
    def submit(self, fn: Callable, *args, **kwargs) -> TaskFuture:
        """Start ``fn(*args, **kwargs)`` on a worker; returns its future."""

    def map(self, fn: Callable, iterable: Iterable) -> list:
        """``[fn(x) for x in iterable]`` on the workers, results in input order."""
        futures = [self.submit(fn, x) for x in iterable]
        return [f.result() for f in futures]

    def as_completed(self, futures: list[TaskFuture]) -> Iterator[TaskFuture]:
        """Yield the futures as they finish."""
        by_inner = {id(f._inner): f for f in futures}
        for inner in cf.as_completed([f._inner for f in futures]):
            yield by_inner[id(inner)]

    def describe(self) -> str:
        return f"{self.name} ({self.n_workers} workers)"

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _LazyFuture:
    """Runs its task in this process when its result is first asked for (so a serial sweep
    writes each result before the next task starts)."""

    def __init__(self, fn, args, kwargs):
        self._call = (fn, args, kwargs)
        self._ran = False
        self._exc = None
        self._value = None

    def result(self, timeout=None):
        if not self._ran:
            fn, args, kwargs = self._call
            self._ran = True
            try:
                self._value = fn(*args, **kwargs)
            except BaseException as exc:  # re-raised below, like a real future
                self._exc = exc
            self._call = None
        if self._exc is not None:
            raise self._exc
        return self._value

    def done(self):
        return self._ran

    def cancel(self):
        if self._ran:
            return False
        self._ran, self._exc = True, cf.CancelledError()
        return True


class SerialExecutor(Executor):
    """Runs the tasks one by one in this process (one worker), each when its result is asked for."""

    name = "serial"

    @property
    def n_workers(self) -> int:
        return 1

    def submit(self, fn, *args, **kwargs) -> TaskFuture:
        return TaskFuture(_LazyFuture(run_task, (fn, args, kwargs, self.arch, self.threads_per_task), {}), "serial")

    def as_completed(self, futures):
        yield from futures


class LocalPoolExecutor(Executor):
    """A pool of ``max_workers`` spawned worker processes on this machine (default: CPU cores)."""

    name = "local process pool"

    def __init__(self, max_workers: int | None = None, *, arch: str = "cpu", threads_per_task: int | None = 1):
        super().__init__(arch, threads_per_task)
        if max_workers is None:
            max_workers = os.cpu_count() or 1
            if threads_per_task:
                max_workers = max(1, max_workers // int(threads_per_task))
        if int(max_workers) < 1:
            raise ValueError(f"max_workers must be >= 1, got {max_workers}")
        self._max_workers = int(max_workers)
        self._pool = None

    @property
    def n_workers(self) -> int:
        return self._max_workers

    def _get_pool(self):
        if self._pool is None:
            self._pool = cf.ProcessPoolExecutor(max_workers=self._max_workers,
                                                mp_context=multiprocessing.get_context("spawn"))
        return self._pool

    def submit(self, fn, *args, **kwargs) -> TaskFuture:
        fut = self._get_pool().submit(run_task, fn, args, kwargs, self.arch, self.threads_per_task)
        return TaskFuture(fut, "local")

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _import_distributed():
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ExecutorError("a Dask cluster needs dask.distributed: pip install \"taichi_cbr[cluster]\" "
                            "(or pip install \"dask[distributed]\")") from None
    return distributed


class DaskExecutor(Executor):
    """Tasks on a Dask distributed cluster.

    ``target``: a scheduler address (``"tcp://host:8786"``), a ``distributed.Client``, or
    anything ``distributed.Client`` accepts (e.g. a ``LocalCluster``). A client this
    executor creates is closed by :meth:`close`; one passed in is left open.
    """

    name = "dask"

    def __init__(self, target, *, arch: str = "cpu", threads_per_task: int | None = 1, timeout_s: float = 30.0):
        super().__init__(arch, threads_per_task)
        distributed = _import_distributed()
        if isinstance(target, distributed.Client):
            self.client, self._own = target, False
        else:
            try:
                self.client = distributed.Client(target, timeout=timeout_s)
            except (OSError, TimeoutError) as exc:
                raise ExecutorError(f"cannot reach the Dask scheduler at {target}: {exc}") from None
            self._own = True
        self._distributed = distributed

    @property
    def address(self) -> str:
        return self.client.scheduler.address

    @property
    def n_workers(self) -> int:
        # one simulation at a time per worker process (see the module docstring)
        workers = self.client.scheduler_info().get("workers", {})
        return max(1, len(workers))

    def submit(self, fn, *args, **kwargs) -> TaskFuture:
        fut = self.client.submit(run_task, fn, args, kwargs, self.arch, self.threads_per_task, pure=False)
        return TaskFuture(fut, "dask")

    def as_completed(self, futures):
        by_key = {f._inner.key: f for f in futures}
        for inner in self._distributed.as_completed([f._inner for f in futures]):
            yield by_key[inner.key]

    def describe(self) -> str:
        return f"dask cluster at {self.address} ({self.n_workers} workers)"

    def close(self) -> None:
        if self._own and self.client is not None:
            self.client.close()
            self.client = None


def get_executor(scheduler: str | None = None, workers: int | None = None, *, arch: str = "cpu",
                 threads_per_task: int | None = 1) -> Executor:
    """The executor for a command: Dask when ``scheduler`` (or $DASK_SCHEDULER_ADDRESS) is set.

    ``workers``: size of the local pool (default: CPU cores / threads_per_task); ``workers=0``
    runs the tasks in this process (:class:`SerialExecutor`). Ignored with a scheduler.
    """
    address = scheduler or os.environ.get(DASK_ADDRESS_ENV) or None
    if address:
        return DaskExecutor(address, arch=arch, threads_per_task=threads_per_task)
    if workers == 0:
        return SerialExecutor(arch, None)
    return LocalPoolExecutor(workers, arch=arch, threads_per_task=threads_per_task)
