"""Balanced piece sizes (issue 16, item 4): :func:`interlock.core.balance.rebalance` after the growth search."""

from __future__ import annotations

import numpy as np
import pytest

from interlock.core.balance import ORDERS, drain_walls, rebalance
from interlock.core.partition import PartitionOptions, partition
from interlock.core.verify import verify_puzzle
from interlock.puzzle import DIRECTION_NAMES, DisassemblyStep, VoxelGrid


def grid(filled: np.ndarray) -> VoxelGrid:
    return VoxelGrid(filled=filled.astype(bool), pitch=1.0, origin=np.zeros(3))


def l_shape() -> np.ndarray:
    filled = np.zeros((8, 8, 6), dtype=bool)
    filled[:, :4, :] = True
    filled[:4, :, :] = True
    return filled


def sizes_of(puzzle) -> np.ndarray:
    return np.bincount(puzzle.labels.ravel())[1:].astype(float)


@pytest.mark.parametrize(("shape", "pieces"), [(np.ones((12, 12, 12), bool), 24), (np.ones((10, 10, 10), bool), 10),
                                               (l_shape(), 8)])
def test_balanced_by_default_and_still_verified(shape: np.ndarray, pieces: int) -> None:
    balanced = partition(grid(shape), PartitionOptions(pieces=pieces, seed=0, time_limit=60))
    grown = partition(grid(shape), PartitionOptions(pieces=pieces, seed=0, time_limit=60, balance=False))
    checks = verify_puzzle(balanced.labels, balanced.disassembly, shape)
    assert all(c.ok for c in checks), [c for c in checks if not c.ok]
    assert balanced.piece_count == pieces
    # Same search, same disassembly order; only voxels moved between pieces.
    assert balanced.disassembly == grown.disassembly
    sizes, before = sizes_of(balanced), sizes_of(grown)
    mean = sizes.mean()
    assert sizes.min() >= 0.5 * mean
    assert sizes[-1] <= 1.5 * mean
    assert sizes.std() < before.std()
    # The grown plan keeps a big last piece; balancing is what brings it down.
    assert before[-1] > 1.5 * mean
    assert balanced.stats["balance_moves"] > 0
    assert balanced.stats["piece_cv"] == round(sizes.std() / mean, 3)
    assert balanced.stats["grown_piece_cv"] == round(before.std() / mean, 3)


def test_rebalance_is_deterministic_and_leaves_its_input_alone() -> None:
    shape = np.ones((9, 9, 9), bool)
    puzzle = partition(grid(shape), PartitionOptions(pieces=9, seed=2, time_limit=60, balance=False))
    labels = np.pad(puzzle.labels, 1)
    copy = labels.copy()
    directions = [DIRECTION_NAMES.index(step.direction) for step in puzzle.disassembly]
    first, moves = rebalance(labels, directions)
    again, moves_again = rebalance(labels, directions)
    assert np.array_equal(labels, copy)
    assert first.tobytes() == again.tobytes() and moves == moves_again > 0
    # Voxels only change hands: the solid and the piece ids stay.
    assert np.array_equal(first > 0, labels > 0)
    assert set(np.unique(first)) == set(np.unique(labels))


def test_rebalance_leaves_a_puzzle_it_cannot_vouch_for_unchanged() -> None:
    # Three slabs stacked along z, all claimed to leave along +x: the local stage conditions do not hold
    # (no piece is blocked along +x), so nothing may be moved.
    labels = np.zeros((6, 6, 8), dtype=np.int32)
    labels[1:5, 1:5, 1:3] = 1
    labels[1:5, 1:5, 3:5] = 2
    labels[1:5, 1:5, 5:7] = 3
    out, moves = rebalance(labels, [0, 0])
    assert moves == 0 and np.array_equal(out, labels)


def pair_by_pair_counts(balancer) -> list[int]:
    """Every witness counter recounted from the definition (_keys), pair by pair."""
    expected = [0] * len(balancer.counts)
    flat = balancer.labels
    for x in [x for x, label in enumerate(flat) if label]:
        for e, o in enumerate(balancer.offsets):
            if flat[x + o]:
                for key in balancer._keys(flat[x], flat[x + o], e):
                    expected[key] += 1
    return expected


