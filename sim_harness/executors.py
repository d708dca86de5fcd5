"""Where the harness's trials run: a local process pool (each runner's default), the
current process (`SerialExecutor`: tests, debugging), or a Dask cluster (`cluster`)."""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from contextlib import contextmanager


def process_pool(workers: int | None = None) -> ProcessPoolExecutor:
    """A local pool of `workers` processes (default: one per core) started by a fork server:
    a plain fork() of a process whose numba kernels already ran on OpenMP threads kills the
    child ('fork() called from a process already using GNU OpenMP')."""
    return ProcessPoolExecutor(workers or os.cpu_count() or 1,
                               mp_context=multiprocessing.get_context("forkserver"))


class SerialExecutor(Executor):
    """Runs each submission at once, in this process."""

    def submit(self, fn, /, *args, **kwargs) -> Future:
        f: Future = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except Exception as exc:  # like a pool: the error is the future's
            f.set_exception(exc)
        return f


@contextmanager
def cluster(scheduler: str | None) -> Iterator[Executor | None]:
    """The `concurrent.futures` executor of the Dask cluster at `scheduler`
    ('tcp://HOST:8786'; needs dask[distributed]), or None for the caller's local pool."""
    if not scheduler:
        yield None
        return
    from distributed import Client

    with Client(scheduler) as client:
        yield client.get_executor()
