"""The partitioner on shapes built in code: every result is checked by the independent verifier."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from interlock.core.partition import (
    PartitionOptions,
    accessibility,
    cuts_in_layers,
    partition,
    piece_count_bound,
    ray_counts,
)
from interlock.core.verify import verify_puzzle
from interlock.errors import EXIT_BAD_INPUT, EXIT_UNREACHABLE, BadInputError, UnreachableError
from interlock.puzzle import DIRECTION_NAMES, VoxelGrid, direction_vector


def grid(filled: np.ndarray) -> VoxelGrid:
    return VoxelGrid(filled=filled.astype(bool), pitch=2.0, origin=np.array([1.0, -3.0, 0.5]))


def cube(n: int) -> np.ndarray:
    return np.ones((n, n, n), dtype=bool)


def l_shape() -> np.ndarray:
    """An L of two 8x4x6 slabs sharing a corner block (144 + 96 voxels)."""
    filled = np.zeros((8, 8, 6), dtype=bool)
    filled[:, :4, :] = True
    filled[:4, :, :] = True
    return filled


def ring() -> np.ndarray:
    """A square torus: a 10x10x4 block with a 4x4 hole through it along z (genus 1)."""
    filled = np.ones((10, 10, 4), dtype=bool)
    filled[3:7, 3:7, :] = False
    return filled


def mug() -> np.ndarray:
    """A U / mug: a 9x9x8 box hollowed from the top, walls and floor two voxels thick."""
    filled = np.ones((9, 9, 8), dtype=bool)
    filled[2:7, 2:7, 2:] = False
    return filled


def assert_valid(puzzle, filled: np.ndarray, pieces: int) -> None:
    checks = verify_puzzle(puzzle.labels, puzzle.disassembly, filled)
    assert all(c.ok for c in checks), [c for c in checks if not c.ok]
    assert puzzle.piece_count == pieces
    assert len(puzzle.disassembly) == pieces - 1
    assert set(np.unique(puzzle.labels[filled])) == set(range(1, pieces + 1))
    assert not puzzle.labels[~filled].any()


@pytest.mark.parametrize(
    ("name", "shape", "pieces"),
    [("cube", cube(6), 6), ("cube", cube(10), 10), ("l_shape", l_shape(), 8), ("ring", ring(), 6),
     ("mug", mug(), 6)],
)
def test_partitions_verify(name: str, shape: np.ndarray, pieces: int) -> None:
    puzzle = partition(grid(shape), PartitionOptions(pieces=pieces, seed=1, time_limit=30))
    assert_valid(puzzle, shape, pieces)
    assert puzzle.pitch == 2.0
    np.testing.assert_array_equal(puzzle.origin, [1.0, -3.0, 0.5])


@pytest.mark.parametrize("direction", DIRECTION_NAMES)
def test_key_leaves_along_requested_direction(direction: str) -> None:
    filled = cube(6)
    puzzle = partition(grid(filled), PartitionOptions(pieces=5, seed=3, key_direction=direction, time_limit=30))
    assert_valid(puzzle, filled, 5)
    first = puzzle.disassembly[0]
    assert first.piece == 1 == puzzle.key
    assert first.direction == direction
    # Nothing else lies beyond the key along its direction.
    step = direction_vector(direction)
    for cell in puzzle.piece_voxels(1):
        pos = cell + step
        while np.all((pos >= 0) & (pos < filled.shape)):
            assert puzzle.labels[tuple(pos)] in (0, 1)
            pos = pos + step


def test_same_seed_same_labels_other_seed_differs() -> None:
    filled = cube(8)
    first = partition(grid(filled), PartitionOptions(pieces=8, seed=5, time_limit=30))
    again = partition(grid(filled), PartitionOptions(pieces=8, seed=5, time_limit=30))
    other = partition(grid(filled), PartitionOptions(pieces=8, seed=6, time_limit=30))
    assert first.labels.tobytes() == again.labels.tobytes()
    assert first.disassembly == again.disassembly
    assert first.labels.tobytes() != other.labels.tobytes()
    assert first.seed == 5 and other.seed == 6


def test_impossible_count_is_unreachable() -> None:
    # A one-voxel-thick plate: nothing can block a piece along z, so not even a key exists.
    filled = np.ones((5, 4, 1), dtype=bool)
    with pytest.raises(UnreachableError) as info:
        partition(grid(filled), PartitionOptions(pieces=3, time_limit=0.5))
    assert info.value.exit_code == EXIT_UNREACHABLE == 3
    assert info.value.best_pieces < 3
    message = str(info.value)
    assert "3 pieces" in message and "best" in message and "\n" not in message


def test_one_voxel_thin_model_fails_at_once() -> None:
    filled = np.zeros((6, 1, 5), dtype=bool)
    filled[:, 0, :] = True
    with pytest.raises(UnreachableError) as info:
        partition(grid(filled), PartitionOptions(pieces=4, time_limit=60))
    assert info.value.best_pieces == 0
    assert "thin along y" in str(info.value)


def test_impossible_count_in_thick_model_is_unreachable() -> None:
    # 12 pieces from a 2x2x8 bar is far beyond what the search reaches: it gives up at the time limit.
    filled = np.ones((2, 2, 8), dtype=bool)
    with pytest.raises(UnreachableError) as info:
        partition(grid(filled), PartitionOptions(pieces=12, time_limit=1.0))
    assert info.value.exit_code == EXIT_UNREACHABLE
    assert f"best: {info.value.best_pieces} pieces" in str(info.value)


def thin_wall() -> np.ndarray:
    """A 6x6 wall one voxel thick (x = 1) with a 2-voxel boss behind it (x = 0): 2 voxel pairs along x."""
    filled = np.zeros((2, 6, 6), dtype=bool)
    filled[1] = True
    filled[0, 2, 2:4] = True
    return filled


def test_piece_count_bound_counts_voxel_pairs_across_the_thinnest_axis() -> None:
    assert piece_count_bound(thin_wall()) == (3, "x", 2)
    assert piece_count_bound(cube(4)) == (49, "x", 48)   # 4 x 4 rows of 3 pairs, + 1


def test_count_above_the_bound_fails_at_once_with_the_reason() -> None:
    with pytest.raises(UnreachableError) as info:
        partition(grid(thin_wall()), PartitionOptions(pieces=4, time_limit=60))
    message = str(info.value)
    assert info.value.best_pieces == 0
    assert "at most 3 are possible" in message and "blocked along x" in message and "2 pairs" in message
    assert "\n" not in message


def test_rod_reaches_ten_pieces() -> None:
    """A 3x3x12 rod (a cylinder at 12 voxels) needs a bigger last piece than the default plan: one of the
    restarts that cycle the last piece's share gets there."""
    filled = np.ones((3, 3, 12), dtype=bool)
    assert_valid(partition(grid(filled), PartitionOptions(pieces=10, seed=0, time_limit=60)), filled, 10)


