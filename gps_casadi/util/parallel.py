"""One parallel map for independent problems: in this process, a local process pool, or Dask.

``make_executor(workers, scheduler)`` returns an object with ``map(fn, items, progress)`` that
preserves order, and ``background(fn, item)``: one task on a spare local worker while the caller
goes on (a Future), or None where there is none (then the caller runs it itself); background
tasks run one at a time, in the order given, so they occupy one core; ``fn`` must be a
module-level function and every item picklable. Nothing else
in the code knows which executor runs the work. Items carry *contents*, never paths into the
caller's file system, so a worker on another machine, in another directory, computes the same
bits as the local pool (per-process caches, such as the SCP layer's problem contexts, are keyed
by content).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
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

    def background(self, fn: Callable, item: Any) -> Future | None:
        """No core to spare in this process: the caller runs ``fn(item)`` itself, in order."""
        return None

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
        self.pool = ProcessPoolExecutor(
            self.workers, mp_context=mp.get_context("spawn"), initializer=die_with_parent, initargs=(os.getpid(),)
        )
        # the background lane: one thread hands its tasks to the pool one at a time, so two
        # background tasks never take two cores from the caller's own phase
        self._lane = ThreadPoolExecutor(1, thread_name_prefix="gps-casadi-background")

    def map(self, fn: Callable, items: Sequence, progress: Callable[[int], None] | None = None) -> list:
        futures = [self.pool.submit(_run_chunk, fn, list(chunk)) for chunk in _chunks(items, self.workers)]
        try:
            return _collect(futures, progress)
        except KeyboardInterrupt:
            self.abort()
            raise

    def background(self, fn: Callable, item: Any) -> Future | None:
        """``fn(item)`` on one of the pool's workers while the caller goes on (its ``result()``
        waits for it and raises what ``fn`` raised); None with one worker. For work that would
        leave a core idle otherwise: the caller's own single-threaded phase on another core.
        Background tasks run one after another in the order given (one core, not one each)."""
        return self._lane.submit(self._on_a_worker, fn, item) if self.workers > 1 else None

    def _on_a_worker(self, fn: Callable, item: Any) -> Any:
        return self.pool.submit(fn, item).result()

    def abort(self) -> None:
        """Stop now (SIGINT): the workers are terminated, not waited for (``close`` would wait for
        every running chunk, minutes of PTR)."""
        self._lane.shutdown(wait=False, cancel_futures=True)
        for proc in list(getattr(self.pool, "_processes", {}).values()):  # the pool keeps no public list
            proc.terminate()
        self.pool.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        self._lane.shutdown(wait=False, cancel_futures=True)  # queued tasks dropped; a running one ends with the pool
        self.pool.shutdown(wait=True, cancel_futures=True)


PARENT_POLL_S = 0.5  # how soon an orphaned worker notices (each worker holds ~300 MB)


def die_with_parent(parent_pid: int) -> None:
    """Worker initializer: exit as soon as the parent is gone.

    A pool's workers outlive a parent killed by SIGKILL (no shutdown runs), each holding its
    memory and a core. A daemon thread polls ``os.getppid()``: when the parent dies the worker
    is re-parented (to init or a subreaper), so its parent pid changes, and it exits at once.
    (Polling rather than prctl(PR_SET_PDEATHSIG), which fires when the *thread* that spawned
    the worker ends, and a pool may spawn from a helper thread.)
    """

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)  # no cleanup: the parent that would read the results is gone

    threading.Thread(target=watch, name="gps-casadi-parent-watch", daemon=True).start()


SCHEDULER_TIMEOUT_S = 5.0  # Dask's own limit on opening the connection (a closed port)
# The whole handshake: a port that accepts and never answers made Dask's Client wait forever
HANDSHAKE_TIMEOUT_S = 10.0


class DaskExecutor:
    """A Dask distributed cluster at ``address`` (``tcp://host:port``), or a given Client."""

    def __init__(self, address: str | None = None, client: Any = None):
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover
            from ..errors import InputError

            raise InputError("the Dask executor needs the optional extra: pip install 'gps-casadi[dask]'") from exc
        self._own_client = client is None  # a client we opened is ours to close
        if client is None:
            self.client, self.workers = _connect(Client, address)
        else:
            self.client, self.workers = client, max(1, sum(client.nthreads().values()))

    def map(self, fn: Callable, items: Sequence, progress: Callable[[int], None] | None = None) -> list:
        chunks = [list(c) for c in _chunks(items, self.workers)]
        futures = self.client.map(_run_chunk, [fn] * len(chunks), chunks, pure=False)
        return _collect(futures, progress)

    def background(self, fn: Callable, item: Any) -> Future | None:
        """None: a cluster's work goes through :meth:`map`; the caller runs ``fn(item)`` itself."""
        return None

    def close(self) -> None:
        if self._own_client:
            self.client.close()


def _connect(client_cls: Any, address: str | None) -> tuple[Any, int]:
    """A Client of the scheduler at ``address`` and its worker threads, or one line saying it
    cannot be reached: a closed port within :data:`SCHEDULER_TIMEOUT_S` (Dask's default waits
    30 s, then raises with a traceback), a port that accepts but never completes Dask's
    handshake within :data:`HANDSHAKE_TIMEOUT_S`.

    The handshake runs in a daemon thread, waited for with a timeout: Dask's ``timeout`` covers
    opening the connection only, and a thread that never returns must not keep the process
    alive once the command has given up."""
    from ..errors import InputError

    box: dict[str, Any] = {}

    def handshake() -> None:
        try:
            client = client_cls(address, timeout=SCHEDULER_TIMEOUT_S)
            box["result"] = (client, max(1, sum(client.nthreads().values())))
        except BaseException as exc:  # noqa: BLE001 - handed to the waiting thread below
            box["error"] = exc

    thread = threading.Thread(target=handshake, name="gps-casadi-dask-connect", daemon=True)
    thread.start()
    thread.join(HANDSHAKE_TIMEOUT_S)
    if thread.is_alive():
        raise InputError(
            f"--scheduler {address}: accepted the connection but did not answer as a Dask scheduler within "
            f"{HANDSHAKE_TIMEOUT_S:g} s"
        )
    exc = box.get("error")
    if isinstance(exc, (OSError, TimeoutError, ValueError)):
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        raise InputError(
            f"--scheduler {address}: cannot reach a Dask scheduler within {SCHEDULER_TIMEOUT_S:g} s ({reason})"
        ) from None
    if exc is not None:
        raise exc
    return box["result"]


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
        yield items[i : i + size]


def make_executor(workers: int = 0, scheduler: str | None = None) -> SerialExecutor | LocalExecutor | DaskExecutor:
    if scheduler:
        return DaskExecutor(scheduler)
    n = workers or os.cpu_count() or 1
    return SerialExecutor() if n == 1 else LocalExecutor(n)
