"""The exact solver (CP-SAT), on grids built in code; every answer is re-checked by the
independent verifier, and its proofs against brute force on grids small enough to enumerate."""

from __future__ import annotations

import functools
import itertools
import signal
import time

import numpy as np
import pytest
from conftest import shared_model
from scipy import ndimage

from interlock.core import partition_exact as exact_module
from interlock.core.load import load_mesh
from interlock.core.partition import PartitionOptions, _Partitioner, partition
from interlock.core.partition_exact import extend_puzzle, reach_by_extension, solve_puzzle
from interlock.core.verify import verify_puzzle
from interlock.core.voxelize import voxelize
from interlock.errors import UnreachableError
from interlock.puzzle import DIRECTION_NAMES, DisassemblyStep, VoxelGrid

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


def merged_from(labels: np.ndarray, directions: tuple[int, ...], first: int) -> tuple[np.ndarray, tuple[int, ...]]:
    """The puzzle with pieces ``first``..K merged into one last piece ``first`` (ids are 1-based)."""
    return np.where(labels >= first, first, labels), directions[:first - 1]


def _exact_puzzle(shape: tuple[int, int, int], pieces: int, seed: int = 0):
    filled = np.ones(shape, dtype=bool)
    result = solve_puzzle(filled, pieces, UP, budget=30, time_limit=60, seed=seed)
    assert result.status == "found"
    return result.labels, result.directions, filled


def _grown_puzzle(n: int, pieces: int):
    filled = np.ones((n, n, n), dtype=bool)
    grid = VoxelGrid(filled=filled, pitch=1.0, origin=np.zeros(3), mesh_volume=float(filled.sum()))
    puzzle = partition(grid, PartitionOptions(pieces=pieces, time_limit=60))
    directions = tuple(DIRECTION_NAMES.index(step.direction) for step in puzzle.disassembly)
    return puzzle.labels, directions, filled


@pytest.mark.parametrize("make", [lambda: _exact_puzzle((3, 3, 4), 5), lambda: _exact_puzzle((3, 3, 5), 6, seed=3),
                                  lambda: _grown_puzzle(4, 7), lambda: _grown_puzzle(5, 9)],
                         ids=["exact-334-5", "exact-335-6", "grown-4-7", "grown-5-9"])
def test_a_puzzle_of_k_pieces_holds_one_of_m_or_m_plus_one_pieces(make) -> None:
    """Why a proof for 6 and 7 pieces rules out every larger count. In a K-piece puzzle, stage m has
    K - m + 1 >= 3 pieces when K >= m + 2, so its blocking graphs are strongly connected (then pieces
    m..K touch as one solid) or are so without its key (then pieces m+1..K do). Merging that solid into
    one last piece keeps every earlier stage interlocking (contracting nodes keeps a graph strongly
    connected) and every slide free: an m- or (m+1)-piece puzzle of the same voxels and key."""
    labels, directions, filled = make()
    count = int(labels.max())
    for m in range(3, count - 1):
        candidates = [merged_from(labels, directions, m), merged_from(labels, directions, m + 1)]
        assert any(all(c.ok for c in verify_puzzle(merged, steps_of(steps), filled))
                   for merged, steps in candidates), (count, m)


@pytest.mark.shared
def test_the_knight_at_12_voxels_has_no_puzzle_of_6_or_more_pieces() -> None:
    """The corpus run proves that the knight at --size 120 --voxels 12 (58 voxels) has no 6-piece puzzle
    with the key up; this proves it for 7. By the merging argument above no puzzle of 8 or more pieces
    exists either, which is why the corpus run at 10 pieces must end with exit 3."""
    grid = voxelize(load_mesh(shared_model("wt_organic_knight.off"), size=120).mesh, voxels=12)
    assert grid.count == 58
    assert solve_puzzle(grid.filled, 7, UP, budget=600, time_limit=1200).status == "infeasible"


