"""Where a study's simulations run: a local process pool, or a Dask distributed cluster.

Both run one simulation per worker process at a time (a simulation is single-threaded numpy, so
more than one per process would only contend for the same core) and yield results as they
finish, so the caller submits each trajectory while the others are still simulating.

The local pool starts its workers with ``spawn``: the calling process may be running threads
(the embedded pipeline's consumer, a progress bar, a test's web server) and forking those is
unsafe. With Dask, ``--dask-address`` joins an existing scheduler; without it a
``LocalCluster`` of worker processes on 127.0.0.1 is started and stopped with the executor.
Workers write trajectories into the study's out directory, so on a remote cluster that
directory must be on a filesystem the workers share.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, Protocol

from wavebench.core.errors import InvalidInput

#: Names of the executors, as ``--executor`` spells them.
EXECUTORS = ("local", "dask")


class Executor(Protocol):
    """Runs ``fn(*args)`` for each job and yields ``(index, result)`` in completion order."""

    name: str
    workers: int

    def run(self, fn: Callable[..., Any], jobs: Sequence[tuple]) -> Iterator[tuple[int, Any]]: ...

    def close(self) -> None: ...


def default_workers() -> int:
    """Worker processes that use every core of this machine."""
    return max(1, os.cpu_count() or 1)


class LocalExecutor:
    """A pool of ``workers`` spawned processes on this machine.

    Args:
        workers: number of worker processes; every core when None.
    """

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or default_workers()
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        self._pool: ProcessPoolExecutor | None = None

    def run(self, fn: Callable[..., Any], jobs: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        if not jobs:
            return
        if self._pool is None:
            # Never more processes than jobs: each spawned worker costs an interpreter start.
            self._pool = ProcessPoolExecutor(max_workers=min(self.workers, len(jobs)),
                                             mp_context=multiprocessing.get_context("spawn"))
        futures: dict[Future, int] = {self._pool.submit(fn, *args): i for i, args in enumerate(jobs)}
        try:
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    yield futures[fut], fut.result()
        finally:
            for fut in futures:
                fut.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class DaskExecutor:
    """Simulations as tasks of a Dask distributed cluster.

    Args:
        address: scheduler address (``tcp://host:8786``) of an existing cluster; None starts a
            ``LocalCluster`` of ``workers`` processes bound to 127.0.0.1.
        workers: worker processes of the local cluster (ignored with ``address``); every core when None.
    """

    name = "dask"

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        # dask.distributed takes ~1 s to import; only the dask executor needs it.
        try:
            from distributed import Client, LocalCluster  # ~1 s to import, the dask executor only
        except ModuleNotFoundError:
            raise InvalidInput("the dask executor needs dask.distributed: pip install 'wavebench[study]'") from None

        self.address = address
        self._cluster = None
        if address is None:
            n = workers or default_workers()
            if n < 1:
                raise ValueError(f"workers must be >= 1, got {n}")
            self._cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                         dashboard_address=None, silence_logs=logging.ERROR)
            self._client = Client(self._cluster)
        else:
            self._client = Client(address, timeout="30s")
        self.workers = len(self._client.scheduler_info().get("workers", {})) or (workers or 1)

    def run(self, fn: Callable[..., Any], jobs: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        # dask.distributed: see __init__.
        from distributed import as_completed

        if not jobs:
            return
        # pure=False: a simulation writes a file, so Dask must run it even when asked twice.
        futures = {self._client.submit(fn, *args, pure=False): i for i, args in enumerate(jobs)}
        try:
            for fut in as_completed(list(futures)):
                yield futures[fut], fut.result()
        finally:
            self._client.cancel(list(futures))

    def close(self) -> None:
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()

    def __enter__(self) -> DaskExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_executor(kind: str, workers: int | None = None, dask_address: str | None = None) -> Executor:
    """The executor named ``kind`` (``local`` or ``dask``).

    Raises:
        ValueError: an unknown kind, or ``dask_address`` with the local executor.
    """
    if kind == "local":
        if dask_address:
            raise ValueError("--dask-address needs --executor dask")
        return LocalExecutor(workers)
    if kind == "dask":
        return DaskExecutor(dask_address, workers)
    raise ValueError(f"unknown executor {kind!r}; use one of {', '.join(EXECUTORS)}")
