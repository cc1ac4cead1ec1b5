"""Per-item work on several processes, results in input order: the one place the package forks.

Design notes:

* ``fork`` workers (``concurrent.futures.ProcessPoolExecutor`` with the fork context): a worker starts with
  the parent's memory, so the function and the items are never pickled, only the item's index goes out
  and the result comes back. Results come back in input order, so a caller that writes them in that
  order writes the same bytes as a serial run; callers keep every item's work independent of which
  process does it (no shared counters, no state carried from one item to the next).
* ``jobs=1``, a single item, a platform without fork, or a daemonic process (a ``multiprocessing`` pool
  worker, which may not have children) runs the items in this process, the same calls in the same order.
* Workers ignore Ctrl-C and take SIGTERM's default action: the parent alone turns an interrupt (or a
  failed item) into an exception; it then cancels the queued items and terminates the workers, so an
  interrupted run stops at once instead of finishing the queue.
* :func:`first_stop` runs an open-ended sequence of tries (restarts of a search) instead of a list: try i
  always runs on worker i mod jobs, each worker takes its tries in increasing order, and the caller gets
  the lowest-numbered try that ends the sequence, only once every lower try has reported; so it is the
  try a serial loop would have stopped at, whichever worker is faster.
* Forking after an OpenGL (EGL) context exists is not safe; the renderer forks before it opens any
  window (see :func:`interlock.show.render.render_all`).
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import signal
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

__all__ = ["default_jobs", "first_stop", "map_ordered"]

T = TypeVar("T")
R = TypeVar("R")

#: The function and items of the running :func:`map_ordered`, inherited by the forked workers.
_TASK: tuple[Callable[[Any], Any], Sequence[Any]] | None = None


def default_jobs() -> int:
    """How many processes per-item work uses by default: every core (``os.cpu_count()``)."""
    return max(1, os.cpu_count() or 1)


def _worker_init() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _run(index: int) -> Any:
    assert _TASK is not None, "map_ordered's task is missing in the worker"
    fn, items = _TASK
    return fn(items[index])


def map_ordered(fn: Callable[[T], R], items: Sequence[T], jobs: int | None = None,
                chunks_per_job: int = 4) -> list[R]:
    """``[fn(item) for item in items]``, computed on up to ``jobs`` forked processes.

    Parameters: ``fn`` any callable (it is not pickled; a lambda is fine); ``items`` a sequence (not
    pickled either); ``jobs`` the number of processes (None: :func:`default_jobs`; 1: this process);
    ``chunks_per_job`` how many batches each process gets (more balances uneven items better).
    Returns the results in input order; each must pickle. Raises whatever ``fn`` raised for the first
    failing item in input order (the pool is shut down first), and ValueError for ``jobs`` below 1.
    """
    global _TASK
    items = list(items)
    jobs = default_jobs() if jobs is None else int(jobs)
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, not {jobs}")
    workers = min(jobs, len(items))
    if (workers <= 1 or "fork" not in multiprocessing.get_all_start_methods() or _TASK is not None
            or multiprocessing.current_process().daemon):
        return [fn(item) for item in items]
    chunk = max(1, -(-len(items) // (workers * max(1, chunks_per_job))))
    _TASK = (fn, items)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork"),
                               initializer=_worker_init)
    try:
        results = list(pool.map(_run, range(len(items)), chunksize=chunk))
    except BaseException:
        # an item failed, or Ctrl-C / SIGTERM: drop the queued items and stop the workers now, rather
        # than let the pool's normal shutdown run everything still queued
        pool.shutdown(wait=False, cancel_futures=True)
        for process in list((getattr(pool, "_processes", None) or {}).values()):
            process.terminate()
        raise
    finally:
        _TASK = None
    pool.shutdown(wait=True)
    return results


def _try_loop(fn: Callable[[int], tuple[bool, Any]], first: int, step: int, conn: Any) -> None:
    """Worker of :func:`first_stop`: tries first, first + step, ... until one ends the sequence."""
    _worker_init()
    index = first
    try:
        while True:
            stop, value = fn(index)
            conn.send((index, stop, value))
            if stop:
                break
            index += step
    except BaseException as error:  # reported to the parent, which raises it
        conn.send((index, None, error))
    finally:
        conn.close()
        os._exit(0)


def first_stop(fn: Callable[[int], tuple[bool, R]], jobs: int | None = None,
               stagger: float = 0.0) -> tuple[int, R, list[R]]:
    """Call ``fn(0)``, ``fn(1)``, ... until one returns ``(True, value)``, on up to ``jobs`` forked processes.

    ``fn(i)`` returns ``(stop, value)``; ``stop`` ends the sequence. Returns ``(i, value, earlier)`` for the
    lowest ``i`` that stops, with ``earlier`` the values of tries 0 .. i-1 in order: the same as the serial
    loop (``jobs=1``, no fork, or a daemonic process), whichever process finishes first, provided each
    ``fn(i)`` depends on ``i`` alone. The other processes start only when try 0 has not stopped within
    ``stagger`` seconds (quick sequences then do not compete with themselves on a busy machine); tries
    above ``i`` that were running are stopped. Values must pickle. Raises whatever ``fn`` raised for the
    lowest failing try (if no lower try stopped first).
    """
    jobs = default_jobs() if jobs is None else int(jobs)
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, not {jobs}")
    earlier: list[R] = []
    if (jobs == 1 or "fork" not in multiprocessing.get_all_start_methods() or _TASK is not None
            or multiprocessing.current_process().daemon):
        index = 0
        while True:
            stop, value = fn(index)
            if stop:
                return index, value, earlier
            earlier.append(value)
            index += 1
    context = multiprocessing.get_context("fork")
    workers: list[tuple[Any, Any]] = []

    def start() -> None:
        receive, send = context.Pipe(duplex=False)
        process = context.Process(target=_try_loop, args=(fn, len(workers), jobs, send), daemon=True)
        process.start()
        send.close()
        workers.append((process, receive))

    reported: dict[int, tuple[bool | None, Any]] = {}
    try:
        start()
        started = time.monotonic()
        index = 0
        while True:
            while index in reported:
                stop, value = reported.pop(index)
                if stop is None:
                    raise value
                if stop:
                    return index, value, earlier
                earlier.append(value)
                index += 1
            if len(workers) < jobs:
                wait = stagger - (time.monotonic() - started)
                if index > 0 or wait <= 0 or not workers[0][1].poll(wait):
                    while len(workers) < jobs:
                        start()
            receive = workers[index % jobs][1]
            try:
                got, stop, value = receive.recv()
            except EOFError:
                raise RuntimeError(f"worker of try {index} ended without a result") from None
            reported[got] = (stop, value)
    finally:
        for process, receive in workers:
            if process.is_alive():
                process.terminate()
            process.join()
            receive.close()
