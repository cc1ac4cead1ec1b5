"""Smooth mode, stage 3: cut the cover cells of a model into a recursive interlocking puzzle whose *printed*
pieces (cells ∩ model, see :mod:`interlock.solids.smooth`) still interlock.

Soundness rule (the smooth-surface contract) and why this search meets it
-------------------------------------------------------------------------
Let L label the cover cells 1..K (0: not owned), pieces numbered in removal order with directions d_1..d_{K-1},
and let C be the core cells (wholly inside the model S, :mod:`interlock.core.cover`). The printed piece P' is
(S ∩ cells of P) minus the cells of other pieces grown by the clearance, so P' ⊆ cells of P.

(1) Mobility. If every step i of L is free on the cells (no cell of a piece j > i on a ray from a cell of
    piece i along d_i), it is free on the printed pieces: P_i' ⊆ cells(P_i) sweeps only through space that the
    cells sweep, and every P_j' ⊆ cells(P_j) lies outside that sweep.
(2) Blocking. If L restricted to C passes the blocking-graph (DESIA) interlocking test at every stage, so do
    the printed pieces: a core cell of P is wholly inside S and owns its box minus a clearance layer at faces
    shared with other pieces, so the core part of P is printed (up to that layer); a blocking edge A -> B
    along d of the core labelling comes from a core cell of A whose d-neighbour is a core cell of B, and
    moving A' by any amount greater than the 2·clearance gap along d makes the printed material of those two
    cells collide. Blocking by a subset of the material implies blocking by all of it, so every edge of the
    core blocking graphs is an edge of the printed pieces' graphs; strongly connected (or the key alone
    split off) stays so, and the key still moves by (1). Hence the printed pieces form a recursive
    interlocking puzzle with the same order and directions.

The search. The core cells' largest 6-connected component is cut by :func:`interlock.core.partition.partition`
(which searches under exactly condition (2): it is the voxel-puzzle condition on the core). Every other cover
cell (shell cells, and core cells of smaller components) is then assigned, in rounds growing outward from the
labelled cells, to a piece p owning one of its face neighbours, only when

  (a) no cell of a piece q > p (removed after p, or the last piece) lies on the ray from the cell along d_p
      (for p = K, which never moves, there is nothing to check), and
  (b) for no piece q < p does a cell of q lie on the ray from the cell along -d_q (the cell would sit in q's
      sweep while q is removed before p).

Every pair of owned cells in different pieces is checked once, when the later of the two is assigned, against
both orders, so after the last assignment condition (1) holds for L; the core labels are never changed, so (2)
holds. Cells no piece can take are dropped (owned by none, their model volume reported as lost). Pieces stay
6-connected because a cell only joins a piece it touches by a face. When more than MAX_LOST_SHARE of the model
volume is dropped, the whole search is repeated with the next seeds (up to SEED_TRIES runs) and the run losing
least is kept (the first on ties), so the result depends only on the input and the seed.

The caller checks the result with :func:`interlock.core.verify.verify_puzzle` twice (see :func:`checks`):
on the core labels (interlocking) and on all owned cells (disassembly / mobility).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from ..errors import UnreachableError, param
from ..puzzle import DIRECTION_NAMES, DIRECTION_VECTORS, Puzzle, VoxelGrid
from .cover import Cover
from .partition import PartitionOptions, partition

__all__ = ["MAX_LOST_SHARE", "SEED_TRIES", "SmoothPartition", "assign_shell", "checks", "smooth_partition"]

#: Retry with the next seed while more than this share of the model volume is dropped.
MAX_LOST_SHARE = 0.02
#: How many seeds (seed, seed + 1, ...) the search tries at most.
SEED_TRIES = 3
_FACES = ndimage.generate_binary_structure(3, 1)


@dataclass(frozen=True)
class SmoothPartition:
    """A smooth puzzle's cells: ``puzzle.labels`` owns the cover cells, ``core_labels`` only the core cells the
    partitioner cut. ``dropped`` lists the (n, 3) cover cells no piece could take, ``lost_volume`` their model
    volume in mm^3 (when a volume function was given, else NaN)."""

    puzzle: Puzzle
    core_labels: np.ndarray
    dropped: np.ndarray
    lost_volume: float
    seed: int
    stats: dict = field(default_factory=dict)


def _ray(labels: np.ndarray, cell: tuple[int, int, int], axis: int, sign: int) -> np.ndarray:
    """The labels on the ray from ``cell`` (excluded) along axis/sign."""
    i, j, k = cell
    index: list[object] = [i, j, k]
    index[axis] = slice(cell[axis] + 1, None) if sign > 0 else slice(0, cell[axis])
    return labels[tuple(index)]


def _allowed(labels: np.ndarray, cell: tuple[int, int, int], piece: int, count: int,
             axis_sign: dict[int, tuple[int, int]], by_direction: list[np.ndarray]) -> bool:
    """Conditions (a) and (b) of the module docstring for ``cell`` joining ``piece``."""
    if piece in axis_sign:
        axis, sign = axis_sign[piece]
        if (_ray(labels, cell, axis, sign) > piece).any():
            return False
    for d, (axis, sign) in enumerate(((0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1))):
        mask = by_direction[d]  # pieces moving along direction d
        line = _ray(labels, cell, axis, -sign)
        if len(line) and (mask[line] & (line < piece)).any():
            return False
    return True


def assign_shell(labels: np.ndarray, cover: np.ndarray, puzzle: Puzzle) -> tuple[np.ndarray, np.ndarray]:
    """Give the unowned ``cover`` cells to pieces under conditions (a) and (b); returns (labels, dropped).

    ``labels`` holds the partitioned core (not changed in place); ``puzzle`` gives the count and directions.
    Rounds grow outward: each round visits, in C order, the unowned cover cells with an owned face neighbour,
    and tries their neighbours' pieces by number of shared faces (most first, then lower id).
    """
    labels = np.array(labels, dtype=np.int32, copy=True)
    count = int(labels.max())
    axis_sign = {}
    by_direction = [np.zeros(count + 1, dtype=bool) for _ in DIRECTION_NAMES]
    for step in puzzle.disassembly:
        vec = DIRECTION_VECTORS[step.direction]
        axis = int(np.flatnonzero(vec)[0])
        axis_sign[int(step.piece)] = (axis, int(vec[axis]))
        by_direction[DIRECTION_NAMES.index(step.direction)][int(step.piece)] = True
    shape = labels.shape
    offsets = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))
    pending = cover & (labels == 0)
    while True:
        frontier = pending & ndimage.binary_dilation(labels > 0, structure=_FACES)
        progress = False
        for cell in map(tuple, np.argwhere(frontier)):
            shares: dict[int, int] = {}
            for off in offsets:
                n = (cell[0] + off[0], cell[1] + off[1], cell[2] + off[2])
                if all(0 <= n[a] < shape[a] for a in range(3)) and labels[n] > 0:
                    shares[int(labels[n])] = shares.get(int(labels[n]), 0) + 1
            for piece in sorted(shares, key=lambda p: (-shares[p], p)):
                if _allowed(labels, cell, piece, count, axis_sign, by_direction):
                    labels[cell] = piece
                    pending[cell] = False
                    progress = True
                    break
        if not progress:
            break
    return labels, np.argwhere(pending)


def checks(result: SmoothPartition):
    """The two verifications of the soundness rule: ``core ...`` checks (interlocking on the core labels) and
    ``cover ...`` checks (partition, connectivity, disassembly on every owned cell). Returns Check objects."""
    from .verify import Check, verify_puzzle

    steps = result.puzzle.disassembly
    core = verify_puzzle(result.core_labels, steps)
    cover = verify_puzzle(result.puzzle.labels, steps)
    return ([Check(f"core {c.name}", c.ok, c.detail) for c in core]
            + [Check(f"cover {c.name}", c.ok, c.detail) for c in cover])


def smooth_partition(cover: Cover, options: PartitionOptions,
                     cell_volume: Callable[[np.ndarray], np.ndarray] | None = None,
                     model_volume: float | None = None,
                     progress: Callable[[int, int], None] | None = None) -> SmoothPartition:
    """Cut the cover cells into ``options.pieces`` pieces under the soundness rule (module docstring).

    ``cell_volume(cells)`` gives the model volume inside each (n, 3) cell (used for the lost volume and the
    seed retries, with ``model_volume``). Raises UnreachableError (exit 3) when the core is too small for the
    pieces or the partitioner cannot cut it.
    """
    labelled, parts = ndimage.label(cover.core, structure=_FACES)
    if parts == 0 or int(np.bincount(labelled.ravel())[1:].max()) < 2 * options.pieces:
        biggest = 0 if parts == 0 else int(np.bincount(labelled.ravel())[1:].max())
        raise UnreachableError(
            f"model too thin for {param('surface', 'smooth')} at pitch {cover.pitch:.4g} mm: only {biggest} connected cells lie "
            f"wholly inside it, {options.pieces} pieces need at least {2 * options.pieces}; use more {param('voxels')}, "
            f"fewer {param('pieces')} or {param('surface', 'voxel')}", best_pieces=0)
    sizes = np.bincount(labelled.ravel())[1:]
    core_main = labelled == int(np.argmax(sizes)) + 1
    grid = VoxelGrid(filled=core_main, pitch=cover.pitch, origin=cover.origin)
    best: SmoothPartition | None = None
    for attempt in range(SEED_TRIES):
        seed = options.seed + attempt
        opts = PartitionOptions(pieces=options.pieces, seed=seed, beta=options.beta,
                                key_direction=options.key_direction, time_limit=options.time_limit,
                                alpha=options.alpha, accessibility_passes=options.accessibility_passes,
                                balance=options.balance, jobs=options.jobs)
        try:
            core_puzzle = partition(grid, opts, progress=progress)
        except UnreachableError as err:
            if best is not None:
                break
            raise UnreachableError(f"smooth mode, core of {int(core_main.sum())} cells wholly inside the model: "
                                   f"{err.message}", best_pieces=err.best_pieces) from err
        labels, dropped = assign_shell(core_puzzle.labels, cover.cover, core_puzzle)
        lost = float(cell_volume(dropped).sum()) if cell_volume is not None and len(dropped) else (
            0.0 if cell_volume is not None else float("nan"))
        stats = dict(core_puzzle.stats, core_cells=int(core_main.sum()), cover_cells=int(cover.cover.sum()),
                     dropped_cells=int(len(dropped)), seed_tries=attempt + 1)
        puzzle = Puzzle(labels=labels, pitch=cover.pitch, origin=np.asarray(cover.origin, dtype=float),
                        disassembly=core_puzzle.disassembly, seed=seed, stats=stats)
        result = SmoothPartition(puzzle=puzzle, core_labels=core_puzzle.labels, dropped=dropped, lost_volume=lost,
                                 seed=seed, stats=stats)
        if best is None or lost < best.lost_volume:
            best = result
        if model_volume is None or not np.isfinite(lost) or lost <= MAX_LOST_SHARE * model_volume:
            break
    assert best is not None
    return best