def test_exact_solver_proves_a_count_impossible() -> None:
    """Three pieces from a 2x2x3 block pass the bound (7) but no puzzle exists: the growth search fails,
    the exact solver proves it, and the message says so."""
    with pytest.raises(UnreachableError) as info:
        partition(grid(np.ones((2, 2, 3), dtype=bool)), PartitionOptions(pieces=3, time_limit=60))
    message = str(info.value)
    assert "proves that no 3-piece puzzle with the key sliding +z exists" in message
    assert "\n" not in message


def test_exact_solver_finds_what_the_growth_search_misses() -> None:
    """Three pieces from a 2x2x4 block: the growth search does not find them, the exact solver does."""
    filled = np.ones((2, 2, 4), dtype=bool)
    puzzle = partition(grid(filled), PartitionOptions(pieces=3, time_limit=60))
    assert_valid(puzzle, filled, 3)
    assert puzzle.stats["exact"] == "found"


def test_tiny_time_limit_reports_best() -> None:
    filled = cube(12)
    with pytest.raises(UnreachableError) as info:
        partition(grid(filled), PartitionOptions(pieces=60, time_limit=0.05))
    assert 0 <= info.value.best_pieces < 60
    assert f"best: {info.value.best_pieces} pieces" in str(info.value)


@pytest.mark.parametrize(("shape", "pieces"), [(cube(4), 2), (cube(4), 0), (np.ones((2, 2, 2), bool), 5)])
def test_bad_input(shape: np.ndarray, pieces: int) -> None:
    with pytest.raises(BadInputError) as info:
        partition(grid(shape), PartitionOptions(pieces=pieces))
    assert info.value.exit_code == EXIT_BAD_INPUT


