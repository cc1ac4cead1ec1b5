"""Cut a voxel solid into a recursive interlocking puzzle (Song, Fu, Cohen-Or, SIGGRAPH Asia 2012).

The solid S is split as S -> [P1, R1] -> [P1, P2, R2] -> ... -> [P1, ..., PK]. Piece P1 (the key) slides out
along ``key_direction``; after it, P2 slides out along d2, and so on; the last piece stays.

What each new piece must satisfy
--------------------------------
For the key B = P1 leaving along d with remainder C:

* (r) B slides to infinity along d without meeting C (no voxel of C on a ray from B along d);
* (c) B is blocked by C along every other direction e != d (some voxel of B has its e-neighbour in C).

For a later piece B = P_{i+1} leaving along d, with the previous piece A = P_i and the new remainder C:

* (r) and (c) as above (B is the key of its own stage once A has gone);
* (a) B is blocked by A along d: B is seeded next to A, across a face whose normal d is perpendicular to A's
  direction, so B cannot move before A has left;
* (b) A and B cannot slide out together along d: some voxel of A has its d-neighbour in C. Along every other
  direction (b) follows from (c).

With B and C 6-connected these conditions are enough: any group of pieces that could move in the new
assembly either already could in the previous one, or contains B without C, and then it is stopped by (a),
(b) or (c). So every stage stays interlocking with its key as the only movable part; the independent
checker in :mod:`interlock.core.verify` confirms this for every puzzle that is written.

How a piece is grown (Song 2012, section 4)
-------------------------------------------
* Accessibility a0 = number of neighbours in the remainder, a_j = a_{j-1} + alpha^j * sum of the neighbours'
  a_{j-1}, alpha = 0.1, j = 1..3; low accessibility means a voxel is likely to be cut off, so growth takes
  such voxels first.
* A voxel joins a piece together with the contiguous run of remainder voxels beyond it along d, so the piece
  stays removable; a voxel whose ray leaves and re-enters the remainder cannot join.
* Blocking: for every direction a requirement must hold, an *anchor* voxel of the remainder is fixed at the
  far end of a contiguous line of remainder voxels starting next to the piece. Anchors (and every voxel whose
  run would swallow them) never join the piece, so however it grows the first non-piece voxel on that line
  still blocks it. A direction with no such line yet gets a *blocking path*: the shortest path of cheap voxels
  from the piece to a voxel whose neighbour can serve.
* Expansion adds adjacent voxels with probability proportional to s^-beta, s the cost sum of what the
  voxel brings along, until the piece has its target size. The cost of a voxel is its accessibility times
  its depth in the remainder (taxicab distance to the outside) cubed: pieces then peel the remainder from
  the outside, and it stays compact instead of being tunnelled into a skeleton of thin walls on which the
  last pieces can no longer grow.
* Onion order: the cost also grows by a factor exp(ONION_GROWTH) per layer of the *model* (the taxicab
  depth of the voxel in the uncut solid) above the shallowest layer the remainder still has. The remainder
  depth alone is local: every piece taken out makes new surface next to it, so the chain of pieces (each
  seeded next to the one before) wandered through the whole solid, and after some 440 pieces of the 25^3
  cube the remainder was a sponge of one-voxel walls (3,602 voxels, 95 % at depth 1) on which no piece could
  be blocked any more. With the model's own layers the chain eats the solid from its surface inwards.
  Layers only mean something on a model thicker than its pieces: the order is used when the model's
  deepest voxel lies at least LAYER_MIN_RATIO piece widths (cube roots of the first plan's piece size)
  inside (:func:`cuts_in_layers`); on thinner ones (a knotted tube, a 3x3x12 cylinder, the 6^3 cube at
  20 pieces) it only bends the pieces into shells, and those searches took many more restarts.
* Target sizes: the pieces left share the remainder evenly, with the last piece (which stays) counted as
  K / LAST_SHARE pieces (at least LAST_MIN), about a ninth of the volume: a bigger, solid final remainder
  keeps the last stages feasible. The last cut (the piece before the last) tries every seed for a piece of
  at least MIN_SHARE of its target before it takes the largest smaller one: nothing is planned after it.
* Walls drained: each piece leaves walls of the remainder one voxel thin between itself and the holes of
  older pieces beside it, and no later piece takes them again, so after some hundreds of pieces the
  remainder is a sponge on which the search stalls. Every DRAIN_EVERY pieces the search hands its partial
  puzzle [P1, ..., Pk, R_k] to :func:`interlock.core.balance.drain_walls`, which gives those walls to the
  earlier pieces beside them under the balancer's conditions (up to DRAIN_CAP times the mean piece size):
  the partial puzzle is sound before and after, and the growth of P_{k+1} reads only P_k and R_k.
* Cost follows the piece, not the grid: the ray counts of the remainder along the six directions are
  kept up to date line by line (:class:`_Rays`) as pieces are taken out and put back, rooms are counted by
  a search that stops at the target size, and the validity checks read the voxel sets directly; only the
  accessibility and depth fields are still computed on the whole grid, once per piece.
* Seeds of later pieces are ranked by *room*: the size of the face-connected region around the seed whose
  rays along d are gap-free, where the piece can grow without dragging far voxels along.
* The remainder must stay connected: a voxel is taken only when its remainder neighbours stay connected
  inside its 3x3x3 block or, failing that, through a short search in the remainder. Every voxel enters a
  piece through that test, so the remainder never falls apart and no global flood fill is needed. A piece
  that leaves the next one no seed is refused. A failed piece is retried from other seeds (every seed,
  when the remainder is small), then the previous pieces are re-cut; after STALL_BACKUPS failures without
  reaching a new depth the last fifth of the pieces is re-cut and *re-planned*: the last piece's share
  grows by STALL_LAST_GROWTH, so the pieces still to come are smaller (a remainder too thin for pieces of
  the first plan's size still holds smaller ones; the price is a bigger last piece). After STALL_REPLANS
  re-plans, or too many back-ups (ATTEMPT_BACKUPS per piece), the whole search restarts with another
  random stream and the first plan, until ``time_limit``. On models of at most
  PORTFOLIO_MAX_VOXELS voxels, restarts cycle the last piece's share and the depth weight through a few
  values (LAST_MIN_CYCLE, DEPTH_POWER_CYCLE): small models often need a bigger last piece or a weaker
  pull to the outside.
* Restarts on several processes (``PartitionOptions.jobs``, :func:`interlock.parallel.first_stop`):
  restart r depends on r alone (its random stream and plan), runs on process r mod jobs, and the lowest
  restart that succeeds wins once every lower one has failed; so the puzzle is the serial run's whenever
  both find one, and only the time limit depends on the load. The second process starts once restart 0
  has run PARALLEL_AFTER seconds (quick models then run as before). The growth restarts of models that
  may go to the exact solver stay serial, and so do the growth runs the exact extension starts from: that
  step depends on the best depth of all earlier restarts. The exact tries themselves run on both
  processes (below).
* A blocking path brings at least its own voxels, so its breadth-first search stops at the room left
  under the piece's size cap: the same candidates, found without searching the whole remainder. (The
  default search seldom ran into this, so it is no faster on the measured rows; a test version that kept
  the remainder two voxels thick spent most of its time walking whole-grid paths there.)

Before and after the growth search
----------------------------------
* :func:`piece_count_bound` rejects at once a piece count no puzzle can have: every piece but the key
  must be blocked both ways along each axis, so there are at most 1 + (face-adjacent voxel pairs along
  the axis) pieces. This is what stops thin-walled models.
* Models of at most EXACT_MAX_VOXELS voxels go to the exact solver (:mod:`interlock.core.partition_exact`,
  CP-SAT) after EXACT_AFTER_RESTARTS failed growth searches. It states the definitions themselves (not
  the local conditions above) and either finds a puzzle, proves that none exists (exit 3 with that
  proof), or runs out of its budget, after which the growth search goes on. Models of at most
  EXTEND_MAX_VOXELS first try the exact extension of a grown puzzle with fewer pieces; when neither
  finds or proves anything, a model that is not cut in layers also tries the extension of puzzles grown
  in layers, whose other first pieces reach other counts (the 4^3 cube's 9 pieces come only from them).
  These tries are a portfolio on ``jobs`` processes (:func:`interlock.parallel.first_stop`): try i runs
  on process i mod jobs, each is bounded by deterministic CP-SAT budgets, and the first try in order
  that finds or proves something wins once every earlier one has failed, so the puzzle (or the proof)
  is the serial run's and two processes only make it sooner. On the 4^3 cube at 9 pieces the extension
  in layers starts beside the whole-grid model instead of after it (90 to 100 s instead of 179 s).
* Once a growth-search puzzle is found, :func:`interlock.core.balance.rebalance` evens out the piece sizes
  (the planned big last piece, and small pieces grown in thin places) by moving boundary voxels, one at a
  time, as a column along the receiver's direction or together with the parts of their piece they hold on,
  to earlier adjacent pieces, and single voxels to later adjacent ones, under the same local conditions
  (``PartitionOptions.balance``, on by default). It runs its moves in two orders (on ``jobs`` processes for
  big models) and keeps the more even result. The stats keep ``grown_piece_cv`` (before) and the spread of
  :func:`piece_size_spread` (after).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial
from typing import NoReturn

import numpy as np
from scipy import ndimage

from ..errors import BadInputError, UnreachableError, param
from ..puzzle import DIRECTION_NAMES, DIRECTIONS, DisassemblyStep, Puzzle, VoxelGrid
from .balance import drain_walls, rebalance

#: (axis, sign) of each direction index, in the order of DIRECTION_NAMES: +x -x +y -y +z -z.
_AXIS_SIGN = tuple((d.axis, d.sign) for d in DIRECTIONS)
_FACE_STRUCTURE = ndimage.generate_binary_structure(3, 1)

#: How many seeds and expansions one piece tries before the search backs up.
SEEDS_PER_PIECE = 8
GROWTHS_PER_SEED = 2
#: How many blocking-path candidates (nearest first) are compared by accessibility cost.
BLOCKING_CANDIDATES = 24
#: How many remainder voxels the connectivity search may visit when the 3x3x3 test is not enough.
CONNECT_BUDGET = 150
#: Growth cost of a voxel is its accessibility times (its depth in the remainder) ** DEPTH_POWER, so
#: pieces peel the remainder from the outside and leave it compact instead of tunnelling through it.
DEPTH_POWER = 3.0
#: The last piece (which stays) is planned as K / LAST_SHARE ordinary pieces, at least LAST_MIN: a
#: bigger, more solid final remainder keeps the hard last stages feasible (about 1/9 of the volume).
LAST_SHARE = 8.0
LAST_MIN = 2.5
#: Onion order: a voxel's growth cost also grows by exp(ONION_GROWTH) per layer of the *model* (its taxicab
#: depth in the solid before any piece was cut) above the shallowest layer the remainder still has, counted
#: up to ONION_LAYERS layers. The chain of pieces then eats the model from its surface inwards, instead of
#: wandering through it and leaving a sponge of one-voxel walls on which no piece can be blocked (the cube
#: 25^3 went from 441 to 482 pieces before stalling, the 30-voxel bunny from 139 to 148).
ONION_GROWTH = 4.0
ONION_LAYERS = 8
#: The onion order and the half-target rule (MIN_SHARE) are used only when the model's deepest voxel lies
#: at least this many piece widths inside (a piece's width: the cube root of the first plan's piece size).
#: Used everywhere, they cost the corpus (12 and 20 voxels, 10 s each; every case lies under 1.4) 6 of the
#: 98 puzzles it had without them (for 2 new ones), and the 6^3 cube at 20 pieces (1.39) took 75 s instead
#: of 3.5 s; the 14^3 cube at 40 pieces (1.77) gets its balance from them (smallest piece 0.90 of the mean,
#: 0.07 without), and the bunny at 20 voxels and 75 pieces (2.24) needs them.
LAYER_MIN_RATIO = 1.5
#: Each time a search stalls (see STALL_BACKUPS), the last piece's planned share grows by this factor: the
#: pieces still to come are planned smaller, so a remainder too thin for pieces of the first plan's size
#: still holds the pieces asked for (at the price of a bigger last piece, which balancing then evens out
#: as far as it can). A search that stalls again after STALL_REPLANS such re-plans gives way to the next
#: restart. (The cube 25^3 at 500 pieces and the bunny at 150 and at 75 need it: without it they stall at
#: 482, 148 and 70 pieces.)
STALL_LAST_GROWTH = 1.5
STALL_REPLANS = 5
#: Every DRAIN_EVERY pieces the remainder's walls one voxel thin go to the earlier pieces beside them
#: (:func:`interlock.core.balance.drain_walls`), each receiving while it holds less than DRAIN_CAP times the
#: mean piece size. On the 25^3 cube at 500 pieces, seed 0, the search then re-plans no more (8 times
#: before) and the balanced last piece holds 2.9 times the mean instead of 9.1 (seeds 1 and 2: 1.9 and 4.4
#: instead of 7.5 and 7.9). Tried on seeds 0-3: without the group moves it still re-planned on three seeds
#: (last piece 4.0 to 6.9 times the mean); every 10 pieces was less even (5.6 times on average, against 3.9),
#: every 15 as even (4.1) but left the 20-voxel bunny at 75 pieces uneven (last piece 5.3 times the mean,
#: 1.5 now); every 50 was less even on both bunnies (and re-planned on the cube without the group moves).
DRAIN_EVERY = 25
DRAIN_CAP = 1.5
#: Under the first plan, on a model cut in layers (LAYER_MIN_RATIO), a grown piece of less than MIN_SHARE of
#: its target size is refused (another seed or growth is tried): balancing can seldom fill such a piece up
#: (the 25^3 cube at 100 pieces kept a 4-voxel piece, 0.026 of the mean; with the rule its smallest holds
#: 0.9 of the mean). Re-planned searches accept every size: there the rule cost the 25^3 cube its 500
#: pieces in 280 s. Thin models accept every size too: walls thinner than the pieces often leave no room
#: for the planned size (the rule lost the 3x3x12 cylinder at 12 pieces and the 20-voxel fertility model at
#: 12 in the corpus). Every search prefers such a piece at its last cut (see :meth:`_Partitioner.extract`).
MIN_SHARE = 0.5
#: Restarts cycle LAST_MIN and DEPTH_POWER through these values (the cycles have coprime lengths, so
#: every pair comes up within 12 restarts); the first restart uses the defaults. Small models often
#: only work out with a bigger last piece (the 3x3x12 cylinder and the featuretype model at 10 pieces
#: need 4 to 9 shares) or with a weaker pull to the outside (a knotted tube 2 to 3 voxels thick).
#: (Adding a share of 1.0 to the cycle let the growth search reach 13 pieces on the 5^3 cube, but lost
#: the fertility model at 6 pieces and the butterfly at 10 in the corpus test.)
#: Only models of at most PORTFOLIO_MAX_VOXELS voxels cycle: on large ones the defaults restart best
#: (the 30-voxel bunny at 75 pieces took 62 s with the cycle, 25 s without).
LAST_MIN_CYCLE = (LAST_MIN, 4.0, 6.0, 9.0)
DEPTH_POWER_CYCLE = (DEPTH_POWER, 1.0, 2.0)
PORTFOLIO_MAX_VOXELS = 2000
#: Remainders of at most this many voxels try every seed, SMALL_GROWTHS times each: tiny pieces have
#: few possibilities and each try is cheap.
SMALL_REMAINDER = 400
SMALL_GROWTHS = 4
#: After STALL_BACKUPS failures without a new deepest level, re-cut the last STALL_UNDO of the pieces:
#: the chain of pieces ran into a dead end that re-cutting the last one or two does not get out of.
STALL_BACKUPS = 40
STALL_UNDO = 0.2
#: One search gives up (and the next restart begins) after ATTEMPT_BACKUPS back-ups per piece.
ATTEMPT_BACKUPS = 4
#: Models of at most this many voxels go to the exact solver after EXACT_AFTER_RESTARTS failed growth
#: searches, for EXACT_BUDGET deterministic CP-SAT seconds (then the growth search goes on). On such small
#: models a growth search takes well under a second, so it gets its 16 tries first (the butterfly at 10
#: pieces needs 15; the 4^3 cube at 8 pieces is found by growth restart 18 when the exact solver is
#: left out, but with it its 120 deterministic seconds took the rest of a 300 s run here). The budget is what the proof that the 58-voxel knight has no 6-piece puzzle takes
#: (about 100; 60 to 65 s here), so such a run ends with that proof inside the default --time-limit.
EXACT_MAX_VOXELS = 160
EXACT_AFTER_RESTARTS = 16
EXACT_BUDGET = 120.0
#: [records] Models of at most this many voxels first try the exact *extension* there (a grown puzzle of
#: fewer pieces, its last pieces re-cut exactly into one more: partition_exact.reach_by_extension); it
#: pins the first pieces, so it stays cheap above EXACT_MAX_VOXELS (6^3 cube: 216).
EXTEND_MAX_VOXELS = 400
EXTEND_SHARE = 0.5
#: With several processes (PartitionOptions.jobs), restart 1 starts on a second process once restart 0
#: has run this many seconds without a puzzle (most models are done by then, and a second search would
#: only compete with the first for a busy machine); restarts then alternate between the processes.
PARALLEL_AFTER = 20.0


@dataclass(frozen=True)
class PartitionOptions:
    """Knobs of the partitioner. ``pieces`` is K; the rest have the defaults of the command line."""

    pieces: int = 6
    seed: int = 0
    beta: float = 3.0
    key_direction: str = "+z"
    time_limit: float = 120.0
    alpha: float = 0.1
    accessibility_passes: int = 3
    #: Even out the piece sizes once the puzzle is found (:mod:`interlock.core.balance`).
    balance: bool = True
    #: Processes for the restarts (None: every core); the puzzle does not depend on it.
    jobs: int | None = None


ProgressCallback = Callable[[int, int], None]


def accessibility(mask: np.ndarray, alpha: float = 0.1, passes: int = 3) -> np.ndarray:
    """Song 2012 accessibility of every voxel of ``mask`` (0 outside it).

    a0(x) is the number of face neighbours of x inside the mask; a_j = a_{j-1} + alpha^j * (sum of the
    neighbours' a_{j-1}). Low values mark voxels at thin or protruding places.
    """
    inside = mask.astype(np.float64)
    value = _neighbour_sum(inside) * inside
    for j in range(1, passes + 1):
        value = value + alpha**j * _neighbour_sum(value) * inside
    return value


def _neighbour_sum(values: np.ndarray) -> np.ndarray:
    total = np.zeros_like(values)
    for axis in range(3):
        lead = [slice(None)] * 3
        trail = [slice(None)] * 3
        lead[axis], trail[axis] = slice(1, None), slice(None, -1)
        total[tuple(lead)] += values[tuple(trail)]
        total[tuple(trail)] += values[tuple(lead)]
    return total


def ray_counts(mask: np.ndarray, axis: int, sign: int) -> tuple[np.ndarray, np.ndarray]:
    """For every cell: how many mask cells lie strictly beyond it along (axis, sign), and how many of those
    form one contiguous run starting at its neighbour. Equal counts mean the ray has no gap."""
    oriented = mask if sign > 0 else np.flip(mask, axis)
    cumulative = np.cumsum(oriented, axis=axis, dtype=np.int32)
    total = np.take(cumulative, [-1], axis=axis)
    beyond = total - cumulative
    # run = (index of the first empty cell after t) - t - 1, from a reversed running minimum.
    length = oriented.shape[axis]
    shape = [1, 1, 1]
    shape[axis] = length
    index = np.arange(length, dtype=np.int32).reshape(shape)
    empty_at = np.where(oriented, np.int32(length), index)
    first_empty = np.flip(np.minimum.accumulate(np.flip(empty_at, axis), axis=axis), axis)
    after = np.full_like(first_empty, length)
    lead = [slice(None)] * 3
    trail = [slice(None)] * 3
    lead[axis], trail[axis] = slice(None, -1), slice(1, None)
    after[tuple(lead)] = first_empty[tuple(trail)]
    run = after - index - 1
    if sign < 0:
        beyond, run = np.flip(beyond, axis), np.flip(run, axis)
    return beyond, run


class _Rays:
    """Ray counts of the remainder along all six directions, kept up to date line by line.

    ``beyond[d]`` and ``run[d]`` are the two arrays of :func:`ray_counts` for direction d on the padded grid.
    Taking a piece out of the remainder (or putting it back) changes them only on the grid lines through its
    voxels, so :meth:`update` recomputes just those lines: the cost follows the piece, not the grid.
    """

    def __init__(self, geometry: _Geometry, remainder: np.ndarray):
        self.geometry = geometry
        self.remainder = remainder
        self.beyond: list[np.ndarray] = []
        self.run: list[np.ndarray] = []
        for axis, sign in _AXIS_SIGN:
            beyond, run = ray_counts(remainder, axis, sign)
            self.beyond.append(beyond)
            self.run.append(run)
        # The same arrays seen with each axis last (views, so writes go through), for line updates.
        self._lines = [
            (np.moveaxis(remainder, axis, -1),
             [np.moveaxis(self.beyond[2 * axis + k], axis, -1) for k in (0, 1)],
             [np.moveaxis(self.run[2 * axis + k], axis, -1) for k in (0, 1)])
            for axis in range(3)]

    def update(self, cells: np.ndarray) -> None:
        """Recompute the lines through ``cells`` (flat padded indices) after ``remainder`` changed there."""
        if cells.size == 0:
            return
        padded = self.geometry.padded
        coords = np.unravel_index(cells, padded)
        for axis in range(3):
            a, b = (coords[k] for k in range(3) if k != axis)
            width = padded[2] if axis != 2 else padded[1]
            keys = np.unique(a * width + b)
            i, j = np.divmod(keys, width)
            lines = self._lines[axis][0][i, j, :]
            for direction in (2 * axis, 2 * axis + 1):
                beyond, run = _line_rays(lines, _AXIS_SIGN[direction][1])
                self._lines[axis][1][direction - 2 * axis][i, j, :] = beyond
                self._lines[axis][2][direction - 2 * axis][i, j, :] = run

    def take_out(self, cells: np.ndarray) -> None:
        """Take ``cells`` (flat padded indices) out of the remainder, and their lines with them."""
        self.remainder.ravel()[cells] = False
        self.update(cells)

    def put_back(self, cells: np.ndarray) -> None:
        """Put ``cells`` back into the remainder (undo :meth:`take_out`)."""
        self.remainder.ravel()[cells] = True
        self.update(cells)

    def gapfree(self, direction: int) -> np.ndarray:
        """Remainder voxels whose ray along ``direction`` is one contiguous run (boolean, padded shape)."""
        return self.remainder & (self.beyond[direction] == self.run[direction])


def _line_rays(lines: np.ndarray, sign: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`ray_counts` for a stack of lines (rows of a 2-D boolean array), along the rows."""
    oriented = lines if sign > 0 else lines[:, ::-1]
    length = lines.shape[1]
    cumulative = np.cumsum(oriented, axis=1, dtype=np.int32)
    beyond = cumulative[:, -1:] - cumulative
    index = np.arange(length, dtype=np.int32)
    empty_at = np.where(oriented, np.int32(length), index)
    first_empty = np.minimum.accumulate(empty_at[:, ::-1], axis=1)[:, ::-1]
    after = np.full_like(first_empty, length)
    after[:, :-1] = first_empty[:, 1:]
    run = after - index - 1
    if sign < 0:
        beyond, run = beyond[:, ::-1], run[:, ::-1]
    return beyond, run


class _Geometry:
    """Flat indexing of the grid padded by one empty cell on every side, so neighbours never wrap."""

    def __init__(self, shape: tuple[int, int, int]):
        self.shape = shape
        self.padded = (shape[0] + 2, shape[1] + 2, shape[2] + 2)
        sy, sz = self.padded[1], self.padded[2]
        self.offsets = (sy * sz, -sy * sz, sz, -sz, 1, -1)
        self.size = int(np.prod(self.padded))
        # The 26 cells around a cell, and which of them are face neighbours of each other, for the local
        # test that removing a cell keeps the remainder connected.
        around = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)]
        self.around = tuple(a * sy * sz + b * sz + c for a, b, c in around)
        position = {cell: n for n, cell in enumerate(around)}
        self.around_links = tuple(
            tuple(position[(a + da, b + db, c + dc)]
                  for da, db, dc in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))
                  if (a + da, b + db, c + dc) in position)
            for a, b, c in around)
        self.around_faces = tuple(position[f] for f in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)))

    def pad(self, array: np.ndarray) -> np.ndarray:
        return np.pad(array, 1)

    def unpad(self, flat: np.ndarray) -> np.ndarray:
        return flat.reshape(self.padded)[1:-1, 1:-1, 1:-1]

    def coords(self, flat_index: int) -> tuple[int, int, int]:
        i, rest = divmod(flat_index, self.padded[1] * self.padded[2])
        j, k = divmod(rest, self.padded[2])
        return i, j, k