def test_strong_connectivity_literal_is_exact() -> None:
    """The parent-tree encoding of strong connectivity admits its literal exactly when the graph is
    strongly connected: every digraph on 3 nodes and random ones on 4 and 5, edges fixed, against
    scipy's strongly connected components."""
    from ortools.sat.python import cp_model
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    from interlock.core.partition_exact import _PuzzleModel

    rng = np.random.default_rng(7)
    graphs = [np.array(bits).reshape(3, 3) for bits in itertools.product((0, 1), repeat=9)]
    graphs += [rng.random((n, n)) < rng.uniform(0.2, 0.7) for n in (4, 5) for _ in range(60)]
    admitted = 0
    for adjacency in graphs:
        n = len(adjacency)
        adjacency = np.asarray(adjacency, dtype=bool) & ~np.eye(n, dtype=bool)
        model = cp_model.CpModel()
        stub = type("Stub", (), {})()
        stub.model = model
        edges = {}
        for i in range(n):
            for j in range(n):
                if i != j:
                    edges[(i, j)] = model.NewConstant(int(adjacency[i, j]))
        stub.blocks = [edges]
        literal = _PuzzleModel._strongly_connected(stub, 0, list(range(n)))
        strong = connected_components(csr_matrix(adjacency), directed=True, connection="strong")[0] == 1
        if literal is False:
            assert not strong
            continue
        model.Add(literal == 1)
        solver = cp_model.CpSolver()
        solver.parameters.num_workers = 1
        feasible = solver.Solve(model) in (cp_model.OPTIMAL, cp_model.FEASIBLE)
        assert feasible == strong, adjacency.astype(int)
        admitted += feasible
    assert 0 < admitted < len(graphs)


def _verified(labels: np.ndarray, directions, filled: np.ndarray, pieces: int) -> None:
    checks = verify_puzzle(labels, steps_of(directions), filled)
    assert all(c.ok for c in checks), [c for c in checks if not c.ok]
    assert set(np.unique(labels[filled])) == set(range(1, pieces + 1))


def _five_on_334():
    """A 5-piece puzzle of the 3x3x4 block, and the 4- and 3-piece puzzles made by merging its last
    pieces (each checked by the verifier), so that one more piece is known to exist."""
    filled = np.ones((3, 3, 4), dtype=bool)
    five = solve_puzzle(filled, 5, UP, budget=30, time_limit=90)
    assert_verified(five, filled, 5)
    merged = {m: merged_from(five.labels, five.directions, m) for m in (3, 4)}
    for m, (labels, directions) in merged.items():
        _verified(labels, directions, filled, m)
    return filled, five, merged


def test_pinned_cells_keep_their_pieces() -> None:
    """With the first three pieces of a 5-piece puzzle pinned, the answer keeps them in their pieces and
    directions; the free cells form the last two pieces, and the whole is a verified puzzle."""
    filled, five, _ = _five_on_334()
    fixed = np.where(five.labels <= 3, five.labels, 0)
    result = solve_puzzle(filled, 5, UP, budget=30, time_limit=90, fixed=fixed, fixed_directions=five.directions[:3])
    assert result.status == "found"
    _verified(result.labels, result.directions, filled, 5)
    assert np.array_equal(result.labels[fixed > 0], fixed[fixed > 0])
    assert result.directions[:3] == five.directions[:3]


def test_extension_adds_a_piece_and_keeps_the_first() -> None:
    """extend_puzzle turns a verified 4-piece puzzle into a verified 5-piece one that starts with the same
    key; the same input gives the same bytes."""
    filled, _, merged = _five_on_334()
    labels, directions = merged[4]
    answers = [extend_puzzle(filled, labels, directions, UP, budget=20, deadline=time.monotonic() + 120)
               for _ in range(2)]
    first, again = answers
    assert first.status == "found"
    _verified(first.labels, first.directions, filled, 5)
    assert np.array_equal(first.labels == 1, labels == 1)
    assert first.labels.tobytes() == again.labels.tobytes() and first.directions == again.directions


def test_extension_chain_reaches_k_from_a_grower_with_fewer_pieces() -> None:
    """reach_by_extension asks the grower for K-1, K-2, ... pieces until one answers, then extends one
    piece at a time to K."""
    filled, _, merged = _five_on_334()
    asked = []

    def grow(count: int, time_limit: float):
        asked.append(count)
        return merged[count] if count == 3 else None

    result = reach_by_extension(filled, 4, UP, grow, deadline=time.monotonic() + 240)
    assert asked == [3]
    assert result.status == "found"
    _verified(result.labels, result.directions, filled, 4)
    asked.clear()
    reach_by_extension(filled, 5, UP, grow, deadline=time.monotonic() + 240, depth=2)
    assert asked == [4, 3]