def test_unknown_key_direction() -> None:
    with pytest.raises(BadInputError):
        partition(grid(cube(4)), PartitionOptions(pieces=3, key_direction="up"))


def test_progress_reports_levels() -> None:
    seen: list[tuple[int, int]] = []
    partition(grid(cube(6)), PartitionOptions(pieces=6, seed=2, time_limit=30), lambda a, b: seen.append((a, b)))
    assert seen and all(total == 6 for _, total in seen)
    assert max(done for done, _ in seen) == 5


def test_ray_counts_against_brute_force() -> None:
    rng = np.random.default_rng(0)
    mask = rng.random((5, 4, 6)) < 0.6
    for axis in range(3):
        for sign in (1, -1):
            beyond, run = ray_counts(mask, axis, sign)
            for cell in np.ndindex(mask.shape):
                line = []
                pos = list(cell)
                while True:
                    pos[axis] += sign
                    if not 0 <= pos[axis] < mask.shape[axis]:
                        break
                    line.append(bool(mask[tuple(pos)]))
                contiguous = 0
                while contiguous < len(line) and line[contiguous]:
                    contiguous += 1
                assert beyond[cell] == sum(line)
                assert run[cell] == contiguous


def test_accessibility_lower_at_corners() -> None:
    value = accessibility(cube(5))
    assert value[0, 0, 0] < value[0, 0, 2] < value[0, 2, 2] < value[2, 2, 2]
    assert value[~cube(5)].size == 0
    single = np.zeros((3, 3, 3), bool)
    single[1, 1, 1] = True
    assert accessibility(single)[1, 1, 1] == 0.0


def test_segment_beyond_a_gap_is_joined_to_the_piece_not_to_itself() -> None:
    """Taking a voxel whose ray along d crosses a gap brings a loose segment; it must be joined to the part
    already attached (or refused), never "joined" by a path that comes back to the loose segment itself."""
    from interlock.core.partition import _Geometry, _Growth, _Rays, _RemainderView

    filled = np.ones((4, 4, 6), dtype=bool)
    filled[1, 1, 2] = False  # the gap on the seed's column
    geometry = _Geometry(filled.shape)
    remainder = geometry.pad(filled)
    view = _RemainderView(geometry, _Rays(geometry, remainder), accessibility(remainder), DIRECTION_NAMES.index("+z"))
    growth = _Growth(view, target=20, cap=30, beta=3.0, rng=np.random.default_rng(0))
    sy, sz = geometry.padded[1], geometry.padded[2]
    seed = (1 + 1) * sy * sz + (1 + 1) * sz + (0 + 1)
    added = growth.added_by(seed)
    assert added is not None
    mask = np.zeros(geometry.size, dtype=bool)
    mask[added] = True
    from scipy import ndimage
    _, count = ndimage.label(mask.reshape(geometry.padded), structure=ndimage.generate_binary_structure(3, 1))
    assert count == 1
    # Everything the seed's ray meets comes along, and the closure is still gap-free along +z.
    column = {seed + k for k in (0, 1, 3, 4, 5)}
    assert column <= set(added)


def test_ray_counts_follow_pieces_taken_out_and_put_back() -> None:
    """The line-by-line ray counts of the partitioner equal a full recomputation after every change."""
    from interlock.core.partition import _Geometry, _Rays

    rng = np.random.default_rng(3)
    geometry = _Geometry((7, 5, 6))
    remainder = geometry.pad(rng.random((7, 5, 6)) < 0.8)
    rays = _Rays(geometry, remainder)
    for _ in range(12):
        cells = rng.choice(np.flatnonzero(geometry.pad(np.ones((7, 5, 6), dtype=bool)).ravel()), 9, replace=False)
        remainder.ravel()[cells] = rng.random(9) < 0.5
        rays.update(cells)
        fresh = _Rays(geometry, remainder.copy())
        for d in range(6):
            assert np.array_equal(rays.beyond[d], fresh.beyond[d])
            assert np.array_equal(rays.run[d], fresh.run[d])


