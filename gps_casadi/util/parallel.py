"""One parallel map for independent problems: in this process, a local process pool, or Dask.

``make_executor(workers, scheduler)`` returns an object with ``map(fn, items, progress)`` that
preserves order; ``fn`` must be a module-level function and every item picklable. Nothing else
in the code knows which executor runs the work. Items carry *contents*, never paths into the
caller's file system, so a worker on another machine, in another directory, computes the same
bits as the local pool (per-process caches, such as the SCP layer's problem contexts, are keyed
by content).
"""
from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

class SerialExecutor:
    """Runs everything in this process (workers = 1): simplest to debug and profile."""

    workers = 1

    def map(self, fn: Callable, items: Sequence, progress: Callable[[int], None] | None = None) -> list:
        out = []
        for it in items:
            out.append(fn(it))
            if progress:
                progress(1)
        return out

    def close(self) -> None:
        pass


class LocalExecutor:
    """A process pool over all cores (spawned processes: safe with torch and loaded C libraries)."""

    def __init__(self, workers: int = 0):
        self.workers = workers or os.cpu_count() or 1
        # Children inherit the environment before any library starts its thread pools: one
        # thread each (BLAS, OpenMP), since the pool already occupies every core.
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")
        self.pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"))

    def map(self, fn: Callable, items: Sequence, progress: Callable[[int], None] | None = None) -> list:
        futures = [self.pool.submit(_run_chunk, fn, list(chunk)) for chunk in _chunks(items, self.workers)]
        return _collect(futures, progress)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class DaskExecutor:
    """A Dask distributed cluster at ``address`` (``tcp://host:port``), or a given Client."""

    def __init__(self, address: str | None = None, client: Any = None):
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover
            from ..errors import InputError

            raise InputError("the Dask executor needs the optional extra: pip install 'gps-casadi[dask]'") from exc
        self._own_client = client is None  # a client we opened is ours to close
        self.client = client or Client(address)
        self.workers = max(1, sum(self.client.nthreads().values()))

    def map(self, fn: Callable, items: Sequence, progress: Callable[[int], None] | None = None) -> list:
        chunks = [list(c) for c in _chunks(items, self.workers)]
        futures = self.client.map(_run_chunk, [fn] * len(chunks), chunks, pure=False)
        return _collect(futures, progress)

    def close(self) -> None:
        if self._own_client:
            self.client.close()


def _collect(futures: Sequence, progress: Callable[[int], None] | None) -> list:
    """Results of chunk futures in submission order, reporting progress as chunks finish in order."""
    out: list = []
    for f in futures:
        res = f.result()
        out.extend(res)
        if progress:
            progress(len(res))
    return out


def _run_chunk(fn: Callable, chunk: list) -> list:
    return [fn(it) for it in chunk]


def _chunks(items: Sequence, workers: int) -> Iterable[Sequence]:
    """Small chunks (about 8 per worker) balance load while amortizing the inter-process call."""
    n = len(items)
    size = max(1, min(16, n // (8 * max(1, workers)) or 1))
    for i in range(0, n, size):
        yield items[i:i + size]


def make_executor(workers: int = 0, scheduler: str | None = None) -> SerialExecutor | LocalExecutor | DaskExecutor:
    if scheduler:
        return DaskExecutor(scheduler)
    n = workers or os.cpu_count() or 1
    return SerialExecutor() if n == 1 else LocalExecutor(n)
