"""interlock.parallel: results in input order, the same as one process, errors passed on."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from interlock.parallel import default_jobs, first_stop, map_ordered


def test_results_come_back_in_input_order_from_other_processes():
    items = list(range(40))
    results = map_ordered(lambda n: (n * n, os.getpid()), items, jobs=2)
    assert [r[0] for r in results] == [n * n for n in items]
    assert {r[1] for r in results} - {os.getpid()}  # the work ran in workers


def test_one_job_runs_here_and_equals_two():
    assert map_ordered(lambda n: os.getpid(), [1, 2, 3], jobs=1) == [os.getpid()] * 3
    assert map_ordered(str, range(7), jobs=1) == map_ordered(str, range(7), jobs=2) == [str(n) for n in range(7)]


def test_a_worker_error_is_raised_here():
    def fail_on_five(n: int) -> int:
        if n == 5:
            raise ValueError("five")
        return n

    with pytest.raises(ValueError, match="five"):
        map_ordered(fail_on_five, range(10), jobs=2)


def test_jobs_must_be_positive():
    with pytest.raises(ValueError, match="at least 1"):
        map_ordered(str, [1, 2], jobs=0)
    assert default_jobs() == max(1, os.cpu_count() or 1)


def test_a_failure_stops_the_queue_at_once(tmp_path):
    """After the first failure the queued items are dropped, not run to the end."""
    import time

    marks = tmp_path

    def work(n: int) -> int:
        if n == 0:
            raise RuntimeError("first")
        time.sleep(0.05)
        (marks / f"{n}").touch()
        return n

    with pytest.raises(RuntimeError, match="first"):
        map_ordered(work, range(200), jobs=2, chunks_per_job=100)
    assert len(list(marks.iterdir())) < 100


def test_make_and_write_options_refuse_a_jobs_below_one():
    from interlock.errors import BadInputError
    from interlock.options import MakeOptions, WriteOptions, check_make_options, check_write_options

    for jobs in (1, None):
        check_write_options(WriteOptions(jobs=jobs))
        check_make_options(MakeOptions(jobs=jobs))
    for bad in (0, -2, 1.5, True):
        with pytest.raises(BadInputError, match="jobs"):
            check_write_options(WriteOptions(jobs=bad))
        with pytest.raises(BadInputError, match="jobs"):
            check_make_options(MakeOptions(jobs=bad))


def _square_in_a_daemon(queue) -> None:
    queue.put(map_ordered(lambda x: x * x, list(range(5)), jobs=2))


def test_a_daemonic_process_runs_the_items_itself():
    """A multiprocessing pool worker (daemonic) may not fork children: the items run in it, same results."""
    import multiprocessing

    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    worker = context.Process(target=_square_in_a_daemon, args=(queue,), daemon=True)
    worker.start()
    assert queue.get(timeout=60) == [0, 1, 4, 9, 16]
    worker.join(timeout=60)
    assert worker.exitcode == 0


def _slow_even(index: int) -> tuple[bool, tuple[int, int]]:
    """Try ``index`` of a search: even tries are slow, tries 3 and up succeed (odd ones first, in time)."""
    import time

    if index % 2 == 0:
        time.sleep(0.3)
    return index >= 3, (index * index, os.getpid())


def test_first_stop_returns_the_lowest_stopping_try_like_a_serial_loop():
    serial = first_stop(_slow_even, jobs=1)
    index, (value, pid), earlier = first_stop(_slow_even, jobs=2)
    # Try 3 (odd: fast) ends before try 2 has reported, yet 3 is only returned after 0, 1, 2 failed; with
    # a stop at 2 it would have been 2, as in the serial loop.
    assert (index, value, [e[0] for e in earlier]) == (serial[0], serial[1][0], [e[0] for e in serial[2]])
    assert (index, value, [e[0] for e in earlier]) == (3, 9, [0, 1, 4])
    assert pid != os.getpid() and serial[1][1] == os.getpid()


def _stop_at_two(index: int) -> tuple[bool, int]:
    import time

    if index == 3:
        return True, 30   # a faster, higher try that must not win
    time.sleep(0.2)
    return index == 2, index


def test_first_stop_waits_for_a_lower_try_that_is_still_running():
    assert first_stop(_stop_at_two, jobs=2) == (2, 2, [0, 1]) == first_stop(_stop_at_two, jobs=1)


def test_first_stop_passes_on_an_error_of_the_lowest_try():
    def fail_on_one(index: int) -> tuple[bool, int]:
        if index == 1:
            raise ValueError("one")
        return index > 4, index

    with pytest.raises(ValueError, match="one"):
        first_stop(fail_on_one, jobs=2)
    with pytest.raises(ValueError, match="at least 1"):
        first_stop(fail_on_one, jobs=0)


def test_first_stop_starts_the_other_processes_only_after_the_stagger(tmp_path):
    def mark(index: int) -> tuple[bool, int]:
        import time

        (tmp_path / f"try{index}").write_text("ran")
        time.sleep(0.5 if index == 0 else 5.0)   # the second process is stopped in its first try
        return index == 0, index

    assert first_stop(mark, jobs=2, stagger=30.0) == (0, 0, [])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["try0"]
    assert first_stop(mark, jobs=2, stagger=0.0) == (0, 0, [])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["try0", "try1"]


def _fail_on_three(n: int) -> int:
    import time

    if n == 3:
        raise ValueError("three")
    time.sleep(0.01)
    return n


@pytest.mark.parametrize("fn", [_fail_on_three, lambda n: n * n], ids=["failed", "done"])
def test_nothing_is_left_running_when_map_ordered_ends(fn):
    """After map_ordered returns or raises, its workers are joined and no helper thread is left: a pool whose
    manager thread outlived an interrupt kept the interpreter from exiting (interrupted runs hung after their
    last line)."""
    import multiprocessing
    import threading

    threads = set(threading.enumerate())
    try:
        map_ordered(fn, range(60), jobs=2, chunks_per_job=10)
    except ValueError:
        pass
    assert set(threading.enumerate()) - threads == set()
    assert multiprocessing.active_children() == []


#: The tests that look at processes through /proc (the parent-death signal is Linux's too).
_LINUX = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc; the parent-death signal is Linux's")

#: A script whose two workers each leave a file named by their pid in argv[1] and then keep working.
_MAP_SCRIPT = """
import os, sys, time
from interlock.parallel import map_ordered