def test_stats_report_the_piece_size_spread() -> None:
    shape = cube(6)
    puzzle = partition(grid(shape), PartitionOptions(pieces=6, seed=1, time_limit=30))
    sizes = np.bincount(puzzle.labels[shape])[1:].astype(float)
    assert puzzle.stats["piece_cv"] == round(sizes.std() / sizes.mean(), 3)
    assert puzzle.stats["piece_min_mean"] == round(sizes.min() / sizes.mean(), 3)
    assert puzzle.stats["piece_last_mean"] == round(sizes[-1] / sizes.mean(), 3)



def test_parallel_restarts_give_the_serial_puzzle(monkeypatch):
    """Restart r runs on process r mod 2 and the lowest successful restart wins, so two processes give the
    serial run's puzzle. Searches are made to give up at their first back-up, so that restarts happen
    (the mug at 12 pieces, seed 0, succeeds at restart 3, which runs on the second process)."""
    import interlock.core.partition as partition_module

    monkeypatch.setattr(partition_module, "ATTEMPT_BACKUPS", 0)
    monkeypatch.setattr(partition_module, "PARALLEL_AFTER", 0.0)
    filled = mug()
    results = [partition(grid(filled), PartitionOptions(pieces=12, seed=0, time_limit=60, jobs=jobs))
               for jobs in (1, 2)]
    for puzzle in results:
        assert_valid(puzzle, filled, 12)
        assert puzzle.stats["restarts"] == 3
    np.testing.assert_array_equal(results[0].labels, results[1].labels)
    assert results[0].disassembly == results[1].disassembly
    assert results[0].stats["backups"] == results[1].stats["backups"]


def test_parallel_restarts_report_the_best_depth_when_out_of_time(monkeypatch):
    import interlock.core.partition as partition_module

    monkeypatch.setattr(partition_module, "PARALLEL_AFTER", 0.0)
    with pytest.raises(UnreachableError, match="within time_limit=1 s") as failure:
        partition(grid(cube(8)), PartitionOptions(pieces=60, seed=0, time_limit=1, jobs=2))
    assert 3 <= failure.value.best_pieces < 60


def test_a_stalled_search_replans_smaller_pieces_and_reaches_the_count() -> None:
    """The 12^3 cube at 80 pieces: the first plan stalls (without re-planning the search ended at 78 pieces
    after 60 s); planning the pieces still to come smaller, with a bigger last piece, reaches 80. (At 60
    pieces it stalled too until the walls were drained, DRAIN_EVERY.)"""
    shape = cube(12)
    puzzle = partition(grid(shape), PartitionOptions(pieces=80, seed=0, time_limit=120, jobs=1))
    assert_valid(puzzle, shape, 80)
    assert puzzle.stats["replans"] >= 1


def test_draining_the_walls_spares_the_search_its_replans() -> None:
    """The 12^3 cube at 60 pieces re-planned before the remainder's walls one voxel thin were drained every
    DRAIN_EVERY pieces; now the first plan holds."""
    shape = cube(12)
    puzzle = partition(grid(shape), PartitionOptions(pieces=60, seed=0, time_limit=120, jobs=1))
    assert_valid(puzzle, shape, 60)
    assert puzzle.stats["replans"] == 0
    assert puzzle.stats["drained_voxels"] > 0


@pytest.mark.slow
def test_the_25_cube_at_500_pieces_has_no_piece_under_half_the_mean_and_a_last_piece_under_three() -> None:
    """Issue 16, item 4, on Song's largest row: before the walls were drained the search re-planned eight times
    and the balanced last piece held 9.1 times the mean, with six pieces under half of it."""
    shape = cube(25)
    puzzle = partition(grid(shape), PartitionOptions(pieces=500, seed=0, time_limit=300, jobs=1))
    assert_valid(puzzle, shape, 500)
    sizes = np.bincount(puzzle.labels.ravel())[1:]
    assert sizes.min() >= 0.5 * sizes.mean()
    assert sizes[-1] <= 3 * sizes.mean()