class _RemainderView:
    """Everything the growth of one piece needs about the current remainder R, for a removal direction d.

    Hot loops read plain Python lists: a per-element numpy read costs more than the work it guards.
    """

    def __init__(self, geometry: _Geometry, rays: _Rays, access: np.ndarray | list[float], direction: int,
                 in_r: list[bool] | None = None):
        """``access`` (the growth cost per voxel) and ``in_r`` (the remainder as a flat list) may be given
        as lists, shared by the views of one remainder."""
        self.geometry = geometry
        self.remainder = rays.remainder
        self.direction = direction
        opposite = direction ^ 1
        self.in_r = rays.remainder.ravel().tolist() if in_r is None else in_r
        self.beyond = rays.beyond[direction].ravel().tolist()
        self.behind = rays.beyond[opposite].ravel().tolist()
        self.gapfree = (rays.beyond[direction] == rays.run[direction]).ravel().tolist()
        self.access = access if isinstance(access, list) else access.ravel().tolist()
        self.step = geometry.offsets[direction]

    def closure(self, voxel: int) -> list[int]:
        """The voxel and every remainder voxel beyond it along d: what must leave with it."""
        return [voxel] + self._walk(voxel, self.step, self.beyond[voxel])

    def shadow(self, voxel: int) -> list[int]:
        """The voxel and every remainder voxel behind it along d: whatever would drag it along."""
        return [voxel] + self._walk(voxel, -self.step, self.behind[voxel])

    def _walk(self, voxel: int, step: int, count: int) -> list[int]:
        found: list[int] = []
        u = voxel
        in_r = self.in_r
        while len(found) < count:
            u += step
            if in_r[u]:
                found.append(u)
        return found


