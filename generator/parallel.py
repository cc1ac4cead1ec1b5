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
* Forking after an OpenGL (EGL) context exists is not safe; the renderer forks before it opens any
  window (see :func:`interlock.show.render.render_all`).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

__all__ = ["default_jobs", "map_ordered"]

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
