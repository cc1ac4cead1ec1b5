"""The exact solver (CP-SAT), on grids built in code; every answer is re-checked by the
independent verifier, and its proofs against brute force on grids small enough to enumerate."""

from __future__ import annotations

import itertools
import signal
import time

import numpy as np
import pytest
from scipy import ndimage

from generator.partition_exact import solve_puzzle
from generator.puzzle import DIRECTION_NAMES, DisassemblyStep
from generator.verify import verify_puzzle

UP = DIRECTION_NAMES.index("+z")


def steps_of(directions) -> list[DisassemblyStep]:
    return [DisassemblyStep(piece=n + 1, direction=DIRECTION_NAMES[d]) for n, d in enumerate(directions)]


def assert_verified(result, filled: np.ndarray, pieces: int) -> None:
    assert result.status == "found"
    checks = verify_puzzle(result.labels, steps_of(result.directions), filled)
    assert all(c.ok for c in checks), [c for c in checks if not c.ok]
    assert set(np.unique(result.labels[filled])) == set(range(1, pieces + 1))
    assert len(result.directions) == pieces - 1


def test_finds_a_verified_puzzle_with_the_key_up() -> None:
    filled = np.ones((3, 3, 3), dtype=bool)
    result = solve_puzzle(filled, 4, UP, budget=20, time_limit=60)
    assert_verified(result, filled, 4)
    assert result.directions[0] == UP


def test_same_input_same_answer() -> None:
    filled = np.ones((3, 3, 4), dtype=bool)
    first = solve_puzzle(filled, 4, UP, budget=20, time_limit=60, seed=2)
    again = solve_puzzle(filled, 4, UP, budget=20, time_limit=60, seed=2)
    assert first.labels.tobytes() == again.labels.tobytes()
    assert first.directions == again.directions


def brute_force_exists(filled: np.ndarray, pieces: int) -> bool:
    """Is there any labelling of ``filled`` into ``pieces`` pieces, removed in order 1, 2, ... with the key
    sliding up, that the verifier accepts? Every labelling and every direction of the later pieces."""
    cells = np.argwhere(filled)
    for assignment in itertools.product(range(1, pieces + 1), repeat=len(cells)):
        if set(assignment) != set(range(1, pieces + 1)):
            continue
        labels = np.zeros(filled.shape, dtype=np.int64)
        labels[tuple(cells.T)] = assignment
        # Quick necessary tests first: the key slides up (nothing but the key above it), pieces connected.
        if ((labels > 1) & (np.cumsum(labels == 1, axis=2) > 0)).any():
            continue
        if any(ndimage.label(labels == p)[1] != 1 for p in range(1, pieces + 1)):
            continue
        for later in itertools.product(range(6), repeat=pieces - 2):
            if all(c.ok for c in verify_puzzle(labels, steps_of((UP, *later)), filled)):
                return True
    return False


def cross() -> np.ndarray:
    """A voxel with one arm on each of its six faces (7 voxels)."""
    filled = np.zeros((3, 3, 3), dtype=bool)
    filled[1, 1, :] = filled[1, :, 1] = filled[:, 1, 1] = True
    return filled


@pytest.mark.parametrize("filled", [np.ones((2, 2, 2), bool), np.ones((1, 3, 3), bool), cross()],
                         ids=["cube2", "plate3", "cross"])
def test_proofs_agree_with_brute_force(filled: np.ndarray) -> None:
    """Three pieces from shapes small enough to enumerate: the solver proves there is no puzzle, and
    trying every labelling with every direction finds none either."""
    assert solve_puzzle(filled, 3, UP, budget=20, time_limit=60).status == "infeasible"
    assert not brute_force_exists(filled, 3)


@pytest.mark.parametrize("shape", [(2, 2, 4), (2, 3, 3), (3, 3, 3)])
def test_smallest_blocks_with_three_pieces_are_found(shape) -> None:
    filled = np.ones(shape, dtype=bool)
    assert_verified(solve_puzzle(filled, 3, UP, budget=20, time_limit=60), filled, 3)


def test_a_signal_stops_the_search_at_once() -> None:
    """Ctrl-C, SIGTERM or the pipeline's time-limit alarm must not wait for the solver's budget: a signal
    stops the native search, and its Python handler runs as soon as the solver returns."""
    caught = []
    previous = signal.signal(signal.SIGALRM, lambda signum, frame: caught.append(signum))
    filled = np.ones((3, 3, 12), dtype=bool)   # 10 pieces: far more than a few seconds of search
    try:
        # Well after the model is built (about a second), while the solver searches.
        signal.setitimer(signal.ITIMER_REAL, 4.0)
        started = time.monotonic()
        result = solve_puzzle(filled, 10, UP, budget=120, time_limit=120)
        elapsed = time.monotonic() - started
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert caught == [signal.SIGALRM]
    assert result.status == "unknown"
    assert 4.0 <= elapsed < 15