def test_witness_counts_match_a_pair_by_pair_count() -> None:
    from interlock.core.balance import _Balancer

    shape = np.ones((8, 8, 8), bool)
    puzzle = partition(grid(shape), PartitionOptions(pieces=8, seed=1, time_limit=60, balance=False))
    labels = np.pad(puzzle.labels, 1).astype(np.int32)
    balancer = _Balancer(labels, [DIRECTION_NAMES.index(step.direction) for step in puzzle.disassembly])
    assert balancer.counts == pair_by_pair_counts(balancer)
    # A puzzle from the growth search meets every local condition the balancer keeps.
    assert balancer.sound()


class _Forgetful:
    """Mixin: never trusts a recorded refusal, so every candidate move is worked out afresh."""

    def _still_refused(self, v: int, j: int, refusal: tuple) -> bool:
        return False


@pytest.mark.parametrize(("shape", "pieces", "seed"), [(np.ones((10, 10, 10), bool), 12, 0), (l_shape(), 8, 1),
                                                       (np.ones((12, 12, 12), bool), 30, 0)])
@pytest.mark.parametrize("order", ORDERS)
def test_kept_state_matches_a_recount_and_remembered_refusals_change_nothing(shape, pieces, seed, order) -> None:
    from interlock.core.balance import CONNECT_BUDGET, DEEP_CONNECT_BUDGET, _Balancer

    puzzle = partition(grid(shape), PartitionOptions(pieces=pieces, seed=seed, time_limit=60, balance=False))
    labels = np.pad(puzzle.labels, 1).astype(np.int32)
    directions = [DIRECTION_NAMES.index(step.direction) for step in puzzle.disassembly]
    fresh = type("Fresh", (_Forgetful, _Balancer), {})(labels, directions)
    kept = _Balancer(labels, directions)
    moves = fresh_moves = 0
    for budget in (CONNECT_BUDGET, DEEP_CONNECT_BUDGET):
        kept.budget = fresh.budget = budget
        for donor in kept.donor_phases(order):
            kept.donor = fresh.donor = donor
            while True:
                moved = kept.next_sweep()
                fresh_moved = fresh.next_sweep()
                assert moved == fresh_moved and kept.labels == fresh.labels
                moves, fresh_moves = moves + moved, fresh_moves + fresh_moved
                if not moved:
                    break
    assert moves > 0 and kept.refused   # refusals were remembered and reused, with the same outcome
    # The counters, sizes and boundary groups kept up to date move by move equal those of the final labels.
    final = np.asarray(kept.labels, dtype=np.int32).reshape(labels.shape)
    recount = _Balancer(final, directions)
    assert kept.counts == recount.counts == pair_by_pair_counts(kept)
    assert kept.sizes == recount.sizes and kept.touching == recount.touching


def _web_puzzle(seed: int):
    """A grown 10^3 cube at 40 pieces (1 s): its last piece is thin enough for columns and deep searches."""
    shape = np.ones((10, 10, 10), bool)
    puzzle = partition(grid(shape), PartitionOptions(pieces=40, seed=seed, time_limit=60, jobs=1, balance=False))
    labels = np.pad(puzzle.labels, 1).astype(np.int32)
    return shape, puzzle, labels, [DIRECTION_NAMES.index(step.direction) for step in puzzle.disassembly]


def _sound_and_verified(balancer, shape, puzzle, directions) -> None:
    from interlock.core.balance import _Balancer

    final = np.asarray(balancer.labels, dtype=np.int32).reshape(balancer.shape)
    recount = _Balancer(final, directions)
    assert balancer.counts == recount.counts and balancer.touching == recount.touching and recount.sound()
    checks = verify_puzzle(final[1:-1, 1:-1, 1:-1], puzzle.disassembly, shape)
    assert all(c.ok for c in checks), [c for c in checks if not c.ok]


def _one_more_sweep(balancer, exhaust, sweep) -> tuple[list[int], list[int]]:
    """Run ``exhaust`` until it moves nothing, then ``sweep`` once; returns the labels before that sweep and
    the voxels it moved, after checking that it reports them and that the sizes evened out."""
    while exhaust():
        pass
    before, sizes = list(balancer.labels), list(balancer.sizes)
    moved = sweep()
    changed = [v for v, (a, b) in enumerate(zip(before, balancer.labels)) if a != b]
    assert moved == len(changed)
    assert sum(n * n for n in balancer.sizes) < sum(n * n for n in sizes)
    return before, changed


