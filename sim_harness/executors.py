"""Where the harness's trials run: a local process pool (each runner's default), the
current process (`SerialExecutor`: tests, debugging), or a Dask cluster (`cluster`)."""

from __future__ import annotations

import multiprocessing
import os
import select
import threading
from collections.abc import Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from contextlib import contextmanager


def die_with(pid: int) -> None:
    """A worker's initializer: end this process (exit 1) when process `pid`, the harness
    that made the pool, ends, however it ends (killed too), so a killed run leaves no
    worker flying its queued missions into the run directory. (A worker's parent is the
    fork server, which outlives a killed harness.) Linux (pidfd); elsewhere a no-op."""
    if not hasattr(os, "pidfd_open"):
        return
    try:
        fd = os.pidfd_open(pid)
    except OSError:  # already gone
        os._exit(1)

    def watch() -> None:
        select.select([fd], [], [])  # readable once the process has ended
        os._exit(1)

    threading.Thread(target=watch, name="die-with-harness", daemon=True).start()


def process_pool(workers: int | None = None) -> ProcessPoolExecutor:
    """A local pool of `workers` processes (default: one per core) started by a fork server
    (a plain fork() of a process whose numba kernels already ran on OpenMP threads kills
    the child: 'fork() called from a process already using GNU OpenMP'); its workers end
    with the harness process (`die_with`)."""
    return ProcessPoolExecutor(workers or os.cpu_count() or 1,
                               mp_context=multiprocessing.get_context("forkserver"),
                               initializer=die_with, initargs=(os.getpid(),))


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