def test_pieces_are_cut_from_the_outside_in() -> None:
    """Onion order: the first pieces lie near the model's surface, the late ones deep inside (without it the
    chain of pieces wanders through the whole solid and leaves a sponge of thin walls)."""
    shape = cube(16)
    assert cuts_in_layers(shape, 80)
    puzzle = partition(grid(shape), PartitionOptions(pieces=80, seed=0, time_limit=60, jobs=1, balance=False))
    depth = ndimage.distance_transform_cdt(np.pad(shape, 1), metric="taxicab")[1:-1, 1:-1, 1:-1]
    mean_depth = ndimage.mean(depth, puzzle.labels, range(1, 80))
    first, late = np.mean(mean_depth[:20]), np.mean(mean_depth[-20:])
    # (1.45 and 4.37 here; 1.77 and 2.99 without the onion order)
    assert first < 1.6 and late > first + 2.0, (first, late)


def test_only_models_thicker_than_their_pieces_are_cut_in_layers() -> None:
    """Layers of pieces (the onion order, the half-target rule) need a model at least 1.5 piece widths deep:
    the 16^3 cube at 80 pieces (depth 8, pieces of about 46 voxels, 3.6 wide) and the 14^3 cube at 40 are
    cut in layers; the 16^3 cube at 10 pieces, the 6^3 cube at 20 and a plate 3 voxels thick are not."""
    assert cuts_in_layers(cube(16), 80)
    assert cuts_in_layers(cube(14), 40)
    assert not cuts_in_layers(cube(16), 10)
    assert not cuts_in_layers(cube(6), 20)
    assert not cuts_in_layers(np.ones((30, 30, 3), dtype=bool), 200)


def test_thin_models_take_pieces_of_any_size() -> None:
    """The 3x3x12 cylinder at 12 pieces, seed 0: with the half-target rule no puzzle is found in 20 s; thin
    models take pieces of every size, and the growth search finds it at restart 7 (about 2.5 s)."""
    shape = np.ones((3, 3, 12), dtype=bool)
    assert not cuts_in_layers(shape, 12)
    puzzle = partition(grid(shape), PartitionOptions(pieces=12, seed=0, time_limit=60, jobs=1))
    assert_valid(puzzle, shape, 12)
    assert puzzle.stats["restarts"] == 7 and "exact" not in puzzle.stats


def test_no_piece_under_half_the_mean_when_the_first_plan_succeeds() -> None:
    """Pieces grown to less than half their target are refused under the first plan, so after balancing the
    smallest piece holds at least half the mean (0.904 here; 0.073, a 5-voxel piece, when the cube is not
    cut in layers)."""
    shape = cube(14)
    assert cuts_in_layers(shape, 40)
    puzzle = partition(grid(shape), PartitionOptions(pieces=40, seed=0, time_limit=60, jobs=1))
    assert_valid(puzzle, shape, 40)
    assert puzzle.stats["replans"] == 0
    assert puzzle.stats["piece_min_mean"] >= 0.5


@pytest.mark.parametrize(("side", "pieces", "seed"), [(12, 20, 2), (10, 20, 2), (8, 20, 0)])
def test_no_piece_under_half_the_mean_on_cubes_not_cut_in_layers(side: int, pieces: int, seed: int) -> None:
    """Cubes too thin for layers refuse no piece for its size, and small pieces came up at the end of the
    chain: after balancing these cases kept a piece of 9 voxels (0.10 of the mean), four of 12 to 19 (0.24)
    and two of 10 and 8 (0.31). Now the last cut looks through every seed for a piece of at least half its
    target, and small late pieces gain voxels from earlier ones (:mod:`interlock.core.balance`)."""
    shape = cube(side)
    assert not cuts_in_layers(shape, pieces)
    puzzle = partition(grid(shape), PartitionOptions(pieces=pieces, seed=seed, time_limit=60, jobs=1))
    assert_valid(puzzle, shape, pieces)
    assert puzzle.stats["piece_min_mean"] >= 0.5


def test_the_5_cube_goes_past_songs_record_of_13_pieces() -> None:
    """Song et al. 2012 cut at most 13 pieces from a 5^3 cube; the growth search reaches 14 at seed 0
    (the exact extension then reaches 15, in about 36 s: BENCHMARKS.md)."""
    shape = cube(5)
    puzzle = partition(grid(shape), PartitionOptions(pieces=14, seed=0, time_limit=120, jobs=1))
    assert_valid(puzzle, shape, 14)