def test_a_column_moves_where_its_single_voxels_cannot() -> None:
    from interlock.core.balance import _Balancer

    shape, puzzle, labels, directions = _web_puzzle(seed=0)
    balancer = _Balancer(labels, directions)
    # Single-voxel moves are exhausted, yet whole columns still move: each one leaves a later piece and joins
    # an earlier one, and at least one holds two voxels or more.
    single, changed = _one_more_sweep(balancer, balancer.sweep, balancer.column_sweep)
    assert len(changed) > 1
    assert all(balancer.labels[v] < single[v] for v in changed)
    _sound_and_verified(balancer, shape, puzzle, directions)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_group_moves_where_its_voxels_cannot_one_by_one(seed: int) -> None:
    from interlock.core.balance import _Balancer

    shape, puzzle, labels, directions = _web_puzzle(seed=seed)
    balancer = _Balancer(labels, directions)
    while balancer.sweep() or balancer.column_sweep() or balancer.forward_sweep():
        pass
    # Every other move is exhausted, yet groups still move: among them voxels whose single move was refused
    # because their piece would come apart without them. (A voxel may move twice in one sweep, so the moves
    # are counted, not the changed voxels.)
    before, sizes, cut_points = list(balancer.labels), list(balancer.sizes), set(balancer.split)
    moved = balancer.group_sweep()
    changed = {v for v, (a, b) in enumerate(zip(before, balancer.labels)) if a != b}
    assert moved >= len(changed) > 1
    assert changed & cut_points
    assert sum(n * n for n in balancer.sizes) < sum(n * n for n in sizes)
    _sound_and_verified(balancer, shape, puzzle, directions)


def test_rebalance_stops_only_when_no_move_is_left() -> None:
    from interlock.core.balance import DEEP_CONNECT_BUDGET, _Balancer

    shape, puzzle, labels, directions = _web_puzzle(seed=0)
    out, moves = rebalance(labels, directions)
    assert moves > 0
    # MAX_SWEEPS is only a guard: on the result, no sweep of any kind finds a move any more.
    balancer = _Balancer(out, directions)
    balancer.budget = DEEP_CONNECT_BUDGET
    assert balancer.next_sweep() == 0


def _line_with_branch(length: int, at: int) -> tuple[np.ndarray, int, int]:
    """The last piece (3) is a line along x with a branch of three voxels along +y at x = ``at``; piece 1
    (leaving along +z) lies on top of the line's voxel v there, piece 2 (+x) far away. Returns the labels, v and
    the flat index stride along y."""
    labels = np.zeros((length + 2, 8, 8), dtype=np.int32)
    labels[1:length + 1, 2, 2] = 3
    labels[at, 3:6, 2] = 3
    labels[at, 2, 3] = 1
    labels[length, 6, 6] = 2
    sy, sz = labels.shape[1:]
    return labels, at * sy * sz + 2 * sz + 2, sz


def test_a_group_is_the_voxel_with_what_it_cuts_off_far_end_first() -> None:
    from interlock.core.balance import MAX_GROUP, _Balancer

    # v at the end of the line: without it the branch comes apart, so it moves along, farthest voxel first.
    labels, v, y = _line_with_branch(MAX_GROUP + 4, at=1)
    assert _Balancer(labels, [4, 0])._group(v, 1) == [v + 3 * y, v + 2 * y, v + y, v]
    # A voxel of the last piece on a ray from the group, right above the branch, goes along too; one above a
    # gap cannot (it would not be joined to the group), and neither can a later piece there.
    stacked = labels.copy()
    stacked[1, 4, 3] = 3
    z = 1
    assert _Balancer(stacked, [4, 0])._group(v, 1) == [v + 2 * y + z, v + 3 * y, v + 2 * y, v + y, v]
    for label in (3, 2):
        gapped = labels.copy()
        gapped[1, 4, 4] = label
        assert _Balancer(gapped, [4, 0])._group(v, 1) is None
    # v in the middle of the line: both sides are too big to go along.
    labels, v, y = _line_with_branch(2 * MAX_GROUP + 4, at=MAX_GROUP + 2)
    assert _Balancer(labels, [4, 0])._group(v, 1) is None