def work(n):
    open(os.path.join(sys.argv[1], str(os.getpid())), "w").close()
    time.sleep(0.05)
    return n

map_ordered(work, range(100000), jobs=2, chunks_per_job=5000)
"""
_SEARCH_SCRIPT = """
import os, sys, time
from interlock.parallel import first_stop

def one(index):
    open(os.path.join(sys.argv[1], str(os.getpid())), "w").close()
    time.sleep(600)   # a long restart of a search
    return False, index

first_stop(one, jobs=2)
"""


@_LINUX
@pytest.mark.parametrize("script", [_MAP_SCRIPT, _SEARCH_SCRIPT], ids=["map_ordered", "first_stop"])
def test_workers_end_when_their_parent_is_killed(tmp_path, script):
    """A killed run (SIGKILL: no clean-up runs) leaves no worker behind. Without the parent-death signal,
    map_ordered's workers waited on their pipes forever (each held the parent's end too) and first_stop's,
    which only write, ran their restart to its end (up to the time limit)."""
    import signal
    import subprocess
    import time

    marks = tmp_path / "pids"
    marks.mkdir()
    parent = subprocess.Popen([sys.executable, "-c", script, str(marks)])
    end = time.monotonic() + 60
    while len(list(marks.iterdir())) < 2 and time.monotonic() < end:
        time.sleep(0.05)
    workers = [int(p.name) for p in marks.iterdir()]
    assert len(workers) == 2, "the two workers did not start"
    parent.send_signal(signal.SIGKILL)
    parent.wait(timeout=60)
    end = time.monotonic() + 30
    while any(map(_alive, workers)) and time.monotonic() < end:
        time.sleep(0.1)
    left = [pid for pid in workers if _alive(pid)]
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, f"workers {left} outlived their killed parent"


def _alive(pid: int) -> bool:
    """Is process ``pid`` running (not gone, not a zombie)?"""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"
