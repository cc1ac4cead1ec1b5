"""Per-item work on several processes, results in input order: the one place the package forks.

Design notes:

* ``fork`` workers (daemonic ``multiprocessing`` processes, one pipe each): a worker starts with the parent's
  memory, so the function and the items are never pickled, only a range of item indices goes out and its
  results come back. The parent hands the next range to whichever worker reports, and keeps the results in
  input order, so a caller that writes them in that order writes the same bytes as a serial run; callers
  keep every item's work independent of which process does it (no shared counters, no state carried from
  one item to the next).
* ``jobs=1``, a single item, a platform without fork, or a daemonic process (a ``multiprocessing`` pool
  worker, which may not have children) runs the items in this process, the same calls in the same order.
* Workers ignore Ctrl-C and take SIGTERM's default action: the parent alone turns an interrupt (or a
  failed item) into an exception; it then terminates and joins the workers, so an interrupted run stops at
  once instead of finishing the queue. (No ``concurrent.futures`` pool: on Python 3.11 its
  ``shutdown(wait=False)`` forgets its processes, so none was terminated, and the interpreter's exit joined a
  worker still waiting for a task: an interrupted run printed its line and then hung.) A worker also dies
  with its parent, however the parent ends (SIGKILL included): see :func:`_worker_init`.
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
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

__all__ = ["WorkerTraceback", "default_jobs", "first_stop", "map_ordered"]

T = TypeVar("T")
R = TypeVar("R")

#: The function and items of the running :func:`map_ordered`, inherited by the forked workers.
_TASK: tuple[Callable[[Any], Any], Sequence[Any]] | None = None


def default_jobs() -> int:
    """How many processes per-item work uses by default: every core (``os.cpu_count()``)."""
    return max(1, os.cpu_count() or 1)


#: Linux's prctl option that sends the calling process a signal when its parent ends (<linux/prctl.h>).
_PR_SET_PDEATHSIG = 1


def _worker_init(parent: int) -> None:
    """A worker ignores Ctrl-C, takes SIGTERM's default action, and dies with its parent (pid ``parent``): on
    Linux the kernel sends it SIGKILL when the parent ends, however it ends (a killed run must not leave a
    search burning a core until its time limit). Elsewhere the pipes show the end (map_ordered), or the next
    report fails (first_stop)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:   # the parent ended before the request took effect
        os._exit(0)


class WorkerTraceback(Exception):
    """The traceback of an error raised in a worker of :func:`map_ordered`, attached as its ``__cause__``."""

    def __str__(self) -> str:
        return "\n" + str(self.args[0]) if self.args else ""


def _serve(conn: Any, parent_ends: list[Any], parent: int) -> None:
    """Worker of :func:`map_ordered`: runs the ranges of items the parent sends until it sends None, and sends
    back ``(True, results)`` or ``(False, error)`` for each. ``parent_ends`` are the parent's ends of the pipes
    open at the fork, this worker's among them: closed here, so that the worker reads the end of its pipe
    (and exits) once the parent is gone, whatever stopped the parent."""
    _worker_init(parent)
    for end in parent_ends:
        end.close()
    assert _TASK is not None, "map_ordered's task is missing in the worker"
    fn, items = _TASK
    try:
        while (task := conn.recv()) is not None:
            start, stop = task
            try:
                conn.send((True, [fn(items[n]) for n in range(start, stop)]))
            except BaseException as error:  # reported to the parent, which raises it
                where = traceback.format_exc()
                try:
                    conn.send((False, (error, where)))
                except Exception:  # noqa: BLE001 - the error itself does not pickle
                    conn.send((False, (RuntimeError(f"{type(error).__name__}: {error}"), where)))
                break
    except (EOFError, OSError):
        pass  # the parent is gone or stopped this worker
    finally:
        conn.close()
        os._exit(0)


def map_ordered(fn: Callable[[T], R], items: Sequence[T], jobs: int | None = None,
                chunks_per_job: int = 4) -> list[R]:
    """``[fn(item) for item in items]``, computed on up to ``jobs`` forked processes.

    Parameters: ``fn`` any callable (it is not pickled; a lambda is fine); ``items`` a sequence (not
    pickled either); ``jobs`` the number of processes (None: :func:`default_jobs`; 1: this process);
    ``chunks_per_job`` how many batches each process gets (more balances uneven items better).
    Returns the results in input order; each must pickle. Raises whatever ``fn`` raised for the first
    failing item in input order (the workers are stopped first), RuntimeError when a worker died without
    a result, and ValueError for ``jobs`` below 1.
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
    size = max(1, -(-len(items) // (workers * max(1, chunks_per_job))))
    ranges = [(start, min(start + size, len(items))) for start in range(0, len(items), size)]
    context = multiprocessing.get_context("fork")
    done: list[list[R] | None] = [None] * len(ranges)
    failed: dict[int, BaseException] = {}
    running: dict[Any, int] = {}   # pipe -> the range its worker is on
    processes = []
    completed = False
    _TASK = (fn, items)
    try:
        for _ in range(min(workers, len(ranges))):
            parent, child = context.Pipe()
            process = context.Process(target=_serve, args=(child, [parent, *running], os.getpid()),
                                      daemon=True)
            processes.append(process)
            running[parent] = len(running)
            process.start()
            child.close()
            parent.send(ranges[running[parent]])
        following = len(running)
        while running:
            for conn in multiprocessing.connection.wait(list(running)):
                index = running.pop(conn)
                try:
                    ok, value = conn.recv()
                except EOFError:
                    raise RuntimeError(f"a worker ended without the results of items {ranges[index]}") from None
                if not ok:
                    error, where = value
                    error.__cause__ = WorkerTraceback(where)   # shown under the error with --debug
                    failed[index] = error   # the worker has ended
                    conn.close()
                    continue
                done[index] = value
                if not failed and following < len(ranges):
                    running[conn] = following
                    conn.send(ranges[following])
                    following += 1
                else:
                    try:
                        conn.send(None)
                    except OSError:
                        pass  # the worker has died since it reported: nothing of it is needed any more
                    conn.close()
            if failed:
                # The first failure in input order: every lower range has been handed out already; wait
                # only for those still running, then stop the rest.
                lowest = min(failed)
                if all(index > lowest for index in running.values()):
                    raise failed[lowest]
        completed = True
    finally:
        _TASK = None
        for process in processes:
            if process.pid is None:
                continue   # interrupted before it started
            if not completed and process.is_alive():
                process.terminate()   # a failure or an interrupt: stop the rest of the queue now
            process.join()
        for conn in running:
            conn.close()
    return [result for chunk in done for result in chunk]


def _try_loop(fn: Callable[[int], tuple[bool, Any]], first: int, step: int, conn: Any, parent: int) -> None:
    """Worker of :func:`first_stop`: tries first, first + step, ... until one ends the sequence."""
    _worker_init(parent)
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
        process = context.Process(target=_try_loop, args=(fn, len(workers), jobs, send, os.getpid()),
                                  daemon=True)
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
