"""Run independent tasks one after another, or on a Dask cluster, with the same results.

Both executors take the same calls: :meth:`~SerialExecutor.map` returns the
results in the order of the inputs (the first error is raised), and
:meth:`~SerialExecutor.as_completed` yields ``(index, result, error)`` as
tasks finish, so a caller can record a failure and go on. A task is a
picklable function of one argument; it must not rely on state of the calling
process (a Dask worker is another process, possibly on another machine).

:func:`open_executor` picks one: the serial executor by default; a
``LocalCluster`` of worker processes on this machine for ``workers=N``; an
existing cluster for ``scheduler="tcp://host:8786"``. Worker processes start
with one thread each for BLAS, OpenMP and numba (:data:`WORKER_ENVIRON`): a
task then computes exactly what a single-threaded serial run computes, and N
workers do not oversubscribe N cores.

Dask (``dask.distributed``) is optional: ``pip install 'otsil[batch]'``.
Nothing here imports it until a cluster is asked for.

Examples
--------
>>> with open_executor() as ex:
...     ex.map(abs, [-1, 2, -3])
[1, 2, 3]
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol

__all__ = [
    "Executor",
    "SerialExecutor",
    "DaskExecutor",
    "open_executor",
    "run_all",
    "call",
    "require_distributed",
    "INSTALL_HINT",
    "WORKER_ENVIRON",
]

#: How to get the optional dependency, for error messages.
INSTALL_HINT = "pip install 'otsil[batch]' (or: pip install dask distributed)"

#: Environment of the worker processes, set before they start (a thread pool's size is fixed
#: when BLAS loads): one thread each, whatever the calling shell sets, so that the results do
#: not depend on the number of workers. The other two keep workers' imports light and headless.
WORKER_ENVIRON = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
    "POT_BACKEND_DISABLE_PYTORCH": "1",
    "MPLBACKEND": "Agg",
}

Outcome = tuple[int, Any, BaseException | None]


class Executor(Protocol):
    """What :func:`open_executor` yields."""

    #: Tasks that can run at once (for progress reports).
    slots: int

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]: ...

    def as_completed(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Outcome]: ...


class SerialExecutor:
    """Run the tasks in this process, in order (the reference the others must match)."""

    slots = 1

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
        """``[fn(x) for x in items]``."""
        return [fn(x) for x in items]

    def as_completed(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Outcome]:
        """``(index, fn(item), None)`` in order, or ``(index, None, error)`` if ``fn`` raised."""
        for i, x in enumerate(items):
            try:
                value = fn(x)
            except Exception as err:  # recorded by the caller, who decides whether to go on
                yield i, None, err
            else:
                yield i, value, None


class DaskExecutor:
    """Run the tasks on a ``dask.distributed`` cluster through ``client``.

    Tasks are submitted in input order (Dask runs earlier submissions first)
    and are never deduplicated (``pure=False``): a task with the same
    arguments is run again.
    """

    def __init__(self, client):
        self.client = client

    @property
    def slots(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def _submit(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list:
        # the inputs go to the workers on their own (scatter), not inside the task graph: an
        # experiment's meshes and masks would make a graph of many MiB, which Dask warns about
        data = self.client.scatter(list(items), hash=False)
        return self.client.map(fn, data, pure=False)

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
        """The results in input order; the first error (by input order) is raised."""
        futures = self._submit(fn, items)
        try:
            return self.client.gather(futures)
        finally:
            self.client.cancel(futures)

    def as_completed(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Outcome]:
        """``(index, result, error)`` in completion order; a lost worker is an error too."""
        from distributed import as_completed

        futures = self._submit(fn, items)
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for future in as_completed(futures):
                try:
                    yield index[future.key], future.result(), None
                except Exception as err:
                    yield index[future.key], None, err
        finally:  # a caller that stops early leaves nothing running on the cluster
            self.client.cancel(futures)


def call(task: Callable[[], Any]) -> Any:
    """``task()``: with :meth:`Executor.map`, runs a list of ``functools.partial`` calls."""
    return task()


def run_all(executor: Executor | None, tasks: Iterable[Callable[[], Any]]) -> list[Any]:
    """The results of the zero-argument ``tasks``, in order, on ``executor`` (None: here)."""
    return (executor or SerialExecutor()).map(call, tasks)


def require_distributed():
    """Import ``distributed``, or raise :class:`ImportError` saying how to install it."""
    try:
        import distributed
    except ImportError as err:
        raise ImportError(f"this needs Dask's distributed scheduler: {INSTALL_HINT}") from err
    return distributed


@contextlib.contextmanager
def open_executor(workers: int | None = None, scheduler: str | None = None) -> Iterator[Executor]:
    """An executor for the duration of a ``with`` block.

    Parameters
    ----------
    workers : int, optional
        Start a ``LocalCluster`` of this many worker processes (one thread
        each, no dashboard, listening on 127.0.0.1 only), closed on exit.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``) to submit
        to instead; the cluster is left running. Its workers must be able to
        import otsil and to read the inputs and write the outputs (a shared
        file system). Exclusive with ``workers``.

    With neither, the tasks run here, one after another (:class:`SerialExecutor`).

    Raises
    ------
    ImportError
        If a cluster is asked for and ``distributed`` is not installed.
    ValueError
        If both are given, or ``workers`` is not a positive integer.
    """
    if workers is not None and scheduler is not None:
        raise ValueError(
            "give --workers (a local cluster) or --scheduler (an existing one), not both"
        )
    if workers is None and scheduler is None:
        yield SerialExecutor()
        return
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)):
        raise TypeError(f"workers must be an integer, got {workers!r}")
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    distributed = require_distributed()
    from dask import config as dask_config

    with contextlib.ExitStack() as stack:
        if scheduler is not None:
            client = stack.enter_context(distributed.Client(scheduler))
        else:
            # the Nanny writes its pre-spawn variables over ours; its default includes
            # MALLOC_TRIM_THRESHOLD_=65536, which hands every freed block above 64 KiB back
            # to the kernel: numpy's per-iteration arrays then page-fault back in each time,
            # and a morph in a worker costs about twice its serial CPU time, half of it system
            # time. Without it, glibc's own adaptive threshold holds, as in a serial run.
            # The sampling profiler is off too: nobody reads its samples here.
            spawn_env = {
                k: v
                for k, v in dask_config.get("distributed.nanny.pre-spawn-environ").items()
                if k != "MALLOC_TRIM_THRESHOLD_"
            }
            stack.enter_context(
                dask_config.set(
                    {
                        "distributed.nanny.pre-spawn-environ": spawn_env,
                        "distributed.worker.profile.enabled": False,
                    }
                )
            )
            with _environ(WORKER_ENVIRON):  # the workers inherit it at spawn
                cluster = stack.enter_context(
                    distributed.LocalCluster(
                        n_workers=workers,
                        threads_per_worker=1,
                        processes=True,  # the numerical code holds the GIL: threads would queue
                        host="127.0.0.1",
                        dashboard_address=None,  # no dashboard pages, but the scheduler
                        # still serves its health routes over HTTP, on 8787 unless told
                        # otherwise: a free port on loopback, so two runs never collide
                        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                        memory_limit=0,  # no limit, like a serial run: never killed for its size
                        # distributed's own warnings are about itself (a worker slow to exit after
                        # the work is done, under load); errors still show
                        silence_logs=logging.ERROR,
                    )
                )
            client = stack.enter_context(distributed.Client(cluster))
        yield DaskExecutor(client)


@contextlib.contextmanager
def _environ(values: dict[str, str]) -> Iterator[None]:
    """Set ``values`` in ``os.environ`` for the block, then restore it exactly.

    The Nanny also writes its own pre-spawn variables into this process's
    environment; restoring the whole mapping undoes that too.
    """
    saved = dict(os.environ)
    os.environ.update(values)
    try:
        yield
    finally:
        for key in set(os.environ) - set(saved):
            del os.environ[key]
        os.environ.update(saved)