def test_searches_that_ran_out_of_budget_are_worked_out_again_deeper() -> None:
    from interlock.core.balance import _LINK, CONNECT_BUDGET, DEEP_CONNECT_BUDGET, _Balancer

    shape, puzzle, labels, directions = _web_puzzle(seed=1)
    balancer = _Balancer(labels, directions)
    while balancer.sweep() or balancer.column_sweep():
        pass
    out_of_budget = {key for key, refusal in balancer.refused.items()
                     if refusal[0] == _LINK and refusal[-1] == CONNECT_BUDGET}
    assert out_of_budget
    before = list(balancer.labels)
    balancer.budget = DEEP_CONNECT_BUDGET
    moved = balancer.sweep()
    changed = {v for v, (a, b) in enumerate(zip(before, balancer.labels)) if a != b}
    # Moves the short searches could not vouch for are made now (and may free others).
    assert moved == len(changed) > 0
    assert changed & {key // (balancer.count + 1) for key in out_of_budget}
    _sound_and_verified(balancer, shape, puzzle, directions)


@pytest.mark.parametrize(("side", "pieces"), [(10, 40), (8, 20)])
def test_small_late_pieces_gain_voxels_from_earlier_ones(side: int, pieces: int) -> None:
    from interlock.core.balance import _Balancer

    shape = np.ones((side, side, side), bool)
    puzzle = partition(grid(shape), PartitionOptions(pieces=pieces, seed=0, time_limit=60, jobs=1, balance=False))
    labels = np.pad(puzzle.labels, 1).astype(np.int32)
    directions = [DIRECTION_NAMES.index(step.direction) for step in puzzle.disassembly]
    balancer = _Balancer(labels, directions)
    # Backward moves are exhausted, yet voxels still move to *later* pieces (which leave after their old
    # ones), the sizes even out, and the puzzle stays sound: a voxel that stays in place longer is checked
    # against the rays of every piece that leaves meanwhile (both puzzles break without that check).
    backward, changed = _one_more_sweep(balancer, lambda: balancer.sweep() or balancer.column_sweep(),
                                        balancer.forward_sweep)
    assert changed
    assert all(balancer.labels[v] > backward[v] for v in changed)
    _sound_and_verified(balancer, shape, puzzle, directions)


def test_a_forward_move_onto_a_ray_is_refused() -> None:
    from interlock.core.balance import _RAY, _TOUCH, _Balancer

    # A bar (piece 1) leaves along +x, the bar under it (piece 2) along +z; a slab (3) stays.
    labels = np.zeros((6, 5, 6), dtype=np.int32)
    labels[1:4, 1:4, 1] = 3
    labels[1:4, 2, 2] = 2
    labels[1:4, 2, 3] = 1
    balancer = _Balancer(labels, [0, 4])
    sy, sz = labels.shape[1:]
    front, back = 3 * sy * sz + 2 * sz + 3, 1 * sy * sz + 2 * sz + 3
    assert balancer.labels[front] == balancer.labels[back] == 1
    # Given to piece 2, the front end would stay in place while the bar slides out through it; its own ray
    # along +z is free, so only the line behind it refuses the move.
    assert balancer._ray_blocker(front, 2) < 0
    assert balancer._forward_refusal(front, 2) == _RAY
    # The back end touches piece 2 too but has nothing of the bar behind it: the ray tests pass (another
    # test may still refuse the move).
    assert balancer._forward_refusal(back, 2) not in (_RAY, _TOUCH)


@pytest.mark.parametrize(("side", "pieces", "seed", "winner"), [(10, 50, 1, "last_first"), (8, 20, 1, "gap")])
def test_rebalance_keeps_the_more_even_of_its_orders(monkeypatch, side: int, pieces: int, seed: int,
                                                      winner: str) -> None:
    from interlock.core import balance
    from interlock.core.balance import _balanced, _spread_key

    shape = np.ones((side, side, side), bool)
    puzzle = partition(grid(shape), PartitionOptions(pieces=pieces, seed=seed, time_limit=60, jobs=1, balance=False))
    labels = np.pad(puzzle.labels, 1).astype(np.int32)
    directions = [DIRECTION_NAMES.index(step.direction) for step in puzzle.disassembly]
    results = {order: _balanced(labels, directions, order) for order in ORDERS}
    keys = {order: _spread_key(sizes) for order, (_, sizes, _) in results.items()}
    # The orders end in different places; here one of them is the more even, and each wins once.
    assert len(set(keys.values())) == len(ORDERS)
    assert min(keys, key=keys.__getitem__) == winner
    flat, sizes, moves = results[winner]
    counts = np.asarray(sizes[1:])
    under_half, squares = keys[winner]
    assert under_half == int((counts < counts.mean() / 2).sum()) and squares == int((counts ** 2).sum())
    serial, serial_moves = rebalance(labels, directions, jobs=1)
    assert serial.ravel().tolist() == flat and serial_moves == moves
    # On two processes (forced here for a small model) the same orders give the same bytes.
    monkeypatch.setattr(balance, "PARALLEL_MIN_VOXELS", 0)
    parallel, parallel_moves = rebalance(labels, directions, jobs=2)
    assert parallel.tobytes() == serial.tobytes() and parallel_moves == serial_moves
    checks = verify_puzzle(serial[1:-1, 1:-1, 1:-1], puzzle.disassembly, shape)
    assert all(c.ok for c in checks), [c for c in checks if not c.ok]


def _partial_puzzle(side: int, pieces: int, keep: int) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """A grown cube of ``pieces`` pieces with every piece after ``keep`` merged into the last: the partial
    puzzle [P1, ..., P_keep, R_keep] the growth search holds at that point (merging the last pieces of a puzzle
    keeps it valid). Returns the solid, the padded labels and the directions of the first ``keep`` pieces."""
    shape = np.ones((side, side, side), bool)
    puzzle = partition(grid(shape), PartitionOptions(pieces=pieces, seed=0, time_limit=60, balance=False, jobs=1))
    labels = np.pad(np.minimum(puzzle.labels, keep + 1), 1)
    return shape, labels, [DIRECTION_NAMES.index(step.direction) for step in puzzle.disassembly[:keep]]


def _thin(mask: np.ndarray) -> int:
    """Voxels of ``mask`` with no voxel of it on either side along some axis (walls one voxel thin)."""
    thin = np.zeros_like(mask)
    for axis in range(3):
        thin |= mask & ~np.roll(mask, 1, axis) & ~np.roll(mask, -1, axis)
    return int(thin.sum())


def test_draining_gives_the_remainders_thin_walls_to_earlier_pieces_and_keeps_it_a_puzzle() -> None:
    shape, labels, directions = _partial_puzzle(12, 60, 45)
    copy = labels.copy()
    last = len(directions) + 1
    before = np.bincount(labels.ravel(), minlength=last + 1)
    cap = int(before[1:last].mean()) + 2
    drained, moves = drain_walls(labels, directions, cap)
    assert np.array_equal(labels, copy)
    changed = drained != labels
    assert moves == int(changed.sum()) > 0
    # Only the remainder gave voxels away, only to earlier pieces that were under the cap.
    assert (labels[changed] == last).all() and (drained[changed] < last).all()
    assert (before[np.unique(drained[changed])] < cap).all()
    assert _thin(drained == last) < _thin(labels == last)
    steps = [DisassemblyStep(piece=i + 1, direction=DIRECTION_NAMES[d]) for i, d in enumerate(directions)]
    checks = verify_puzzle(drained[1:-1, 1:-1, 1:-1], steps, shape)
    assert all(c.ok for c in checks), [c for c in checks if not c.ok]
    again, moves_again = drain_walls(labels, directions, cap)
    assert again.tobytes() == drained.tobytes() and moves_again == moves


def test_draining_leaves_a_partial_puzzle_it_cannot_vouch_for_unchanged() -> None:
    from interlock.core.balance import _Balancer

    _, labels, directions = _partial_puzzle(10, 20, 12)
    directions[3] = directions[2]   # a stage whose counters are not all positive any more
    assert not _Balancer(labels, directions).sound()
    drained, moves = drain_walls(labels, directions, 10**6)
    assert moves == 0 and np.array_equal(drained, labels)