#: Answers of the 3x3x3 connectivity test by neighbourhood pattern; a pure function, so shared by all runs.
_LOCAL_CACHE: dict[tuple[bool, ...], bool] = {}


def _locally_connected(g: _Geometry, rest: tuple[bool, ...]) -> bool:
    """Are the face neighbours present in ``rest`` (the 26 cells around a cell) face-connected among the 26?"""
    faces = [n for n in g.around_faces if rest[n]]
    if len(faces) <= 1:
        return True
    reached = {faces[0]}
    stack = [faces[0]]
    while stack:
        n = stack.pop()
        for m in g.around_links[n]:
            if rest[m] and m not in reached:
                reached.add(m)
                stack.append(m)
    return all(f in reached for f in faces)


class _Growth:
    """One attempt at growing piece B inside the remainder, with its anchors."""

    def __init__(self, view: _RemainderView, target: int, cap: int, beta: float, rng: np.random.Generator):
        self.view = view
        self.target = target
        self.cap = cap
        self.beta = beta
        self.rng = rng
        self.members: list[int] = []
        self.in_piece = bytearray(view.geometry.size)
        self.forbidden = bytearray(view.geometry.size)
        self.anchors: list[int] = []

    # -- membership -----------------------------------------------------------------------------------
    def allowed(self, voxel: int) -> bool:
        v = self.view
        return bool(v.in_r[voxel] and not self.in_piece[voxel] and not self.forbidden[voxel])

    def added_by(self, voxel: int) -> list[int] | None:
        """What taking ``voxel`` brings along: its ray closure, plus short paths that join any part of the
        closure lying beyond a gap back to the piece. None when such a part cannot be joined."""
        view = self.view
        closure = view.closure(voxel)
        added = [u for u in closure if not self.in_piece[u]]
        step = view.step
        if all(b - a == step for a, b in zip(closure, closure[1:])):
            return added
        return self.join_segments(added)

    def join_segments(self, added: list[int]) -> list[int] | None:
        offsets = self.view.geometry.offsets
        group = set(added)
        attached: set[int] = set()
        # Grow the attached set from the voxels that touch the piece (or the first voxel, for a seed).
        frontier = [u for u in added if any(self.in_piece[u + o] for o in offsets)] or added[:1]
        self._spread(frontier, group, attached)
        loose = [u for u in added if u not in attached]
        extra: list[int] = []
        while loose:
            # Only the attached voxels (and the piece) are targets: a loose segment reaching itself or
            # another loose segment is not joined to the piece.
            path = self.short_path(loose[0], attached)
            if path is None:
                return None
            for w in path:
                for x in self.view.closure(w):
                    if not self.in_piece[x] and x not in group:
                        group.add(x)
                        extra.append(x)
            self._spread([loose[0]] + path, group, attached)
            loose = [u for u in group if u not in attached]
        return extra + added

    def _spread(self, frontier: list[int], group: set[int], attached: set[int]) -> None:
        """Flood ``attached`` from ``frontier`` through face neighbours that are in ``group``."""
        offsets = self.view.geometry.offsets
        while frontier:
            u = frontier.pop()
            if u in attached:
                continue
            attached.add(u)
            frontier.extend(w for w in (u + o for o in offsets) if w in group and w not in attached)

    def short_path(self, start: int, attached: set[int], depth: int = 4) -> list[int] | None:
        """Gap-free voxels joining ``start`` to the piece or to an ``attached`` voxel, at most ``depth`` long
        (the path excludes ``start`` and the voxel reached)."""
        view = self.view
        offsets = view.geometry.offsets
        parent = {start: -1}
        level = [start]
        for _ in range(depth):
            nxt = []
            for u in level:
                for o in offsets:
                    w = u + o
                    if w in parent:
                        continue
                    if self.in_piece[w] or w in attached:
                        path = []
                        while u != start:
                            path.append(u)
                            u = parent[u]
                        return path
                    if self.allowed(w) and view.gapfree[w]:
                        parent[w] = u
                        nxt.append(w)
            level = nxt
        return None

    def add(self, voxels: list[int]) -> None:
        for u in voxels:
            if not self.in_piece[u]:
                self.in_piece[u] = 1
                self.members.append(u)

    def in_rest(self, voxel: int) -> bool:
        return bool(self.view.in_r[voxel] and not self.in_piece[voxel])

    def keeps_rest_connected(self, voxel: int) -> bool:
        """Does the remainder stay connected once ``voxel`` is taken? Sufficient tests only: first whether
        its remainder neighbours stay face-connected inside its 3x3x3 block, then whether a bounded search
        through the remainder joins them anyway (thin walls left by earlier pieces often only connect
        around a corner)."""
        g = self.view.geometry
        in_r, in_piece = self.view.in_r, self.in_piece
        rest = tuple(in_r[voxel + o] and not in_piece[voxel + o] for o in g.around)
        local = _LOCAL_CACHE.get(rest)
        if local is None:
            local = _locally_connected(g, rest)
            if len(_LOCAL_CACHE) > 500_000:
                _LOCAL_CACHE.clear()
            _LOCAL_CACHE[rest] = local
        if local:
            return True
        return self.joined_around(voxel)

    def joined_around(self, voxel: int) -> bool:
        """Bounded breadth-first search in the remainder without ``voxel``, from one of its face neighbours
        until all of them are reached."""
        offsets = self.view.geometry.offsets
        in_r, in_piece = self.view.in_r, self.in_piece
        targets = {voxel + o for o in offsets if in_r[voxel + o] and not in_piece[voxel + o]}
        start = targets.pop()
        seen = {voxel, start}
        queue = deque([start])
        budget = CONNECT_BUDGET
        while queue and budget > 0:
            u = queue.popleft()
            budget -= 1
            for o in offsets:
                w = u + o
                if w in seen or not in_r[w] or in_piece[w]:
                    continue
                if w in targets:
                    targets.discard(w)
                    if not targets:
                        return True
                seen.add(w)
                queue.append(w)
        return False

    def try_add(self, voxels: list[int]) -> bool:
        """Add ``voxels`` (a voxel and its run, in that order) only if the remainder stays connected."""
        taken = []
        for u in reversed(voxels):
            if self.in_piece[u]:
                continue
            if not self.keeps_rest_connected(u):
                for t in taken:
                    self.in_piece[t] = 0
                return False
            self.in_piece[u] = 1
            taken.append(u)
        self.members.extend(reversed(taken))
        return True

    # -- anchors ----------------------------------------------------------------------------------------
    def shadow_ok(self, anchor: int, extra: set[int] | None = None) -> bool:
        """True when no piece voxel (or voxel of ``extra``) would drag ``anchor`` along when leaving."""
        for u in self.view.shadow(anchor):
            if self.in_piece[u] or (extra is not None and u in extra):
                return False
        return True

    def fix_anchor(self, anchor: int) -> None:
        """Keep ``anchor`` in the remainder for good, and everything whose ray along d would reach it."""
        self.anchors.append(anchor)
        for u in self.view.shadow(anchor):
            self.forbidden[u] = 1

    def line_anchor(self, start: int, direction: int, extra: set[int] | None = None) -> tuple[int, int]:
        """Walk from ``start`` (a remainder voxel next to the piece) along ``direction`` while the voxels stay
        in the remainder and free; return (anchor, line length). Along d itself the nearest voxel is the only
        safe anchor, since a later run from the line would swallow a farther one."""
        v = self.view
        if direction == v.direction:
            return start, 1
        offset = v.geometry.offsets[direction]
        anchor, length = start, 1
        u = start + offset
        while v.in_r[u] and not self.in_piece[u] and not (extra and u in extra) and self.shadow_ok(u, extra):
            anchor, length = u, length + 1
            u += offset
        return anchor, length

    def anchor_from(self, movers: list[int], direction: int, exclude_fixed: bool = False) -> bool:
        """Block ``direction`` with a line anchored next to one of ``movers``; the longest line wins."""
        v = self.view
        offset = v.geometry.offsets[direction]
        best: tuple[int, int] | None = None
        for p in movers:
            q = p + offset
            if not v.in_r[q] or self.in_piece[q]:
                continue
            if not self.shadow_ok(q):
                continue
            anchor, length = self.line_anchor(q, direction)
            score = length + self.rng.random() * 0.5
            if best is None or score > best[1]:
                best = (anchor, score)
        if best is None:
            return False
        self.fix_anchor(best[0])
        return True

    def blocked_by_remainder(self, direction: int) -> bool:
        """Is the piece already blocked along ``direction`` by an anchored line? (bookkeeping shortcut)"""
        offset = self.view.geometry.offsets[direction]
        return any(self.forbidden[p + offset] for p in self.members)

    def blocking_path(self, direction: int) -> bool:
        """Grow a cheap shortest path from the piece to a voxel whose ``direction``-neighbour can be anchored."""
        v = self.view
        offsets = v.geometry.offsets
        offset = offsets[direction]
        parent: dict[int, int] = {}
        # Path lengths: a path brings at least its own voxels, so none longer than the room left under the
        # cap can give a candidate, and the search stops there (the same candidates, found sooner).
        length: dict[int, int] = {}
        room = self.cap - len(self.members)
        queue: deque[int] = deque()
        for p in self.members:
            for o in offsets:
                u = p + o
                if u not in parent and self.allowed(u) and v.gapfree[u]:
                    parent[u] = -1
                    length[u] = 1
                    queue.append(u)
        candidates: list[tuple[float, float, list[int], int]] = []
        while queue and len(candidates) < BLOCKING_CANDIDATES:
            u = queue.popleft()
            q = u + offset
            if v.in_r[q] and not self.in_piece[q]:
                path = [u]
                while parent[path[-1]] != -1:
                    path.append(parent[path[-1]])
                added: list[int] = []
                seen: set[int] = set()
                for w in path:
                    for x in self.view.closure(w):
                        if x not in seen and not self.in_piece[x]:
                            seen.add(x)
                            added.append(x)
                if q not in seen and len(self.members) + len(added) <= self.cap and self.shadow_ok(q, seen):
                    anchor, _ = self.line_anchor(q, direction, seen)
                    cost = sum(v.access[x] for x in added)
                    candidates.append((cost, self.rng.random(), added, anchor))
            if length[u] >= room:
                continue
            for o in offsets:
                w = u + o
                if w not in parent and self.allowed(w) and v.gapfree[w]:
                    parent[w] = u
                    length[w] = length[u] + 1
                    queue.append(w)
        for cost, _, added, anchor in sorted(candidates, key=lambda c: (c[0], c[1])):
            if self.try_add(added):
                self.fix_anchor(anchor)
                return True
        return False

    # -- expansion --------------------------------------------------------------------------------------
    def expand(self) -> None:
        """Add voxels next to the piece with probability ~ s^-beta until it reaches its target size."""
        v = self.view
        offsets = v.geometry.offsets
        weights: dict[int, float] = {}

        def consider(u: int) -> None:
            if u not in weights and self.allowed(u):
                s = sum(v.access[x] for x in v.closure(u) if not self.in_piece[x])
                weights[u] = max(s, 1e-6) ** (-self.beta)

        for p in self.members:
            for o in offsets:
                consider(p + o)
        while len(self.members) < self.target and weights:
            keys = list(weights)
            w = np.fromiter(weights.values(), dtype=np.float64, count=len(keys))
            cumulative = np.cumsum(w)
            pick = keys[int(np.searchsorted(cumulative, self.rng.random() * cumulative[-1], side="right"))
                        if cumulative[-1] > 0 else 0]
            del weights[pick]
            if not self.allowed(pick):
                continue
            added = self.added_by(pick)
            if added is None or len(self.members) + len(added) > self.cap or not self.try_add(added):
                continue
            for x in added:
                weights.pop(x, None)
                for o in offsets:
                    consider(x + o)