@pytest.mark.slow
@pytest.mark.parametrize(("pieces", "found_by"), [(8, "extension"), (9, "extension_in_layers")])
def test_the_4_cube_reaches_songs_record_and_one_more(pieces: int, found_by: str) -> None:
    """Song 2012's record on the 4^3 cube is 8 pieces. At seed 0 the growth search alone does not get 8;
    the exact extension of its 7-piece puzzle does. For 9, neither that extension nor the whole-grid model
    finds a puzzle; the extension of a puzzle grown in layers does (90 to 100 s on two processes, where it
    starts beside the whole-grid model, 179 to 203 s on one)."""
    filled = np.ones((4, 4, 4), dtype=bool)
    grid = VoxelGrid(filled=filled, pitch=1.0, origin=np.zeros(3), mesh_volume=64.0)
    puzzle = partition(grid, PartitionOptions(pieces=pieces, seed=0, time_limit=300))
    directions = tuple(DIRECTION_NAMES.index(step.direction) for step in puzzle.disassembly)
    _verified(puzzle.labels, directions, filled, pieces)
    assert puzzle.stats[found_by] == "found"
    if found_by == "extension_in_layers":
        assert puzzle.stats["extension"] == puzzle.stats["exact"] == "unknown"


@pytest.mark.parametrize("jobs", [1, 2])
@pytest.mark.parametrize("whole_grid", ["unknown", "infeasible"])
def test_exact_tries_give_the_first_answer_in_order_on_one_or_two_processes(
        monkeypatch, jobs: int, whole_grid: str) -> None:
    """The exact tries (extension, whole-grid model, extension in layers) run as a portfolio: on two
    processes the extension in layers finishes before the whole-grid model, but its puzzle is taken only
    once the model has run out of budget, and a proof by the model wins over it, as in a serial run."""
    filled = np.ones((4, 4, 4), dtype=bool)
    grid = VoxelGrid(filled=filled, pitch=1.0, origin=np.zeros(3), mesh_volume=64.0)
    search = _Partitioner(grid, PartitionOptions(pieces=9, seed=0, jobs=jobs), None)
    search.best = 8
    assert not search.layered
    answer = np.zeros(search.filled.shape, dtype=np.int32)
    answer[search.filled] = np.arange(search.total) % 9 + 1

    def extension(filled, count, key, grower, deadline, seed=0):
        if isinstance(grower, functools.partial):   # the extension in layers: at once
            return exact_module.ExactResult("found", answer, tuple(range(8)), 1.0)
        time.sleep(0.2)
        return exact_module.ExactResult("unknown", deterministic_time=1.0)

    def whole(filled, pieces, key, budget, time_limit, seed=0):
        time.sleep(1.5)
        return exact_module.ExactResult(whole_grid, deterministic_time=1.0)

    monkeypatch.setattr(exact_module, "reach_by_extension", extension)
    monkeypatch.setattr(exact_module, "solve_puzzle", whole)
    if whole_grid == "infeasible":
        with pytest.raises(UnreachableError, match="exhaustive search proves that no 9-piece puzzle"):
            search.exact(time.monotonic() + 60)
        assert search.stats["exact"] == "infeasible" and "extension_in_layers" not in search.stats
        return
    pieces = search.exact(time.monotonic() + 60)
    assert [d for _, d in pieces] == [*range(8), -1]
    assert all(np.array_equal(cells, np.flatnonzero(answer.ravel() == n + 1)) for n, (cells, _) in enumerate(pieces))
    assert {k: search.stats[k] for k in ("extension", "exact", "extension_in_layers")} == {
        "extension": "unknown", "exact": "unknown", "extension_in_layers": "found"}


def test_symmetric_grids_keep_one_puzzle_of_each_mirror_set() -> None:
    """On the 3^3 cube with the key up the 8 turns and mirrors that keep +z map puzzles onto puzzles;
    the model keeps the one whose first sideways slide is +x, and still finds it."""
    from interlock.core.partition_exact import _grid_symmetries

    assert len(_grid_symmetries(np.ones((3, 3, 3), dtype=bool))) == 48
    assert len(_grid_symmetries(np.ones((2, 3, 4), dtype=bool))) == 8
    filled = np.ones((3, 3, 3), dtype=bool)
    for seed in (0, 1, 2):
        result = solve_puzzle(filled, 4, UP, budget=20, time_limit=60, seed=seed)
        assert_verified(result, filled, 4)
        sideways = [d for d in result.directions[1:] if d < 4]
        assert not sideways or sideways[0] == DIRECTION_NAMES.index("+x")