class _Partitioner:
    """Runs the search: pieces one after another, with retries, back-ups and restarts."""

    def __init__(self, grid: VoxelGrid, options: PartitionOptions, progress: ProgressCallback | None):
        self.options = options
        self.geometry = _Geometry(grid.shape)
        self.filled = self.geometry.pad(grid.filled.astype(bool))
        self.total = int(self.filled.sum())
        self.progress = progress
        self.best = 0
        self.last_min = LAST_MIN
        self.depth_power = DEPTH_POWER
        self.replans = 0   # re-plans of the current search: its last piece's share is STALL_LAST_GROWTH ** replans
        self.model_depth = ndimage.distance_transform_cdt(self.filled, metric="taxicab").astype(np.float64)
        # Layered cutting (the onion order and the half-target rule) only on models thicker than their pieces.
        self.layered = _thicker_than_pieces(float(self.model_depth.max()), self.total, options.pieces)
        self.key_direction = DIRECTION_NAMES.index(options.key_direction)
        self.stats = {"restarts": 0, "backups": 0, "failed_pieces": 0, "replans": 0, "drained_voxels": 0}
        self.grid = grid   # [records] for the growth runs of grown()
        self.exact_allowed = True   # [records] False in the growth runs that the exact extension starts from

    # -- driver -----------------------------------------------------------------------------------------
    def run(self) -> list[tuple[np.ndarray, int]]:
        options = self.options
        deadline = time.monotonic() + options.time_limit
        exact = self.total <= EXTEND_MAX_VOXELS and self.exact_allowed   # [records]
        jobs = self.processes()
        if jobs > 1 and not exact:
            return self.run_parallel(deadline, jobs)
        restart = 0
        while True:
            pieces = self.restart_attempt(restart, deadline)
            if pieces is not None:
                return pieces
            restart += 1
            self.stats["restarts"] = restart
            if exact and restart >= EXACT_AFTER_RESTARTS:
                pieces = self.exact(deadline)
                if pieces is not None:
                    return pieces
                exact = False
            if time.monotonic() > deadline:
                self.give_up()

    def processes(self) -> int:
        """How many processes the restarts and the exact tries may use: ``PartitionOptions.jobs``, or every
        core when it is None."""
        from ..parallel import default_jobs

        return default_jobs() if self.options.jobs is None else self.options.jobs

    def give_up(self) -> NoReturn:
        """Raise UnreachableError with the most pieces reached (the time limit has passed)."""
        options = self.options
        raise UnreachableError(
            f"could not cut {options.pieces} pieces within {param('time_limit', format(options.time_limit, 'g'))} s "
            f"(best: {self.best} pieces from {self.total} voxels); use more {param('voxels')}, fewer {param('pieces')} "
            f"or a longer {param('time_limit')}",
            best_pieces=self.best,
        )

    def restart_attempt(self, restart: int, deadline: float) -> list[tuple[np.ndarray, int]] | None:
        """Search number ``restart``: its random stream and (on small models) its plan depend on
        ``restart`` alone, so every restart is the same whichever process runs it, and whenever."""
        rng = np.random.default_rng([self.options.seed, restart])
        if self.total <= PORTFOLIO_MAX_VOXELS:
            self.last_min = LAST_MIN_CYCLE[restart % len(LAST_MIN_CYCLE)]
            self.depth_power = DEPTH_POWER_CYCLE[restart % len(DEPTH_POWER_CYCLE)]
        return self.attempt(rng, deadline)

    def run_parallel(self, deadline: float, jobs: int) -> list[tuple[np.ndarray, int]]:
        """The restarts of :meth:`run` on ``jobs`` processes (:func:`interlock.parallel.first_stop`): restart
        r runs on process r mod jobs, and the lowest restart that succeeds wins once every lower one has
        failed, so the puzzle is the serial run's whenever both find one. Only the first process reports
        progress. Not used while the exact solver may run (it depends on the best depth of earlier restarts)."""
        from ..parallel import first_stop

        progress = self.progress

        def one(restart: int) -> tuple[bool, tuple]:
            self.progress = progress if restart % jobs == 0 else None
            before = dict(self.stats)
            pieces = self.restart_attempt(restart, deadline)
            spent = {k: self.stats[k] - before.get(k, 0)
                     for k in ("backups", "failed_pieces", "replans", "drained_voxels")}
            stop = pieces is not None or time.monotonic() > deadline
            return stop, (pieces, self.best, spent)

        restart, (pieces, best, spent), earlier = first_stop(one, jobs, stagger=PARALLEL_AFTER)
        self.progress = progress
        for _, earlier_best, earlier_spent in earlier + [(None, best, spent)]:
            self.best = max(self.best, earlier_best)
            for key, value in earlier_spent.items():
                self.stats[key] += value
        self.stats["restarts"] = restart + (pieces is None)
        if pieces is None:
            self.give_up()
        if progress is not None:   # the bar of this process has not seen the winning restart
            progress(len(pieces) - 1, self.options.pieces)
        return pieces

    def exact(self, deadline: float) -> list[tuple[np.ndarray, int]] | None:
        """Hand the puzzle to the exact solver (:mod:`interlock.core.partition_exact`): a portfolio of
        tries on ``jobs`` processes (:func:`interlock.parallel.first_stop`), each bounded by deterministic
        budgets, and the first in order that finds or proves something wins. None when all run out of
        budget; raises UnreachableError when one proves that no puzzle exists."""
        count = self.options.pieces
        if deadline - time.monotonic() <= 0:
            return None
        # imports OR-Tools (~1 s): only when the exact solver runs
        from ..parallel import first_stop
        from .partition_exact import EXTEND_DEPTH, ExactResult, reach_by_extension, solve_puzzle

        def extension(grower: Callable[[int, float], tuple[np.ndarray, tuple[int, ...]] | None]
                      ) -> Callable[[], ExactResult]:
            # a share of the time left when the try starts, so that a serial run keeps time for the next
            return lambda: reach_by_extension(
                self.filled, count, self.key_direction, grower,
                time.monotonic() + EXTEND_SHARE * (deadline - time.monotonic()), seed=self.options.seed)

        # [records] The tries, in order: a grown puzzle of fewer pieces extended exactly (only when the
        # growth search came within EXTEND_DEPTH pieces); the whole-grid model, which alone can prove
        # that no puzzle exists; on a model not cut in layers, the extension of puzzles grown in layers
        # (other first pieces, from which other counts are reached: the 4^3 cube's 9 pieces only from
        # these). On two processes the first and third run one after the other beside the second.
        tries: list[tuple[str, Callable[[], ExactResult]]] = []
        near = self.best >= count - EXTEND_DEPTH
        if near:
            tries.append(("extension", extension(self.grown)))
        if self.total <= EXACT_MAX_VOXELS:
            tries.append(("exact", lambda: solve_puzzle(
                self.filled, count, self.key_direction, budget=EXACT_BUDGET,
                time_limit=deadline - time.monotonic(), seed=self.options.seed)))
        if near and not self.layered:
            tries.append(("extension_in_layers", extension(partial(self.grown, in_layers=True))))
        if not tries:
            return None

        def one(index: int) -> tuple[bool, tuple[str, ExactResult] | None]:
            if index >= len(tries) or time.monotonic() >= deadline:
                return True, None
            name, solve = tries[index]
            result = solve()
            return result.status != "unknown", (name, result)

        _, last, earlier = first_stop(one, min(self.processes(), len(tries)))
        for name, result in earlier + ([last] if last is not None else []):
            self.stats[name] = result.status
        if last is None:
            return None
        result = last[1]
        if result.status == "infeasible":
            raise UnreachableError(
                f"could not cut {count} pieces (best: {self.best} pieces from {self.total} voxels): an "
                f"exhaustive search proves that no {count}-piece puzzle with the key sliding "
                f"{self.options.key_direction} exists at this resolution; use more {param('voxels')} or fewer {param('pieces')}",
                best_pieces=self.best)
        if result.status != "found":
            return None
        flat = result.labels.ravel()
        pieces = [(np.flatnonzero(flat == n + 1), d) for n, d in enumerate(result.directions)]
        pieces.append((np.flatnonzero(flat == count), -1))
        return pieces

    def grown(self, count: int, time_limit: float, in_layers: bool = False
              ) -> tuple[np.ndarray, tuple[int, ...]] | None:
        """[records] A ``count``-piece puzzle by the growth search alone (labels on the padded grid,
        directions), or None when it is not found within ``time_limit`` seconds. ``in_layers`` cuts it in
        layers whatever the model's depth (otherwise as :func:`cuts_in_layers` says)."""
        search = _Partitioner(self.grid, replace(self.options, pieces=count, time_limit=time_limit, jobs=1), None)
        search.exact_allowed = False
        search.layered = search.layered or in_layers
        try:
            pieces = search.run()
        except UnreachableError:
            return None
        return _piece_labels(self.geometry.size, pieces).reshape(self.filled.shape), tuple(d for _, d in pieces[:-1])

    def attempt(self, rng: np.random.Generator, deadline: float) -> list[tuple[np.ndarray, int]] | None:
        """One search from scratch; None when it backs up past the key or runs out of patience."""
        count = self.options.pieces
        pieces: list[tuple[np.ndarray, int]] = []
        self.replans = 0
        remainder = self.filled.copy()
        rays = _Rays(self.geometry, remainder)
        failures_at: dict[int, int] = {}
        backups = 0
        deepest, stalled = 0, 0
        while len(pieces) < count - 1:
            if time.monotonic() > deadline:
                return None
            level = len(pieces)
            piece = self.extract(rays, pieces, rng)
            if piece is not None:
                # extract leaves the accepted piece taken out of the remainder (and its rays).
                pieces.append(piece)
                if len(pieces) % DRAIN_EVERY == 0 and len(pieces) < count - 2:
                    self.drain(pieces, rays)
                if len(pieces) > deepest:
                    deepest, stalled = len(pieces), 0
                # [P1..Pj, Rj] is itself a recursive interlocking puzzle of j + 1 pieces.
                self.best = max(self.best, len(pieces) + 1)
                if self.progress is not None:
                    self.progress(len(pieces), count)
                continue
            self.stats["failed_pieces"] += 1
            failures_at[level] = failures_at.get(level, 0) + 1
            if level == 0 or backups > ATTEMPT_BACKUPS * count:
                return None
            undo = min(level, 1 + failures_at[level] // 3)
            stalled += 1
            if stalled > STALL_BACKUPS:
                # The chain of pieces ran into a dead end that local re-cuts do not get out of: re-cut the
                # last fifth with the pieces to come planned smaller; after STALL_REPLANS such re-plans, the
                # next restart.
                self.replans += 1
                self.stats["replans"] += 1
                if self.replans > STALL_REPLANS:
                    return None
                undo = min(level, max(undo, int(level * STALL_UNDO)))
                stalled = 0
                deepest = level - undo
                for k in list(failures_at):
                    if k > level - undo:
                        del failures_at[k]
            for _ in range(undo):
                cells, _ = pieces.pop()
                rays.put_back(cells)
            backups += 1
            self.stats["backups"] += 1
            if self.progress is not None:
                self.progress(len(pieces), count)
        last = np.flatnonzero(remainder.ravel())
        pieces.append((last, -1))
        return pieces

    def drain(self, pieces: list[tuple[np.ndarray, int]], rays: _Rays) -> None:
        """Give the remainder's walls one voxel thin to the earlier pieces beside them (DRAIN_EVERY,
        :func:`interlock.core.balance.drain_walls`): ``pieces`` gain the voxels, which ``rays`` takes out of the
        remainder (only the lines through them are recomputed)."""
        remainder_label = len(pieces) + 1
        labels = _piece_labels(self.geometry.size, pieces)
        labels[rays.remainder.ravel()] = remainder_label
        drained, moves = drain_walls(labels.reshape(rays.remainder.shape), [d for _, d in pieces],
                                     int(DRAIN_CAP * self.total / self.options.pieces))
        moved = np.flatnonzero(drained.ravel() != labels)
        receivers = drained.ravel()[moved]   # only the remainder gives, so each is an earlier piece
        for label in np.unique(receivers).tolist():
            cells, direction = pieces[label - 1]
            pieces[label - 1] = (np.union1d(cells, moved[receivers == label]), direction)
        rays.take_out(moved)
        self.stats["drained_voxels"] += moves

    # -- one piece --------------------------------------------------------------------------------------
    def extract(self, rays: _Rays, pieces: list[tuple[np.ndarray, int]],
                rng: np.random.Generator) -> tuple[np.ndarray, int] | None:
        """Grow the next piece in ``rays.remainder``; on success take it out of the remainder (and update
        ``rays``) and return (cells, direction), else leave both unchanged and return None."""
        remainder = rays.remainder
        left = self.options.pieces - len(pieces)
        size = int(remainder.sum())
        # Plan the sizes: the pieces left share the remainder evenly, the last one counting as several.
        last_weight = _first_last_weight(self.options.pieces, self.last_min) * STALL_LAST_GROWTH**self.replans
        target = max(1, int(round(_planned_size(size, left, last_weight))))
        cap = max(target + 2, int(target * 1.5))
        access = accessibility(remainder, self.options.alpha, self.options.accessibility_passes)
        depth = ndimage.distance_transform_cdt(remainder, metric="taxicab").astype(np.float64)
        cost = access * depth**self.depth_power
        if self.layered:
            layer = self.model_depth - self.model_depth[remainder].min()
            cost *= np.exp(ONION_GROWTH * np.minimum(layer, ONION_LAYERS))
        if not pieces:
            pool = self.key_seeds(remainder, cost, rng)
        else:
            pool = [(v, d) for v, d, _ in self.later_seeds(rays, cost, pieces[-1], rng, target)]
        views: dict[int, _RemainderView] = {}
        shared: tuple[list, list] | None = None
        small = size <= SMALL_REMAINDER
        # The last cut (one piece, then the last piece) looks through every seed for a piece of at least
        # MIN_SHARE of its target and otherwise takes the largest it found: nothing is planned after it, and
        # balancing can seldom fill up a small piece there (the 12^3 cube at 50 pieces, seed 1, kept a
        # 1-voxel piece there). Earlier cuts keep taking the first piece found: waiting for a bigger one
        # under every first plan lost the 3x3x12 cylinder at 12 pieces (not reached in 60 s, 2.4 s without).
        final = left == 2
        fallback: tuple[np.ndarray, int] | None = None
        for seed_voxel, direction in (pool if small or final else pool[:SEEDS_PER_PIECE]):
            if direction not in views:
                if shared is None:
                    shared = (cost.ravel().tolist(), remainder.ravel().tolist())
                views[direction] = _RemainderView(self.geometry, rays, shared[0], direction, shared[1])
            view = views[direction]
            for _ in range(SMALL_GROWTHS if small else GROWTHS_PER_SEED):
                growth = self.grow(view, seed_voxel, pieces, target, cap, rng)
                if growth is None:
                    continue
                if self.replans == 0 and self.layered and len(growth.members) < MIN_SHARE * target:
                    continue   # too small for the first plan (a re-planned search takes what it gets)
                cells = self.finish(growth, rays, pieces)
                if cells is None:
                    continue
                # finish took the piece out; look one piece ahead: a piece that leaves the next one no
                # seed is a dead end.
                if left > 2 and not self.next_seed_exists(rays, (cells, direction)):
                    rays.put_back(cells)
                    continue
                if final and cells.size < MIN_SHARE * target:
                    if fallback is None or cells.size > fallback[0].size:
                        fallback = (cells, direction)
                    rays.put_back(cells)
                    continue
                return cells, direction
        if fallback is not None:
            rays.take_out(fallback[0])
        return fallback

    def key_seeds(self, remainder: np.ndarray, access: np.ndarray,
                  rng: np.random.Generator) -> list[tuple[int, int]]:
        """Surface voxels with a free ray along the key direction, preferring exactly one exposed side."""
        d = self.key_direction
        axis, sign = _AXIS_SIGN[d]
        beyond, _ = ray_counts(remainder, axis, sign)
        top = remainder & (beyond == 0)
        exposed_sides = np.zeros(remainder.shape, dtype=np.int8)
        for e, (ax, sg) in enumerate(_AXIS_SIGN):
            if ax == axis:
                continue
            exposed_sides += remainder & ~np.roll(remainder, -sg, axis=ax)
        ranked = []
        for wanted in (1, 2, 0, 3, 4):
            cells = np.flatnonzero((top & (exposed_sides == wanted)).ravel())
            if cells.size:
                ranked.append(cells[rng.permutation(cells.size)])
        order = np.concatenate(ranked) if ranked else np.empty(0, dtype=np.int64)
        return [(int(c), d) for c in order]

    def later_seeds(self, rays: _Rays, access: np.ndarray, previous: tuple[np.ndarray, int],
                    rng: np.random.Generator | None, target: float) -> list[tuple[int, int, int]]:
        """Remainder voxels touching the previous piece across a face whose normal d is perpendicular to its
        direction, with nothing of the remainder beyond them along d, as (seed, d, room).

        ``room`` is the size of the region the piece could grow in without crossing a gap: the face-connected
        component around the seed of the voxels whose ray along d is one contiguous run. Seeds with room for
        ``target`` voxels come first, then those blocked on more sides, then low accessibility. Rooms are
        counted by a breadth-first search that stops at ``target`` voxels (only that comparison matters),
        so the cost follows the pieces, not the grid."""
        remainder = rays.remainder
        prev_cells, prev_direction = previous
        prev_axis = _AXIS_SIGN[prev_direction][0]
        flat_remainder = remainder.ravel()
        access_flat = access.ravel()
        found: list[tuple] = []
        for d, (axis, sign) in enumerate(_AXIS_SIGN):
            if axis == prev_axis:
                continue
            offset = self.geometry.offsets[d]
            # The seed s has s + d in the previous piece, so s = p - d.
            seeds = prev_cells - offset
            seeds = seeds[flat_remainder[seeds]]
            if seeds.size == 0:
                continue
            # (b): the previous piece must keep a remainder neighbour along d.
            if not flat_remainder[prev_cells + offset].any():
                continue
            seeds = np.unique(seeds[rays.beyond[d].ravel()[seeds] == 0])
            if seeds.size == 0:
                continue
            rooms = _rooms(self.geometry, rays.gapfree(d), seeds.tolist(), target)
            for s, room in zip(seeds.tolist(), rooms):
                # Directions in which the seed alone is already blocked need no blocking path.
                open_sides = sum(1 for e, o in enumerate(self.geometry.offsets)
                                 if e != d and not flat_remainder[s + o])
                jitter = 1.0 if rng is None else 0.75 + 0.5 * rng.random()
                found.append((room < target, open_sides, access_flat[s] * jitter, s, d, room))
        found.sort()
        return [(s, d, room) for *_, s, d, room in found]

    def next_seed_exists(self, rays: _Rays, previous: tuple[np.ndarray, int]) -> bool:
        """Look one piece ahead: does the remainder in ``rays`` (the piece ``previous`` already taken out)
        offer the next piece a seed (see :meth:`later_seeds`)?"""
        flat_remainder = rays.remainder.ravel()
        prev_cells, prev_direction = previous
        prev_axis = _AXIS_SIGN[prev_direction][0]
        for d, (axis, _) in enumerate(_AXIS_SIGN):
            if axis == prev_axis:
                continue
            offset = self.geometry.offsets[d]
            if not flat_remainder[prev_cells + offset].any():
                continue
            seeds = prev_cells - offset
            seeds = seeds[flat_remainder[seeds]]
            if (rays.beyond[d].ravel()[seeds] == 0).any():
                return True
        return False

    def grow(self, view: _RemainderView, seed_voxel: int, pieces: list[tuple[np.ndarray, int]],
             target: int, cap: int, rng: np.random.Generator) -> _Growth | None:
        growth = _Growth(view, target, cap, self.options.beta, rng)
        if not growth.allowed(seed_voxel):
            return None
        seed_run = growth.added_by(seed_voxel)
        if seed_run is None or not growth.try_add(seed_run):
            return None
        d = view.direction
        if pieces:
            # (b): a voxel of the previous piece with a remainder neighbour along d, anchored.
            prev_cells = pieces[-1][0].tolist()
            if not growth.anchor_from(prev_cells, d):
                return None
        blocked_directions = [e for e in range(6) if e != d]
        rng.shuffle(blocked_directions)
        pending = []
        for e in blocked_directions:
            if not growth.anchor_from(growth.members, e):
                pending.append(e)
        for e in pending:
            if growth.blocked_by_remainder(e):
                continue
            if not growth.anchor_from(growth.members, e) and not growth.blocking_path(e):
                return None
        growth.expand()
        return growth

    def finish(self, growth: _Growth, rays: _Rays, pieces: list[tuple[np.ndarray, int]]) -> np.ndarray | None:
        """Take the grown piece out of the remainder (updating ``rays``) when it is valid and return its
        cells; otherwise leave both unchanged and return None.

        The remainder stays connected by construction (every voxel enters the piece through
        :meth:`_Growth.try_add`, which keeps the remainder neighbours of the voxel connected), so no global
        flood fill is needed; :func:`_piece_is_valid` checks the rest from the voxel sets."""
        cells = np.array(sorted(growth.members), dtype=np.int64)
        remainder = rays.remainder
        if cells.size >= int(np.count_nonzero(remainder)):
            return None
        rays.take_out(cells)
        if not _piece_is_valid(self.geometry, cells, rays, pieces, growth.view.direction):
            rays.put_back(cells)
            return None
        return cells


def _piece_labels(size: int, pieces: list[tuple[np.ndarray, int]]) -> np.ndarray:
    """Flat int32 labels of ``size`` cells: 1..K for the cells of ``pieces`` (flat indices, in order), 0 elsewhere."""
    labels = np.zeros(size, dtype=np.int32)
    for index, (cells, _) in enumerate(pieces, start=1):
        labels[cells] = index
    return labels


def _rooms(geometry: _Geometry, gapfree: np.ndarray, seeds: list[int], target: float) -> list[int]:
    """For each seed, the size of its face-connected component of ``gapfree``, counted up to ``target``
    (a component that reaches ``target`` is reported as that many). One search per component."""
    free = gapfree.ravel().tobytes()
    offsets = geometry.offsets
    room: dict[int, int] = {}
    cap = max(1, int(np.ceil(target)))
    result = []
    for s in seeds:
        if s not in room:
            seen = {s}
            queue = deque([s])
            while queue and len(seen) < cap:
                u = queue.popleft()
                for o in offsets:
                    w = u + o
                    if free[w] and w not in seen:
                        seen.add(w)
                        queue.append(w)
            size = min(len(seen), cap)
            for u in seen:
                room[u] = size
        result.append(room[s])
    return result


def _piece_is_valid(geometry: _Geometry, cells: np.ndarray, rays: _Rays,
                    pieces: list[tuple[np.ndarray, int]], direction: int) -> bool:
    """Check (r), (c), (a), (b) and the piece's connectivity directly from the voxel sets, whatever the
    growth bookkeeping says; ``rays`` describes the rest, the piece already taken out."""
    flat_rest = rays.remainder.ravel()
    offsets = geometry.offsets
    if rays.beyond[direction].ravel()[cells].any():
        return False
    for e in range(6):
        if e != direction and not flat_rest[cells + offsets[e]].any():
            return False
    if pieces:
        prev_cells = pieces[-1][0]
        if not np.isin(cells + offsets[direction], prev_cells).any():
            return False
        if not flat_rest[prev_cells + offsets[direction]].any():
            return False
    members = set(cells.tolist())
    start = next(iter(members))
    reached = {start}
    stack = [start]
    while stack:
        u = stack.pop()
        for o in offsets:
            w = u + o
            if w in members and w not in reached:
                reached.add(w)
                stack.append(w)
    return len(reached) == len(members)


def _planned_size(remainder: int, left: int, last_weight: float) -> float:
    """The size planned for the next piece: the ``left`` pieces still to come (the last one counting as
    ``last_weight`` pieces) share the ``remainder`` voxels evenly."""
    return remainder / (left - 1 + last_weight)


def _first_last_weight(pieces: int, last_min: float = LAST_MIN) -> float:
    """How many ordinary pieces the last piece counts as under the first plan: ``pieces`` / LAST_SHARE, at
    least ``last_min``."""
    return max(last_min, pieces / LAST_SHARE)


def _thicker_than_pieces(deepest: float, total: int, pieces: int) -> bool:
    """Does the model's deepest voxel lie at least LAYER_MIN_RATIO piece widths inside? (The width: the cube
    root of the first plan's piece size.)"""
    first_target = _planned_size(total, pieces, _first_last_weight(pieces))
    return deepest >= LAYER_MIN_RATIO * first_target ** (1 / 3)


def cuts_in_layers(filled: np.ndarray, pieces: int) -> bool:
    """Whether the growth search cuts ``pieces`` pieces from ``filled`` (an (X, Y, Z) bool array) in layers:
    in onion order, from the model's surface inwards, and refusing pieces under MIN_SHARE of their target
    under the first plan. Only a model thick enough for layers of pieces is cut so (LAYER_MIN_RATIO); thin
    models and coarse cuts are grown without either."""
    filled = np.asarray(filled, dtype=bool)
    deepest = ndimage.distance_transform_cdt(np.pad(filled, 1), metric="taxicab").max()
    return _thicker_than_pieces(float(deepest), int(filled.sum()), pieces)


def piece_count_bound(filled: np.ndarray) -> tuple[int, str, int]:
    """An upper bound on the pieces of any interlocking puzzle cut from ``filled``, as (bound, axis name,
    voxel pairs).

    In an interlocking assembly every piece but the key is blocked both ways along every axis, so it holds a
    voxel whose neighbour along that axis is filled (by another piece). Pieces are disjoint, so there are at
    most 1 + (number of face-adjacent voxel pairs along the axis) pieces; the bound is the smallest over the
    three axes. It is what stops thin-walled models: a wall one voxel thick has few voxel pairs across it.
    """
    bounds = []
    for axis, name in enumerate("xyz"):
        along = np.moveaxis(filled, axis, -1)
        pairs = int(np.count_nonzero(along[..., :-1] & along[..., 1:]))
        bounds.append((1 + pairs, name, pairs))
    return min(bounds, key=lambda bound: bound[0])


def piece_size_spread(sizes: list[int]) -> dict[str, float]:
    """How even the piece sizes (voxels, in disassembly order, the last piece last) are: the coefficient of
    variation ``piece_cv`` (standard deviation / mean), ``piece_min_mean`` (smallest / mean) and
    ``piece_last_mean`` (last piece / mean), each rounded to 3 decimals."""
    counts = np.asarray(sizes, dtype=np.float64)
    mean = float(counts.mean())
    return {"piece_cv": round(float(counts.std()) / mean, 3), "piece_min_mean": round(float(counts.min()) / mean, 3),
            "piece_last_mean": round(float(counts[-1]) / mean, 3)}


def partition(grid: VoxelGrid, options: PartitionOptions, progress: ProgressCallback | None = None) -> Puzzle:
    """Cut ``grid`` into ``options.pieces`` pieces forming a recursive interlocking puzzle.

    Deterministic for a given grid and ``options.seed`` (the time limit only decides when to give up).
    Raises UnreachableError (exit 3) with the best piece count reached when K cannot be reached in time.
    """
    if options.key_direction not in DIRECTION_NAMES:
        raise BadInputError(f"unknown key direction {options.key_direction!r}; use one of {' '.join(DIRECTION_NAMES)}")
    if options.pieces < 3:
        raise BadInputError(f"{param('pieces', options.pieces)}: an interlocking puzzle needs at least 3 pieces")
    total = grid.count
    if total < 2 * options.pieces:
        raise BadInputError(
            f"{param('pieces', options.pieces)} needs at least {2 * options.pieces} voxels, the model has {total}; "
            f"use more {param('voxels')} or fewer {param('pieces')}")
    most, axis, pairs = piece_count_bound(grid.filled)
    if pairs == 0:
        # All in one layer (the grid is one connected solid): every group of pieces slides along this axis.
        raise UnreachableError(
            f"could not cut {options.pieces} pieces (best: 0 pieces): the model is one voxel thin along "
            f"{axis}, where nothing can stop a piece sliding; use more {param('voxels')}", best_pieces=0)
    if options.pieces > most:
        raise UnreachableError(
            f"could not cut {options.pieces} pieces (best: 0 pieces): at most {most} are possible at this "
            f"resolution: every piece but the key must be blocked along {axis}, and only {pairs} pairs of voxels "
            f"touch along {axis}; use more {param('voxels')} or at most {most} {param('pieces')}",
            best_pieces=0)
    started = time.monotonic()
    search = _Partitioner(grid, options, progress)
    pieces = search.run()
    steps = [DisassemblyStep(piece=index, direction=DIRECTION_NAMES[direction])
             for index, (_, direction) in enumerate(pieces, start=1) if direction >= 0]
    stats = dict(search.stats)
    padded = _piece_labels(search.geometry.size, pieces).reshape(search.geometry.padded)
    if options.balance and search.stats.get("exact") != "found":
        # Even out the sizes (the plan leaves a big last piece; see interlock.core.balance).
        stats["grown_piece_cv"] = piece_size_spread([cells.size for cells, _ in pieces])["piece_cv"]
        balance_started = time.monotonic()
        padded, stats["balance_moves"] = rebalance(padded, [d for _, d in pieces[:-1]], jobs=options.jobs)
        stats["balance_seconds"] = round(time.monotonic() - balance_started, 3)
    labels = np.ascontiguousarray(padded[1:-1, 1:-1, 1:-1])
    sizes = np.bincount(labels.ravel(), minlength=len(pieces) + 1)[1:]
    stats.update(piece_size_spread(sizes.tolist()), seconds=time.monotonic() - started)
    return Puzzle(labels=labels, pitch=grid.pitch, origin=np.asarray(grid.origin, dtype=float),
                  disassembly=tuple(steps), seed=options.seed, stats=stats)
